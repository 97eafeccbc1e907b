"""A damaged record of a run or dataset is one line, refused before any work (issue 30 item 6).

Before, each of these was a 23-40-line traceback, some only after one more episode had run and
metrics.csv had been rewritten: a truncated or hand-edited iteration record, an episode record
that is binary, a list or of a mistyped field, a config.json that is not UTF-8, a manifest with
``"scenario_yaml": 5`` or ``"domain_parameters": "x"``; a run missing a trajectory was refused
after one more episode, and ``view --run`` started Meshcat before refusing a truncated plans
file. Each case here: exit code 2, one stderr line naming the file (and field), and every file
of the folder unchanged. No scene is simulated: the run's files are written by hand.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from file_trees import tree_hash  # tests/support
from focus_drake.cli import main

FD = str(Path(sys.executable).parent / "focus-drake")

EPISODE = {"contact_transitions": 0, "data_used": 0, "episode": 0, "episode_seconds": 2.0,
           "final_goal_distance": 0.2, "iteration": 0, "method": "focus", "model_error": 0.3,
           "plan_records": [], "planning_seconds": 0.4, "plans": 1, "plans_reaching_goal": 0,
           "seed": 0, "sim_seconds": 1.0, "success": False, "transitions": 3}
ITERATION = {"iteration": 0, "transitions": 3, "seconds": 0.5, "phi_steps_total": 4,
             "fraction_below_gamma": 0.0, "dynamics": {}, "mde": {}}


@pytest.fixture(scope="module")
def run_template(tmp_path_factory):
    """A run of 2 iterations with iteration 0 done (one episode, its trajectory, plans and
    iteration record; models/ holds no checkpoint: no check here reads one)."""
    from focus_drake.data import save_trajectory
    from focus_drake.domains.registry import load_any_scenario
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.loop import OnlineRun

    run = tmp_path_factory.mktemp("records") / "run"
    OnlineRun(run, OnlineConfig(scenario="source_rope", pretrained="source_rope", iterations=2,
                                episodes_per_iteration=1))
    for sub in ("data", "episodes", "plans", "models", "iterations"):
        (run / sub).mkdir(exist_ok=True)
    states = np.zeros((4, 81))
    save_trajectory(run / "data", 0, states, np.zeros((3, 6)), np.zeros(3, bool))
    (run / "plans" / "plans_000000.npz").write_bytes(b"PK\x03\x04 truncated")
    task = load_any_scenario("source_rope").tasks[0].name
    (run / "episodes" / "episode_000000.json").write_text(json.dumps({**EPISODE, "task": task}))
    (run / "iterations" / "iteration_000.json").write_text(json.dumps(ITERATION))
    return run


@pytest.fixture
def run(run_template, tmp_path):
    shutil.copytree(run_template, tmp_path / "run")
    return tmp_path / "run"


def one_line(capsys, argv):
    capsys.readouterr()
    rc = main(argv)
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert rc == 2 and len(lines) == 1, (rc, captured.err[-2000:])
    return lines[0], captured.out


def _edit_json(path: Path, **fields):
    record = json.loads(path.read_text())
    record.update(fields)
    path.write_text(json.dumps(record))


DAMAGES = {
    "a truncated iteration record": ("iterations/iteration_000.json",
                                     lambda p: p.write_text(p.read_text()[:40]),
                                     "corrupt iteration record {path}: "),
    "a hand-edited iteration record": ("iterations/iteration_000.json",
                                       lambda p: _edit_json(p, transitions="many"),
                                       "{path}: field 'transitions': expected an integer, got a string \"many\""),
    "a binary episode record": ("episodes/episode_000000.json",
                                lambda p: p.write_bytes(bytes(range(256))),
                                "{path}: not the episode record focus-drake wrote (not UTF-8 text: byte 0x80 at offset 128)"),
    "an episode record that is a list": ("episodes/episode_000000.json",
                                         lambda p: p.write_text("[1, 2]"),
                                         "{path}: expected a JSON object (the episode record), got a list"),
    "a mistyped episode field": ("episodes/episode_000000.json",
                                 lambda p: _edit_json(p, success="yes"),
                                 "{path}: field 'success': expected true or false, got a string \"yes\""),
    "a config.json that is not UTF-8": ("config.json",
                                        lambda p: p.write_bytes(p.read_bytes().replace(b"{", b"{\xff", 1)),
                                        "{path}: not the run config focus-drake wrote (not UTF-8 text: byte 0xff"),
    "a missing trajectory": ("data/traj_000000.npz", lambda p: p.unlink(),
                             "{path} is missing: episode 0's trajectory, written before its episode_000000.json"),
}


@pytest.mark.parametrize("verb", ["online", "evaluate"])
@pytest.mark.parametrize("damage", list(DAMAGES))
def test_a_damaged_run_record_is_one_line_before_any_work(run, verb, damage, capsys):
    rel, spoil, expected = DAMAGES[damage]
    spoil(run / rel)
    before = tree_hash(run)
    argv = (["online", "--run", str(run), "--resume", "--iterations", "3", "--no-progress"] if verb == "online"
            else ["evaluate", "--run", str(run), "--episodes", "1", "--no-progress"])
    line, _ = one_line(capsys, argv)
    assert line.startswith(f"focus-drake {verb}: "), line
    assert expected.format(path=run / rel) in line, line
    assert tree_hash(run) == before  # nothing written: refused before any episode


def free_port() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return str(s.getsockname()[1])


def test_view_refuses_a_truncated_plans_file_before_meshcat_starts(run, capsys):
    line, out = one_line(capsys, ["view", "--run", str(run), "--episode", "0", "--port", free_port()])
    assert line.startswith(f"focus-drake view: cannot read plan record {run / 'plans' / 'plans_000000.npz'}: "), line
    assert "Meshcat" not in out  # before, the server was up when the file was refused


def test_view_refuses_a_binary_episode_record_in_one_line(run, capsys):
    path = run / "episodes" / "episode_000000.json"
    path.write_bytes(bytes(range(256)))
    line, _ = one_line(capsys, ["view", "--run", str(run), "--episode", "0", "--port", free_port()])
    assert line == (f"focus-drake view: {path}: not the episode record focus-drake wrote (not UTF-8 text: "
                    "byte 0x80 at offset 128); restore it or remove the run"), line


@pytest.mark.parametrize("field, value, argv", [
    ("scenario_yaml", 5, ["collect", "--scenario", "source_rope", "--trajectories", "2", "--resume",
                          "--no-progress", "--out"]),
    ("domain_parameters", "x", ["pretrain", "--out", "m.pt", "--epochs", "1", "--data"]),
    ("complete", "yes", ["pretrain", "--out", "m.pt", "--epochs", "1", "--data"]),
])
def test_a_mistyped_manifest_field_is_one_line(tmp_path, capsys, field, value, argv):
    from focus_drake.data import save_trajectory

    d = tmp_path / "d"
    save_trajectory(d, 0, np.zeros((4, 81)), np.zeros((3, 6)), np.zeros(3, bool))
    (d / "manifest.json").write_text(json.dumps({"complete": True, "trajectories": 1, "domain": "rope",
                                                 field: value}))
    before = tree_hash(d)
    argv = [a if a != "m.pt" else str(tmp_path / "m.pt") for a in argv]
    line, _ = one_line(capsys, [*argv, str(d)])
    assert f"{d / 'manifest.json'}: field '{field}': expected " in line, line
    assert tree_hash(d) == before and not (tmp_path / "m.pt").exists()


def _private_mount(script: str, *args) -> subprocess.CompletedProcess:
    """``sh -c script`` in a private mount namespace (as root, or as a user namespace's root)."""
    assert shutil.which("unshare") and shutil.which("mount"), "the test needs util-linux unshare and mount"
    unshare = ["unshare", "-m"] if os.geteuid() == 0 else ["unshare", "-r", "-m"]
    return subprocess.run([*unshare, "sh", "-c", script, *args], capture_output=True, text=True,
                          timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})


def test_evaluate_on_a_read_only_mount_is_one_line_before_any_work(run):
    """A real read-only bind mount of the run: refused by the checks (before, after the scene
    was built, at the first mkdir)."""
    proc = _private_mount('mount --bind "$0" "$0" && mount -o remount,bind,ro "$0" && exec "$@"',
                          str(run), FD, "evaluate", "--run", str(run), "--episodes", "1", "--no-progress")
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and lines == [
        f"focus-drake evaluate: --run {run}: {run} is on a read-only file system (EROFS); the command "
        "writes there"], proc.stderr[-2000:]


def test_resume_with_models_not_writable_is_one_line_before_any_episode(run):
    """models/ immutable (chattr +i, as root) or read-only (a bind mount otherwise): refused
    before an episode runs (before, one more episode ran, then EPERM at the checkpoint)."""
    models = run / "models"
    before = tree_hash(run)
    argv = [FD, "online", "--run", str(run), "--resume", "--iterations", "3", "--no-progress"]
    immutable = os.geteuid() == 0 and subprocess.run(["chattr", "+i", str(models)],
                                                     capture_output=True).returncode == 0
    try:
        if immutable:
            assert not os.access(models, os.W_OK)
            proc = subprocess.run(argv, capture_output=True, text=True, timeout=300,
                                  env={**os.environ, "OMP_NUM_THREADS": "1"})
            why = "is not writable (permission denied, or immutable: lsattr -d)"
        else:  # a file system without the attribute, or not root
            proc = _private_mount('mount --bind "$0" "$0" && mount -o remount,bind,ro "$0" && exec "$@"',
                                  str(models), *argv)
            why = "is on a read-only file system (EROFS)"
    finally:
        if immutable:
            subprocess.run(["chattr", "-i", str(models)], check=True)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and lines == [
        f"focus-drake online: --run {run}: {models} {why}; the command writes there"], proc.stderr[-2000:]
    assert tree_hash(run) == before
