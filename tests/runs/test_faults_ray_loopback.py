"""The private Ray instance of `sweep --executor ray` (no --address) listens on loopback only.

Issue 30 item 8: its GCS, raylet, driver and worker servers listened on every interface and its
runtime-env agent on the machine's address. The instance is started inside a private network
namespace whose only interface is loopback but which has a non-loopback "machine address"
(tests/runs/ray_loopback_driver.py), so that the check would see a server on all interfaces
or on the machine's address; every listening socket there must be on a loopback address.
"""

import ipaddress
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

HERE = Path(__file__).parent


def is_loopback(local: str) -> bool:
    """``127.0.0.1:80``, ``[::ffff:127.0.0.1]:80``, ``[::1]:80``; ``*:80``, ``0.0.0.0:80`` are not."""
    host = local.rpartition(":")[0].strip("[]").split("%")[0]
    try:
        address = ipaddress.ip_address(host)
    except ValueError:  # "*": every interface
        return False
    mapped = getattr(address, "ipv4_mapped", None)
    return (mapped or address).is_loopback


def test_the_loopback_check_itself():
    assert is_loopback("127.0.0.1:6379") and is_loopback("[::ffff:127.0.0.1]:1") and is_loopback("[::1]:5")
    assert not any(is_loopback(a) for a in ("*:6379", "0.0.0.0:1", "[::]:2", "10.213.7.5:3", "[::ffff:10.0.0.1]:4"))


@pytest.mark.slow  # Ray's start-up: 35 s at load 21 on the shared 2-core machine
def test_the_private_ray_instance_listens_on_loopback_only(tmp_path):
    assert shutil.which("unshare") and shutil.which("ip") and shutil.which("ss"), \
        "the test needs util-linux unshare, iproute2 ip and ss"
    out = tmp_path / "result.json"
    temp_dir = tempfile.mkdtemp(prefix="fdlo_", dir="/tmp")  # short: Ray's socket paths have a length limit
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "OMP_NUM_THREADS": "1", "TMPDIR": temp_dir,
           "RAY_TMPDIR": temp_dir, "RAY_AUTH_MODE": "disabled"}
    unshare = ["unshare", "-n"] if os.geteuid() == 0 else ["unshare", "-r", "-n"]
    try:
        proc = subprocess.run([*unshare, sys.executable, str(HERE / "ray_loopback_driver.py"), str(out)],
                              capture_output=True, text=True, timeout=600, env=env)
        assert out.exists(), proc.stderr[-3000:]
        result = json.loads(out.read_text())
    finally:
        shutil.rmtree(temp_dir, ignore_errors=True)
    assert "error" not in result, f"{result['error']}\n{proc.stderr[-3000:]}"
    # The trap is armed: Ray detects the non-loopback address (as on a host), and the listing is
    # real (the GCS, the raylet and the task's worker are in it).
    assert result["detected"] == "10.213.7.5", result
    names = " ".join(process for _, _, process in result["sockets"])
    assert "gcs_server" in names and "raylet" in names and f"pid={result['task_pid']}," in names, result["sockets"]
    outside = [s for s in result["sockets"] if not is_loopback(s[1])]
    assert not outside, f"listening beyond loopback: {outside}"
