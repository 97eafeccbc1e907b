"""SIGTERM is handled as Ctrl-C is, and what a killed write leaves is cleaned (issue 30 items 7, 9).

Before: SIGTERM ended every command silently with 143 (only Ctrl-C printed the resume hint),
the temporary files of atomic writes cut short by kill -9 stayed for good, and pretrain
replaced its checkpoint before its history.json (a kill between the two left a stale history
next to a new model).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from file_trees import tree_hash  # tests/support
from focus_drake.cli import main
from processes import assert_none_outlives, children, start_reading_stderr, wait_until_ready

ROOT = Path(__file__).resolve().parents[2]
CLI = [sys.executable, "-m", "focus_drake"]


def terminate(cmd, ready, sigint_ignored=False, deadline_s=240.0):
    """Run ``cmd``; once ``ready(stderr so far)`` holds, SIGTERM to its PID only (as ``kill
    PID`` or a scheduler sends it); return (exit code, stderr, its children then), after
    checking none of them outlives it. ``sigint_ignored``: started as a script's background
    job is (SIGINT ignored)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    pre = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if sigint_ignored else None
    proc, err, reader = start_reading_stderr(cmd, env, ROOT, preexec_fn=pre)
    try:
        wait_until_ready(proc, err, lambda text, _pid: ready(text), time.time() + deadline_s, "SIGTERM")
        kids = children(proc.pid)
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(timeout=10)
    assert_none_outlives(kids, "terminated")
    return proc.returncode, err.decode(errors="replace"), kids


@pytest.fixture(scope="module")
def toy_dataset(tmp_path_factory):
    """A toy rope dataset (no simulation) to pre-train on."""
    from focus_drake.data import save_trajectory
    from toy_data import toy_trajectories

    d = tmp_path_factory.mktemp("signals") / "toy"
    for k, t in enumerate(toy_trajectories(0, n_traj=4, steps=10)):
        save_trajectory(d, k, t["states"], t["actions"], t["contact"])
    return d


@pytest.mark.parametrize("sigint_ignored", [False, True], ids=["a terminal's job", "a script's background job"])
def test_sigterm_of_pretrain_is_one_line_with_its_hint_and_exit_143(toy_dataset, tmp_path, sigint_ignored):
    out = tmp_path / "m.pt"
    rc, err, _ = terminate(CLI + ["pretrain", "--data", str(toy_dataset), "--out", str(out), "--epochs", "100000",
                                  "--hidden", "16,16"], lambda e: "epoch" in e, sigint_ignored=sigint_ignored)
    last = err.replace("\r", "\n").strip().splitlines()[-1]
    assert rc == 143, err[-2000:]
    assert last == (f"focus-drake pretrain: terminated (SIGTERM); {out} is as it was (pre-training writes "
                    "it when it ends; the same command starts over)"), err[-2000:]
    assert "Traceback" not in err and not out.exists()


def test_sigterm_of_collect_with_workers_ends_them_and_says_how_to_resume(tmp_path):
    data = tmp_path / "d"
    argv = ["collect", "--scenario", "source_rope", "--trajectories", "6", "--actions", "12",
            "--out", str(data), "--no-progress", "--workers", "2"]
    rc, err, kids = terminate(CLI + argv, lambda _: len(list(data.glob("traj_*.npz"))) >= 1)
    assert len(kids) >= 2 and rc == 143, err
    assert err.strip().splitlines() == [f"focus-drake collect: terminated (SIGTERM); the same command with "
                                        f"--resume continues the collection in {data}"]
    assert 1 <= len(list(data.glob("traj_*.npz"))) < 6


def _killed_write(folder: Path, writer: str) -> list[Path]:
    """The temporary file a real atomic write leaves when its process dies before the rename
    (kill -9 there: os._exit in place of os.replace)."""
    before = set(folder.iterdir())
    script = (f"import os, numpy as np; from focus_drake import data; os.replace = lambda *a: os._exit(9); "
              f"data.{writer}")
    proc = subprocess.run([sys.executable, "-c", script], cwd=folder, capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
    assert proc.returncode == 9, proc.stderr
    return sorted(set(folder.iterdir()) - before)


def test_a_killed_writes_temporary_files_are_removed_by_the_next_collect(tmp_path, capsys):
    from focus_drake.data import is_temporary_name
    from focus_drake.runs.collect import collect_dataset

    d = tmp_path / "d"
    collect_dataset("source_rope", 1, d, seed=0, actions_per_trajectory=2, progress=False)
    before = tree_hash(d)
    left = _killed_write(d, "atomic_save_npz('traj_000001.npz', states=np.zeros(3))")
    left += _killed_write(d, "atomic_write_bytes('manifest.json', b'{}')")
    assert len(left) == 2 and all(is_temporary_name(p.name) for p in left), left
    mine = [d / "notes.tmp", d / ".notes.tmp", d / ".draft.v2.tmp"]  # the user's: not an atomic write's
    for p in mine:
        p.write_text("mine")
    assert main(["collect", "--scenario", "source_rope", "--trajectories", "1", "--actions", "2", "--seed", "0",
                 "--out", str(d), "--resume", "--no-progress"]) == 0
    assert not any(p.exists() for p in left)
    assert all(p.read_text() == "mine" for p in mine)
    after = tree_hash(d)
    assert {k: after[k] for k in before if k.startswith("traj_")} == \
        {k: v for k, v in before.items() if k.startswith("traj_")}


def test_a_killed_runs_temporary_files_are_removed_when_it_resumes(tmp_path):
    """online removes them in its own folders, holding the run's lock, and leaves evaluation/
    alone (evaluate writes there without a lock). The run here is finished (written by hand:
    nothing is simulated), so the resume only checks, cleans and rewrites its tables."""
    import json

    import numpy as np

    from focus_drake.data import save_trajectory
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.loop import OnlineRun

    run = tmp_path / "run"
    OnlineRun(run, OnlineConfig(scenario="source_rope", pretrained="source_rope", iterations=1,
                                episodes_per_iteration=1))
    for sub in ("models", "episodes", "iterations", "evaluation"):
        (run / sub).mkdir(parents=True, exist_ok=True)
    save_trajectory(run / "data", 0, np.zeros((2, 81)), np.zeros((1, 6)), np.zeros(1, bool))
    (run / "episodes" / "episode_000000.json").write_text(json.dumps(
        {"iteration": 0, "success": False, "transitions": 1, "plans": 1, "plans_reaching_goal": 0,
         "model_error": 0.1, "planning_seconds": 0.1, "sim_seconds": 0.1}))
    (run / "iterations" / "iteration_000.json").write_text(json.dumps(
        {"iteration": 0, "transitions": 1, "seconds": 0.1, "phi_steps_total": 1}))
    left = _killed_write(run / "models", "atomic_write_bytes('dynamics_001.pt', b'x')")
    left += _killed_write(run / "data", "atomic_save_npz('traj_000001.npz', states=np.zeros(3))")
    evaluating = _killed_write(run / "evaluation", "atomic_write_bytes('eval_000_000.json', b'{}')")
    assert len(left) == 2 and len(evaluating) == 1
    assert OnlineRun(run, resume=True).run(progress=False)["episodes"] == 1
    assert not any(p.exists() for p in left)
    assert all(p.exists() for p in evaluating)


def test_pretrain_replaces_its_checkpoint_after_its_sidecars(toy_dataset, tmp_path, monkeypatch):
    """A kill between two renames leaves the first ones new: the checkpoint goes last, so it is
    never newer than its history.json and loss figure."""
    import focus_drake.data as data

    order = []
    replace = os.replace

    def recorded_replace(src, dst):
        order.append(Path(dst).name)
        replace(src, dst)

    monkeypatch.setattr(data.os, "replace", recorded_replace)
    out = tmp_path / "m.pt"
    assert main(["pretrain", "--data", str(toy_dataset), "--out", str(out), "--epochs", "1", "--hidden", "16,16",
                 "--no-progress"]) == 0
    assert order == ["m.history.json", "m.loss.png", "m.pt"], order
