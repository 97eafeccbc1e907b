"""Ctrl-C (SIGINT to the whole process group, as a terminal sends it) of the long commands:
one line on stderr saying what continues the work, exit code 130, no worker left behind, and
every file already recorded kept as it was (the new-user trial of session 8 saw 30-113 line
KeyboardInterrupt tracebacks of online, collect --workers 2, pretrain and online_study.py)."""

import os
import signal
import sys
import time
from pathlib import Path

import pytest
from file_trees import tree_hash  # tests/support
from focus_drake.cli import main
from focus_drake.runs.online.run_folder import completed_episodes
from processes import alive, assert_none_outlives, children, cmdline, start_reading_stderr, wait_until_ready
from source_models import small_source_model  # tests/support

pytestmark = pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs /proc to find the workers")

ROOT = Path(__file__).resolve().parents[2]
CLI = [sys.executable, "-m", "focus_drake"]


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    """A folder with source/ (a small dataset) and pretrained.pt (a model trained on it)."""
    root = tmp_path_factory.mktemp("interrupt")
    small_source_model(root)
    return root


def interrupt(cmd, ready, deadline_s=240.0, again=None):
    """Run ``cmd`` in its own process group, send SIGINT to the group once ``ready(stderr so
    far, pid)`` holds (and a second time once ``again(stderr so far, seconds since the first)``
    holds: a double Ctrl-C), and return (exit code, stderr, the children it had when
    interrupted), after checking that none of those children outlives it."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    proc, err, reader = start_reading_stderr(cmd, env, ROOT, start_new_session=True)
    deadline = time.time() + deadline_s
    try:
        wait_until_ready(proc, err, ready, deadline, "the interrupt")
        kids = children(proc.pid)
        os.killpg(proc.pid, signal.SIGINT)
        first = time.time()
        if again is not None:
            while not again(err.decode(errors="replace"), time.time() - first) and time.time() < deadline:
                time.sleep(0.01)
            second_in_time = alive(proc.pid)  # still cleaning up or shutting down: not a zombie yet
            os.killpg(proc.pid, signal.SIGINT)  # not reaped yet, so the group exists
        proc.wait(timeout=120)
        assert again is None or second_in_time, f"the command had ended before the second Ctrl-C: {err.decode()}"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    reader.join(timeout=10)
    assert_none_outlives(kids, "interrupted")
    return proc.returncode, err.decode(errors="replace"), kids


def recorded(folder: Path, subfolders=None) -> dict:
    hashes = tree_hash(folder)
    return {k: v for k, v in hashes.items() if subfolders is None or k.split("/")[0] in subfolders}


def test_ctrl_c_of_online_with_workers_is_one_line_and_resumes(pretrained, tmp_path):
    run = tmp_path / "run"
    argv = ["online", "--run", str(run), "--scenario", "source_rope", "--pretrained",
            str(pretrained / "pretrained.pt"), "--iterations", "2", "--episodes-per-iteration", "2",
            "--attempts-per-episode", "2", "--max-actions-per-plan", "4", "--planner-time-limit-s", "120",
            "--planner-max-extensions", "40", "--planner-num-candidates", "16", "--planner-smoothing-tries", "3",
            "--dynamics-epochs", "1", "--mde-epochs-initial", "2", "--mde-epochs", "1", "--seed", "3",
            "--no-progress"]
    rc, err, kids = interrupt(CLI + argv + ["--workers", "2"], lambda *_: completed_episodes(run) >= 1)
    assert kids, "the run had no worker processes"
    assert rc == 130, err
    assert err.strip().splitlines() == [f"focus-drake online: interrupted; the same command with --resume "
                                        f"resumes from {run}"]
    done = completed_episodes(run)
    assert 1 <= done < 4, f"interrupt came too late ({done} episodes)"
    kept = recorded(run, {"data", "episodes", "plans", "models", "iterations"})
    assert main(argv + ["--resume"]) == 0
    assert completed_episodes(run) == 4
    after = recorded(run)
    assert {k: after.get(k) for k in kept} == kept  # nothing recorded was lost or rewritten


def test_ctrl_c_of_collect_with_workers_is_one_line_and_resumes(tmp_path):
    data = tmp_path / "d"
    argv = ["collect", "--scenario", "source_rope", "--trajectories", "4", "--actions", "8",
            "--out", str(data), "--no-progress"]
    rc, err, kids = interrupt(CLI + argv + ["--workers", "2"], lambda *_: len(list(data.glob("traj_*.npz"))) >= 1)
    assert len(kids) >= 2 and rc == 130, err
    assert err.strip().splitlines() == [f"focus-drake collect: interrupted; the same command with --resume "
                                        f"continues the collection in {data}"]
    kept = {k: v for k, v in recorded(data).items() if k.startswith("traj_")}
    assert 1 <= len(kept) < 4
    assert main(argv + ["--resume"]) == 0
    after = recorded(data)
    assert len([k for k in after if k.startswith("traj_")]) == 4
    assert {k: after[k] for k in kept} == kept


def spawned_workers(pid: int) -> int:
    """How many of ``pid``'s children are multiprocessing "spawn" workers (its resource tracker
    is a child too)."""
    return sum("spawn_main" in cmdline(k) for k in children(pid))


@pytest.mark.parametrize("verb", ["online", "collect"])
def test_double_ctrl_c_while_the_workers_start_is_one_line(verb, pretrained, tmp_path):
    """Ctrl-C while the workers are still starting (several seconds of imports before their
    initializer can ignore SIGINT), and Ctrl-C again: online a second time once the one line is
    out (the interpreter's shut-down, where the default action of SIGINT used to end the process
    with status -2), collect a tenth of a second after the first (its clean-up)."""
    out = tmp_path / "out"
    if verb == "online":
        argv = ["online", "--run", str(out), "--scenario", "source_rope", "--pretrained",
                str(pretrained / "pretrained.pt"), "--iterations", "1", "--episodes-per-iteration", "2",
                "--max-actions-per-plan", "4", "--planner-max-extensions", "40", "--seed", "3", "--no-progress"]
        again = lambda text, _: "interrupted" in text  # noqa: E731
    else:
        argv = ["collect", "--scenario", "source_rope", "--trajectories", "4", "--actions", "12",
                "--out", str(out), "--no-progress"]
        again = lambda _, seconds: seconds >= 0.1  # noqa: E731
    rc, err, kids = interrupt(CLI + argv + ["--workers", "2"], lambda _, pid: spawned_workers(pid) >= 2,
                              again=again)
    assert kids and rc == 130, err
    if verb == "online":
        hint = f"the same command{' with --resume' if (out / 'config.json').exists() else ''} resumes from {out}"
    else:
        hint = f"the same command with --resume continues the collection in {out}"
    assert err.strip().splitlines() == [f"focus-drake {verb}: interrupted; {hint}"]


def test_ctrl_c_of_pretrain_is_one_line_and_writes_nothing(pretrained, tmp_path):
    out = tmp_path / "model.pt"
    out.write_bytes(b"an earlier checkpoint")
    rc, err, _ = interrupt(CLI + ["pretrain", "--data", str(pretrained / "source"), "--out", str(out),
                                  "--epochs", "100000"], lambda text, _: "%|" in text)
    assert rc == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1].split("\r")[-1] == (
        f"focus-drake pretrain: interrupted; {out} is as it was (pre-training writes it when it ends; "
        "the same command starts over)")
    assert out.read_bytes() == b"an earlier checkpoint"


def test_ctrl_c_of_the_online_study_is_one_line(tmp_path):
    root = tmp_path / "study"
    rc, err, kids = interrupt([sys.executable, str(ROOT / "experiments" / "online_study.py"), "run", "--study", "v2", "--root",
                               str(root), "--iterations", "1", "--tiers", "primary", "--parallel", "2"],
                              lambda *_: len(list(root.glob("*/*/config.json"))) >= 1)
    assert kids and rc == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == f"online_study: interrupted; the same command resumes from {root}"
    assert all((p.parent / "iterations").is_dir() for p in root.glob("*/*/config.json"))
