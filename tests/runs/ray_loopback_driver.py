"""Starts the private Ray instance of `sweep --executor ray` and lists its listening sockets.

Used by tests/runs/test_faults_ray_loopback.py; it must run inside a private network namespace
(``unshare -n python tests/runs/ray_loopback_driver.py OUT``). There it brings loopback up and
gives the namespace a "machine address" (10.213.7.5 on lo, with a default route from it), so
that Ray's address detection finds a non-loopback address as it does on a real host (in a
namespace with loopback alone it finds 127.0.0.1, and a server bound to every interface would
look the same as one bound to loopback). Nothing outside the namespace can reach it.

It starts the instance with focus_drake.runs.sweep.connect(None), runs one task (so a worker
process listens too), lists every listening TCP and UDP socket of the namespace with ``ss``,
shuts Ray down and writes OUT (json): {"detected": the address Ray detects, "sockets":
[[netid, local address, process], ...]} (or {"error": ...}).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

MACHINE_ADDRESS = "10.213.7.5"


def listening_sockets() -> list[list[str]]:
    lines = subprocess.run(["ss", "-H", "-l", "-n", "-p", "-t", "-u"], capture_output=True, text=True,
                           check=True).stdout.splitlines()
    out = []
    for line in lines:
        fields = line.split()
        process = fields[6] if len(fields) > 6 else ""
        out.append([fields[0], fields[4], process])
    return out


def task_pid() -> int:
    return os.getpid()


def main(out_path: str) -> int:
    interfaces = sorted(line.split(":")[0].strip() for line in Path("/proc/self/net/dev").read_text().splitlines()[2:])
    if interfaces != ["lo"]:
        print(f"refusing to start Ray: not in a private network namespace (interfaces {interfaces}); "
              "run under `unshare -n`", file=sys.stderr)
        return 3
    for argv in (["ip", "link", "set", "lo", "up"], ["ip", "addr", "add", f"{MACHINE_ADDRESS}/32", "dev", "lo"],
                 ["ip", "route", "add", "default", "dev", "lo", "src", MACHINE_ADDRESS]):
        subprocess.run(argv, check=True)
    result: dict = {}
    try:
        from ray._private.services import node_ip_address_from_perspective

        result["detected"] = node_ip_address_from_perspective()
        from focus_drake.runs.sweep import connect

        ray = connect(None, 1)
        try:
            result["task_pid"] = ray.get(ray.remote(task_pid).remote())
            result["sockets"] = listening_sockets()
        finally:
            ray.shutdown()
    except Exception as exc:  # noqa: BLE001 - reported to the test, which fails on it
        result["error"] = f"{type(exc).__name__}: {exc}"
    Path(out_path).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
