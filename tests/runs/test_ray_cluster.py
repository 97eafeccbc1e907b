"""`sweep --executor ray` on a real three-node Ray cluster (head + 2 workers, `ray start`) on
this machine, inside a private network namespace that holds only loopback (`unshare -n`):
a root one node cannot see is refused, a node is killed mid-run, the lost run is retried and
resumed, and the run folders equal those of a local-executor sweep of the same jobs."""

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch

from focus_drake.runs.sweep import attempts, parse_address, SweepError

HERE = Path(__file__).parent
FD = str(Path(sys.executable).parent / "focus-drake")
TIMING_KEYS = {"planning_seconds", "sim_seconds", "episode_seconds", "seconds"}


@pytest.fixture(scope="module")
def tiny_pretrained(small_rope_model):
    """A small dynamics model pre-trained for real (tests/conftest.py: one per session)."""
    return small_rope_model


def sweep_args(pretrained):
    # 2 methods x 1 seed; extension-limited planning (no time limit can bind) so runs are exact.
    # Two runs are enough for the lost node: every node has 1 CPU and both runs start at once,
    # so at least one runs on a worker node (one that may be killed), not on the head.
    return ["--methods", "focus,all_data_no_mde", "--seeds", "0", "--scenario", "source_rope",
            "--pretrained", str(pretrained), "--iterations", "2", "--episodes-per-iteration", "1",
            "--attempts-per-episode", "2", "--max-actions-per-plan", "4", "--planner-time-limit-s", "3600",
            "--episode-time-limit-s", "36000", "--planner-max-extensions", "40", "--planner-num-candidates", "16",
            "--planner-smoothing-tries", "3", "--dynamics-epochs", "1", "--mde-epochs-initial", "2",
            "--mde-epochs", "1", "--eval-episodes", "1", "--eval-iterations", "1",
            "--eval-plan-time-limit", "3600"]


def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in TIMING_KEYS}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def _equal_objects(a, b, where):
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert isinstance(b, dict) and sorted(a) == sorted(b), where
        for k in a:
            if k != "versions":
                _equal_objects(a[k], b[k], f"{where}[{k}]")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _equal_objects(x, y, f"{where}[{i}]")
    else:
        assert a == b, where


def assert_same_run(a: Path, b: Path):
    """Same files; equal episode data arrays, models, and every metric except timings."""
    def files(d):
        return sorted(str(p.relative_to(d)) for p in d.rglob("*") if p.is_file() and not p.name.startswith("."))

    assert files(a) == files(b), (a, b)
    checked = 0
    for rel in files(a):
        pa, pb = a / rel, b / rel
        if rel.endswith(".npz"):
            za, zb = np.load(pa), np.load(pb)
            assert sorted(za.files) == sorted(zb.files), rel
            for key in za.files:
                np.testing.assert_array_equal(za[key], zb[key], err_msg=f"{rel}:{key}")
        elif rel.endswith(".json"):
            ja, jb = json.loads(pa.read_text()), json.loads(pb.read_text())
            assert _strip(ja) == _strip(jb), rel
        elif rel.endswith(".pt"):
            _equal_objects(torch.load(pa, weights_only=False), torch.load(pb, weights_only=False), rel)
        else:
            continue  # csv/txt tables: derived from the json records, with timings
        checked += 1
    assert checked >= 10


def own_lines(stderr):
    """stderr without Ray's own C++ log lines ("[2026-... W pid] network_util.cc: ..."; in a
    namespace without a route Ray warns that it cannot guess this machine's address)."""
    return [ln for ln in stderr.strip().splitlines() if not (ln.startswith("[") and ".cc:" in ln)]


@pytest.mark.slow  # 11-72 s on the shared 2-core machine; `make test` runs it, `make test-fast` does not
def test_sweep_on_a_ray_cluster_survives_a_lost_node(tiny_pretrained, tmp_path):
    assert shutil.which("unshare") and shutil.which("ip"), "the test needs util-linux unshare and iproute2 ip"
    args = sweep_args(tiny_pretrained)
    local = tmp_path / "local"
    done = subprocess.run([FD, "sweep", "--root", str(local), "--executor", "local", "--workers", "2",
                           "--no-progress", *args], capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr

    hidden = tmp_path / "hidden"
    hidden.mkdir()
    temp_dir = tempfile.mkdtemp(prefix="fdray_", dir="/tmp")  # short: Ray's socket paths have a length limit
    spec = {"sweep_args": args, "root": str(tmp_path / "ray"), "hidden": str(hidden), "temp_dir": temp_dir}
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    out = tmp_path / "result.json"
    try:
        # As root (CI) a plain network namespace; otherwise one inside a user namespace.
        unshare = ["unshare", "-n"] if os.geteuid() == 0 else ["unshare", "-r", "-n"]
        proc = subprocess.run([*unshare, sys.executable, str(HERE / "ray_cluster_driver.py"),
                               str(tmp_path / "spec.json"), str(out)], capture_output=True, text=True, timeout=1500)
        assert out.exists(), proc.stderr[-3000:]
        result = json.loads(out.read_text())
        events = "\n".join(result["events"])
        assert "error" not in result, f"{result['error']}\n{events}\n{proc.stderr[-3000:]}"
        assert result["node_addresses"] == ["127.0.0.1"]

        # A root that one node cannot see: refused with one line naming the root and the node.
        refused = result["refused"]
        assert refused["returncode"] == 2, refused
        line = own_lines(refused["stderr"])
        assert len(line) == 1 and str(hidden / "sweep") in line[0] and "not shared storage" in line[0], line
        assert not list((hidden / "sweep").glob("*_seed*")), "nothing may run when the storage check fails"

        # The lost node's run was retried elsewhere and resumed from its own files.
        killed = result["killed"]
        assert killed is not None, f"no run was caught mid-way on a worker node\n{events}"
        sweep = result["sweep"]
        assert sweep["returncode"] == 0, f"{sweep['stderr'][-3000:]}\n{events}"
        recs = attempts(tmp_path / "ray")[killed["run"]]
        assert len(recs) == 2, recs
        assert recs[0]["node"] == killed["node_id"] and recs[0]["resumed_at_episode"] == 0
        assert recs[1]["node"] != killed["node_id"] and recs[1]["resumed_at_episode"] >= killed["episodes_done"] >= 1
        assert f"{killed['run']} ran 2 times" in sweep["stdout"] + sweep["stderr"]
    finally:
        shutil.rmtree(temp_dir, ignore_errors=True)

    # Every run folder equals the local executor's.
    runs = sorted(p.name for p in local.iterdir() if p.is_dir())
    assert runs == ["all_data_no_mde_seed0", "focus_seed0"]
    for name in runs:
        assert_same_run(local / name, tmp_path / "ray" / name)
    assert (tmp_path / "ray" / "sweep_summary.csv").read_text() == (local / "sweep_summary.csv").read_text()

    # A finished sweep submits nothing: no Ray cluster is needed to rerun it (the address is
    # not even contacted), and the table is the same.
    again = subprocess.run([FD, "sweep", "--root", str(tmp_path / "ray"), "--executor", "ray", "--address",
                            "127.0.0.1:1", "--no-progress", *args], capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert (tmp_path / "ray" / "sweep_summary.csv").read_text() == (local / "sweep_summary.csv").read_text()


def test_bad_ray_addresses_are_one_line(tmp_path, tiny_pretrained, capsys):
    for bad, words in (("nonsense", "HOST:PORT"), ("h:99999", "1-65535"), ("ray://h:10001", "Ray Client")):
        with pytest.raises(SweepError, match=words):
            parse_address(bad)
    # Nothing listens on 127.0.0.1:1; the driver says so in one line (and starts no Ray).
    proc = subprocess.run([FD, "sweep", "--root", str(tmp_path / "s"), "--executor", "ray", "--address",
                           "127.0.0.1:1", "--no-progress", *sweep_args(tiny_pretrained)],
                          capture_output=True, text=True, timeout=300)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "127.0.0.1:1" in lines[0] and "no Ray head" in lines[0], lines
    # --address without --executor ray: refused before the sweep starts (in this process, through
    # the console script's entry point; the real process above showed the exit code).
    from focus_drake.cli import main

    capsys.readouterr()
    rc = main(["sweep", "--root", str(tmp_path / "s"), "--address", "auto", "--no-progress",
               *sweep_args(tiny_pretrained)])
    assert rc == 2 and "--address needs --executor ray" in capsys.readouterr().err
