"""Children die with their parent: the asynchronous fine-tune child after kill -9 of the run."""

import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict

import pytest

from focus_drake.runs.online.config import OnlineConfig
from processes import alive as _alive, children as _children, cmdline as _cmdline  # tests/support


@pytest.fixture(scope="module")
def pretrained(small_rope_model):
    return small_rope_model  # tests/conftest.py: one per session


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_async_finetune_child_exits_when_the_run_is_killed(pretrained, tmp_path):
    # A long background fine-tune (many epochs) so that the child is surely mid-work when
    # its parent is killed.
    cfg = OnlineConfig(method="focus", scenario="source_rope", pretrained=str(pretrained), iterations=3,
                       episodes_per_iteration=1, attempts_per_episode=1, max_actions_per_plan=3,
                       planner_time_limit_s=60.0, planner_max_extensions=20, planner_num_candidates=8,
                       planner_smoothing_tries=1, dynamics_epochs=100000, mde_epochs_initial=1,
                       mde_epochs=1, async_finetune=True, seed=1)
    code = ("import sys; from focus_drake.runs.online.config import OnlineConfig; from focus_drake.runs.online.loop import OnlineRun; "
            f"OnlineRun(sys.argv[1], OnlineConfig(**{asdict(cfg)!r})).run(progress=False)")
    proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "run")],
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    child = None
    deadline = time.time() + 240
    try:
        while child is None and proc.poll() is None and time.time() < deadline:
            found = [c for c in _children(proc.pid) if "spawn_main" in _cmdline(c)]
            child = found[0] if found else None
            time.sleep(0.1)
        assert child is not None, "the background fine-tune never started"
        time.sleep(3.0)  # well into its work (imports done, training)
        assert _alive(child) and proc.poll() is None
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    deadline = time.time() + 20
    while _alive(child) and time.time() < deadline:
        time.sleep(0.1)
    assert not _alive(child), f"fine-tune child {child} outlived its killed parent"
    assert not (tmp_path / "run" / "iterations" / "iteration_000.json").exists()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_collection_workers_exit_when_collect_is_killed(tmp_path):
    cmd = [sys.executable, "-m", "focus_drake.cli", "collect", "--scenario", "source_rope",
           "--trajectories", "6", "--actions", "200", "--workers", "2", "--out", str(tmp_path / "d"),
           "--no-progress"]
    proc = subprocess.Popen(cmd, env={**os.environ, "OMP_NUM_THREADS": "1"})
    workers = []
    deadline = time.time() + 240
    try:
        while len(workers) < 2 and proc.poll() is None and time.time() < deadline:
            workers = [c for c in _children(proc.pid) if "spawn_main" in _cmdline(c)]
            time.sleep(0.1)
        assert len(workers) == 2, "the collection workers never started"
        time.sleep(3.0)  # scenes built, collecting
        assert all(_alive(w) for w in workers) and proc.poll() is None
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    deadline = time.time() + 20
    while any(_alive(w) for w in workers) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers), "collection workers outlived their killed parent"
