"""Table-driven fuzz suite of bad command-line input (focus_drake.commands.arguments, errors).

Each case runs the CLI in-process (``focus_drake.cli.main(argv)``) in a fresh copy of a small
world (a dataset, a checkpoint, an online run folder) and asserts: exit code 2, exactly one
line on stderr, naming the file / field / flag, and every file already in the world unchanged
(a hash of all of them before and after; the lock file, which holds no data, is left out).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from file_trees import tree_hash  # noqa: F401 - tests/support
from focus_drake.cli import main

# ------------------------------------------------------------------------------------------
# the world every case starts from
# ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    from focus_drake.runs.collect import collect_dataset
    from focus_drake.domains.base import get_domain
    from focus_drake.learning.checkpoint import save_dynamics
    from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
    from focus_drake.learning.trainer import pretrain, pretrain_config
    from focus_drake.data import load_transitions
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.loop import OnlineRun

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("fuzz_world")
    collect_dataset("source_rope", 2, root / "src", seed=3, actions_per_trajectory=3, progress=False)
    domain = get_domain("rope")
    model = DynamicsModel(domain, DynamicsConfig(hidden=(16, 16)))
    pretrain(model, load_transitions(root / "src"), domain, pretrain_config(epochs=1))
    save_dynamics(model, root / "model.pt")
    small = DynamicsModel(domain, DynamicsConfig(hidden=(32,)))
    small.fit_normalizers(*(getattr(load_transitions(root / "src"), k) for k in ("states", "actions", "next_states")))
    save_dynamics(small, root / "hidden32.pt")
    cfg = OnlineConfig(scenario="source_rope", pretrained=str(root / "model.pt"), iterations=2,
                       episodes_per_iteration=1)
    OnlineRun(root / "run", cfg)
    (root / "notes.txt").write_text("a file, not a folder\n")
    from focus_drake.learning.mde.config import MDEConfig
    from focus_drake.learning.mde.estimator import ModelDeviationEstimator

    ModelDeviationEstimator(domain, MDEConfig(use_voxels=False), seed=0).save(root / "mde.pt")
    return root


@pytest.fixture
def world(template, tmp_path):
    w = tmp_path / "w"
    shutil.copytree(template, w)
    # The run's config names the template's checkpoint; point it at this copy's.
    cfg = (w / "run" / "config.json").read_text().replace(str(template), str(w))
    (w / "run" / "config.json").write_text(cfg)
    return w


def run_cli(argv, capsys):
    capsys.readouterr()
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse
        rc = exc.code
    return rc, capsys.readouterr().err


# ------------------------------------------------------------------------------------------
# helpers that make bad inputs inside the world
# ------------------------------------------------------------------------------------------


def scenario_file(w: Path, text: str, name="bad.yaml") -> Path:
    path = w / name
    path.write_text(text)
    return path


def edit_npz(path: Path, **changes):
    z = dict(np.load(path))
    for key, fn in changes.items():
        z[key] = fn(z[key])
    np.savez(path, **z)


def set_nan(a):
    a = a.copy()
    a[1, 4] = np.nan
    return a


def foreign_trajectory(w: Path, dest: Path):
    """A trajectory file with another scenario's fingerprint (target_rope_soft's)."""
    from focus_drake.data import save_trajectory
    from focus_drake.checks.integrity import scenario_fingerprint
    from focus_drake.domains.registry import load_any_scenario

    z = dict(np.load(w / "src" / "traj_000000.npz"))
    fp = scenario_fingerprint(load_any_scenario("target_rope_soft"), 3)
    tmp = w / "_foreign"
    save_trajectory(tmp, 0, z["states"], z["actions"], z["contact"], fingerprint=fp)
    shutil.move(tmp / "traj_000000.npz", dest)
    shutil.rmtree(tmp)


def hold_lock(folder: Path):
    """A subprocess that holds ``folder``'s lock until killed; returns it (PID known)."""
    code = ("import sys, time; from focus_drake.locks import FolderLock; "
            "lock = FolderLock(sys.argv[1], 'test').acquire(); print('locked', flush=True); time.sleep(600)")
    proc = subprocess.Popen([sys.executable, "-c", code, str(folder)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def finished_iteration(w: Path, it: int = 0, figure=True):
    """Mark iteration ``it`` of the world's run fine-tuned (its record), with an evaluation
    figure already there (which a refused evaluate must leave alone)."""
    (w / "run" / "iterations").mkdir(exist_ok=True)
    (w / "run" / "iterations" / f"iteration_{it:03d}.json").write_text('{"transitions": 3}')
    if figure:
        (w / "run" / "evaluation.png").write_bytes(b"the figure of an earlier evaluation")


def odd_torch_file(w: Path, kind: str) -> Path:
    """Files that are not focus-drake checkpoints: a tensor, a pickled object, truncated, empty."""
    import argparse

    path = w / f"{kind}.pt"
    if kind == "tensor":
        torch.save(torch.zeros(3), path)
    elif kind == "object":
        torch.save(argparse.Namespace(model=None), path)  # needs unpickling code: weights_only refuses
    elif kind == "truncated":
        path.write_bytes((w / "model.pt").read_bytes()[:400])
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "dict":
        torch.save({"weights": torch.zeros(2)}, path)
    return path


def edit_run_config(w: Path, **fields):
    import json

    path = w / "run" / "config.json"
    d = json.loads(path.read_text())
    d["config"].update(fields)
    path.write_text(json.dumps(d))


def other_run(w: Path, name: str, scenario: str) -> Path:
    """A copy of the world's run (iteration 0 fine-tuned) that names another scenario."""
    finished_iteration(w, 0, figure=False)
    shutil.copytree(w / "run", w / name)
    path = w / name / "config.json"
    path.write_text(path.read_text().replace('"scenario": "source_rope"', f'"scenario": "{scenario}"'))
    return w / name


def legacy_demo(w: Path) -> Path:
    """A demo folder of before demo.json: its online run (the world's: source_rope,
    iterations 2, 1 episode each) is all that says what it is."""
    shutil.copytree(w / "run", w / "demo" / "online_focus")
    return w / "demo"


COLLECT = ["collect", "--scenario", "source_rope", "--trajectories", "2", "--no-progress"]
PRETRAIN = ["pretrain", "--epochs", "1", "--no-progress"]
ADAPT = ["adapt", "--epochs", "1", "--no-progress"]
ONLINE = ["online", "--scenario", "source_rope", "--no-progress"]

ROPE_TASK = "tasks: [{name: t, left_start: [0, 0.25, 1.0], right_start: [0, -0.25, 1.0], goal: [0, 0, 0.7]}]\n"

def sweep_shipped(w):
    """A sweep of the shipped source_rope model into the world's folder, before its bad flag."""
    return ["sweep", "--root", w / "s", "--scenario", "source_rope", "--pretrained", "source_rope"]


# (id, setup(w) -> argv, words that the one stderr line must contain)
CASES = [
    # --- collect: numbers ----------------------------------------------------------------
    ("collect-trajectories-0", lambda w: COLLECT[:4] + ["0", "--out", w / "new"], ["--trajectories"]),
    ("collect-trajectories-text", lambda w: COLLECT[:4] + ["many", "--out", w / "new"], ["--trajectories"]),
    ("collect-actions-0", lambda w: COLLECT + ["--actions", "0", "--out", w / "new"], ["--actions"]),
    ("collect-workers-0", lambda w: COLLECT + ["--workers", "0", "--out", w / "new"], ["--workers"]),
    ("collect-workers-negative", lambda w: COLLECT + ["--workers", "-4", "--out", w / "new"], ["--workers"]),
    ("collect-seed-negative", lambda w: COLLECT + ["--seed", "-1", "--out", w / "new"], ["--seed"]),
    ("collect-record-actions-0", lambda w: COLLECT + ["--record-actions", "0", "--out", w / "new"],
     ["--record-actions"]),
    # --- collect: paths ------------------------------------------------------------------
    ("collect-out-is-a-file", lambda w: COLLECT + ["--out", w / "notes.txt"], ["--out", "notes.txt"]),
    ("collect-out-under-a-file", lambda w: COLLECT + ["--out", w / "notes.txt" / "d"], ["--out", "notes.txt"]),
    ("collect-record-is-a-folder", lambda w: COLLECT + ["--out", w / "new", "--record", w / "src"],
     ["--record", "folder"]),
    ("collect-existing-without-resume", lambda w: COLLECT + ["--out", w / "src"], ["src", "--resume"]),
    ("collect-resume-other-seed", lambda w: COLLECT + ["--out", w / "src", "--resume", "--seed", "5",
                                                       "--actions", "3"], ["manifest.json", "seed"]),
    ("collect-resume-foreign-file",
     lambda w: (foreign_trajectory(w, w / "src" / "traj_000001.npz"),
                COLLECT[:4] + ["3", "--out", w / "src", "--resume", "--seed", "3", "--actions", "3"])[1],
     ["traj_000001.npz", "scenario_name", "target_rope_soft"]),
    ("collect-resume-foreign-file-no-manifest",
     lambda w: ((w / "src" / "manifest.json").unlink(), foreign_trajectory(w, w / "src" / "traj_000001.npz"),
                COLLECT[:4] + ["3", "--out", w / "src", "--resume", "--seed", "3", "--actions", "3"])[2],
     ["traj_000001.npz", "scenario_name", "target_rope_soft"]),
    # --- scenarios -----------------------------------------------------------------------
    ("scenario-missing", lambda w: ["collect", "--scenario", w / "nope.yaml", "--trajectories", "1",
                                    "--out", w / "new"], ["nope.yaml", "not found"]),
    ("scenario-is-a-folder", lambda w: ["collect", "--scenario", w / "src", "--trajectories", "1",
                                        "--out", w / "new"], ["src", "folder"]),
    ("scenario-empty", lambda w: ["view", "--scenario", scenario_file(w, ""), "--record", w / "x.html"],
     ["bad.yaml", "empty"]),
    ("scenario-top-level-list", lambda w: ["view", "--scenario", scenario_file(w, "- rope\n- water\n")],
     ["bad.yaml", "top level"]),
    ("scenario-not-yaml", lambda w: ["view", "--scenario", scenario_file(w, "rope: {length: 0.8\n")],
     ["bad.yaml", "not valid YAML"]),
    ("scenario-unknown-domain", lambda w: ["view", "--scenario", scenario_file(w, "domain: fluid\n")],
     ["bad.yaml", "domain", "fluid"]),
    ("scenario-unknown-field", lambda w: ["view", "--scenario", scenario_file(w, "rope: {lenght: 0.8}\n")],
     ["bad.yaml", "rope.lenght"]),
    ("scenario-nan-length", lambda w: ["view", "--scenario", scenario_file(w, "rope: {length: .nan}\n")],
     ["bad.yaml", "rope.length", "finite"]),
    ("scenario-nan-text-length", lambda w: ["view", "--scenario", scenario_file(w, "rope: {length: nan}\n")],
     ["bad.yaml", "rope.length", "finite"]),
    ("scenario-huge-mass", lambda w: ["view", "--scenario", scenario_file(w, "rope: {mass: 1e30}\n")],
     ["bad.yaml", "rope.mass"]),
    ("scenario-num-points-huge", lambda w: ["view", "--scenario",
                                            scenario_file(w, "rope: {num_points: 100000000}\n")],
     ["bad.yaml", "rope.num_points"]),
    ("scenario-workspace-nan", lambda w: ["view", "--scenario",
                                          scenario_file(w, "workspace: {lower: [.nan, -0.7, 0.4]}\n")],
     ["bad.yaml", "workspace.lower[0]"]),
    ("scenario-workspace-inverted", lambda w: ["view", "--scenario",
                                               scenario_file(w, "workspace: {lower: [0, 0, 2], upper: [1, 1, 1]}\n")],
     ["bad.yaml", "workspace"]),
    ("scenario-goal-outside", lambda w: ["view", "--scenario", scenario_file(
        w, ROPE_TASK.replace("goal: [0, 0, 0.7]", "goal: [0, 0, 3.0]"))], ["bad.yaml", "tasks[0].goal"]),
    ("scenario-start-outside", lambda w: ["view", "--scenario", scenario_file(
        w, ROPE_TASK.replace("left_start: [0, 0.25, 1.0]", "left_start: [0, 5.0, 1.0]"))],
     ["bad.yaml", "tasks[0].left_start"]),
    ("scenario-start-over-stretched", lambda w: ["view", "--scenario", scenario_file(
        w, ROPE_TASK.replace("left_start: [0, 0.25, 1.0]", "left_start: [0, 0.65, 1.0]"))],
     ["bad.yaml", "tasks[0]", "over-stretching"]),
    ("scenario-grippers-one-point", lambda w: ["view", "--scenario", scenario_file(
        w, ROPE_TASK.replace("right_start: [0, -0.25, 1.0]", "right_start: [0, 0.25, 1.0]"))],
     ["bad.yaml", "tasks[0]", "diameter"]),
    ("scenario-missing-model-file", lambda w: ["view", "--scenario", scenario_file(
        w, "model_files: [package://focus_drake/nope/missing.sdf]\n")], ["bad.yaml", "model_files[0]"]),
    ("scenario-water-bad-field", lambda w: ["view", "--scenario", scenario_file(
        w, "domain: water\nwater: {splash_fraction: 2.0}\n")], ["bad.yaml", "water.splash_fraction"]),
    # --- pretrain -------------------------------------------------------------------------
    ("pretrain-epochs-0", lambda w: ["pretrain", "--data", w / "src", "--out", w / "m.pt", "--epochs", "0"],
     ["--epochs"]),
    ("pretrain-val-fraction-2", lambda w: PRETRAIN + ["--data", w / "src", "--out", w / "m.pt",
                                                      "--val-fraction", "2"], ["--val-fraction"]),
    ("pretrain-lr-nan", lambda w: PRETRAIN + ["--data", w / "src", "--out", w / "m.pt", "--lr", "nan"],
     ["--lr", "finite"]),
    ("pretrain-batch-size-0", lambda w: PRETRAIN + ["--data", w / "src", "--out", w / "m.pt",
                                                    "--batch-size", "0"], ["--batch-size"]),
    ("pretrain-hidden-garbage", lambda w: PRETRAIN + ["--data", w / "src", "--out", w / "m.pt",
                                                      "--hidden", "big"], ["--hidden"]),
    ("pretrain-hidden-zero", lambda w: PRETRAIN + ["--data", w / "src", "--out", w / "m.pt",
                                                   "--hidden", "0,64"], ["--hidden"]),
    ("pretrain-data-missing", lambda w: PRETRAIN + ["--data", w / "nodata", "--out", w / "m.pt"],
     ["--data", "nodata"]),
    ("pretrain-out-is-a-folder", lambda w: PRETRAIN + ["--data", w / "src", "--out", w / "src"],
     ["--out", "folder"]),
    ("pretrain-nan-state", lambda w: (edit_npz(w / "src" / "traj_000001.npz", states=set_nan),
                                      PRETRAIN + ["--data", w / "src", "--out", w / "m.pt"])[1],
     ["traj_000001.npz", "'states'", "[1, 4]"]),
    ("pretrain-inf-action", lambda w: (edit_npz(w / "src" / "traj_000000.npz",
                                                actions=lambda a: np.where(np.arange(a.size).reshape(a.shape) == 2, np.inf, a)),
                                       PRETRAIN + ["--data", w / "src", "--out", w / "m.pt"])[1],
     ["traj_000000.npz", "'actions'"]),
    ("pretrain-foreign-trajectory", lambda w: (foreign_trajectory(w, w / "src" / "traj_000001.npz"),
                                               PRETRAIN + ["--data", w / "src", "--out", w / "m.pt"])[1],
     ["traj_000001.npz", "scenario_name", "target_rope_soft"]),
    ("pretrain-wrong-shape", lambda w: (edit_npz(w / "src" / "traj_000001.npz", states=lambda s: s[:, :10]),
                                        PRETRAIN + ["--data", w / "src", "--out", w / "m.pt"])[1],
     ["traj_000001.npz", "states"]),
    ("pretrain-truncated-file", lambda w: ((w / "src" / "traj_000001.npz").write_bytes(
        (w / "src" / "traj_000001.npz").read_bytes()[:100]),
        PRETRAIN + ["--data", w / "src", "--out", w / "m.pt"])[1], ["traj_000001.npz"]),
    ("pretrain-corrupt-manifest", lambda w: ((w / "src" / "manifest.json").write_text("[1, 2"),
                                             PRETRAIN + ["--data", w / "src", "--out", w / "m.pt"])[1],
     ["manifest.json"]),
    ("pretrain-percentile-100", lambda w: PRETRAIN + ["--data", w / "src", "--out", w / "m.pt",
                                                      "--percentile", "100"], ["--percentile"]),
    ("pretrain-calibration-data-missing", lambda w: PRETRAIN + ["--data", w / "src", "--out", w / "m.pt",
                                                                "--calibration-data", w / "nocal"],
     ["--calibration-data", "nocal"]),
    ("pretrain-absolute-inputs-centroid-frame", lambda w: PRETRAIN + ["--data", w / "src", "--out", w / "m.pt",
                                                                      "--absolute-inputs"], ["absolute_inputs"]),
    ("pretrain-diverges-no-checkpoint", lambda w: PRETRAIN[:1] + ["--epochs", "30", "--no-progress", "--data", w / "src",
                                                                  "--out", w / "m.pt", "--lr", "1e6", "--grad-clip", "0"],
     ["training stopped", "no checkpoint written"]),
    # --- adapt ----------------------------------------------------------------------------
    ("adapt-gamma-negative", lambda w: ADAPT + ["--model", w / "model.pt", "--data", w / "src",
                                                "--out", w / "a.pt", "--gamma", "-1"], ["--gamma"]),
    ("adapt-phi-garbage", lambda w: ADAPT + ["--model", w / "model.pt", "--data", w / "src",
                                             "--out", w / "a.pt", "--phi", "garbage"], ["--phi", "garbage"]),
    ("adapt-model-missing", lambda w: ADAPT + ["--model", w / "none.pt", "--data", w / "src",
                                               "--out", w / "a.pt"], ["--model", "none.pt"]),
    ("adapt-model-not-a-checkpoint", lambda w: ADAPT + ["--model", w / "notes.txt", "--data", w / "src",
                                                        "--out", w / "a.pt"],
     ["--model", "notes.txt", "not a focus-drake checkpoint (not a file written by torch.save)"]),
    # --- checkpoints: one line naming the flag, the file and what it is not ------------------
    ("adapt-model-is-an-mde", lambda w: ADAPT + ["--model", w / "mde.pt", "--data", w / "src", "--out", w / "a.pt"],
     ["--model", "mde.pt", "an MDE checkpoint, expected a dynamics checkpoint"]),
    ("adapt-model-is-a-tensor", lambda w: ADAPT + ["--model", odd_torch_file(w, "tensor"), "--data", w / "src",
                                                   "--out", w / "a.pt"],
     ["--model", "tensor.pt", "not a focus-drake checkpoint", "Tensor"]),
    ("adapt-model-is-a-pickled-object", lambda w: ADAPT + ["--model", odd_torch_file(w, "object"), "--data",
                                                           w / "src", "--out", w / "a.pt"],
     ["--model", "object.pt", "not a focus-drake checkpoint", "Python objects"]),
    ("adapt-model-truncated", lambda w: ADAPT + ["--model", odd_torch_file(w, "truncated"), "--data", w / "src",
                                                 "--out", w / "a.pt"],
     ["--model", "truncated.pt", "not a focus-drake checkpoint", "truncated"]),
    ("adapt-model-empty", lambda w: ADAPT + ["--model", odd_torch_file(w, "empty"), "--data", w / "src",
                                             "--out", w / "a.pt"], ["--model", "empty.pt", "an empty file"]),
    ("adapt-model-plain-dict", lambda w: ADAPT + ["--model", odd_torch_file(w, "dict"), "--data", w / "src",
                                                  "--out", w / "a.pt"],
     ["--model", "dict.pt", "not a focus-drake checkpoint", "'format'"]),
    ("adapt-model-other-domain", lambda w: ADAPT + ["--model", "source_watering", "--data", w / "src",
                                                    "--out", w / "a.pt"],
     ["--model source_watering", "'water' checkpoint", "'rope' domain of --data"]),
    ("plan-model-not-a-checkpoint", lambda w: ["plan", "--scenario", "source_rope", "--model", w / "notes.txt"],
     ["--model", "notes.txt", "not a focus-drake checkpoint"]),
    ("plan-model-is-an-mde", lambda w: ["plan", "--scenario", "source_rope", "--model", w / "mde.pt"],
     ["--model", "mde.pt", "an MDE checkpoint, expected a dynamics checkpoint"]),
    ("plan-mde-not-a-checkpoint", lambda w: ["plan", "--scenario", "source_rope", "--model", w / "model.pt",
                                             "--mde", w / "notes.txt"],
     ["--mde", "notes.txt", "not a focus-drake checkpoint"]),
    ("plan-mde-is-a-dynamics-checkpoint", lambda w: ["plan", "--scenario", "source_rope", "--model", w / "model.pt",
                                                     "--mde", w / "model.pt"],
     ["--mde", "model.pt", "a dynamics checkpoint, expected an MDE checkpoint"]),
    ("plan-mde-missing", lambda w: ["plan", "--scenario", "source_rope", "--model", w / "model.pt",
                                    "--mde", w / "none.pt"], ["--mde", "none.pt", "not found"]),
    ("plan-model-other-domain", lambda w: ["plan", "--scenario", "source_watering", "--model", w / "model.pt"],
     ["--model", "model.pt", "'rope' checkpoint", "'water' domain"]),
    ("online-pretrained-is-an-mde", lambda w: ONLINE + ["--run", w / "r", "--pretrained", w / "mde.pt"],
     ["--pretrained", "mde.pt", "an MDE checkpoint, expected a dynamics checkpoint"]),
    ("validate-model-not-a-checkpoint", lambda w: ["validate", "--model", w / "notes.txt", "--out", w / "v"],
     ["--model", "notes.txt", "not a focus-drake checkpoint"]),
    ("demo-model-is-an-mde", lambda w: ["demo", "--model", w / "mde.pt", "--out", w / "d"],
     ["--model", "mde.pt", "an MDE checkpoint"]),
    ("sweep-pretrained-not-a-checkpoint", lambda w: ["sweep", "--root", w / "s", "--scenario", "source_rope",
                                                     "--pretrained", w / "notes.txt"],
     ["--pretrained", "notes.txt", "not a focus-drake checkpoint"]),
    ("adapt-method-unknown", lambda w: ADAPT + ["--model", w / "model.pt", "--data", w / "src",
                                                "--out", w / "a.pt", "--method", "magic"], ["--method"]),
    # --- online ---------------------------------------------------------------------------
    ("online-batch-size-0", lambda w: ONLINE + ["--run", w / "r", "--pretrained", w / "model.pt",
                                                "--dynamics-batch-size", "0"], ["--dynamics-batch-size"]),
    ("online-phi-garbage", lambda w: ONLINE + ["--run", w / "r", "--pretrained", w / "model.pt",
                                               "--phi", "garbage"], ["--phi"]),
    ("online-gamma-negative", lambda w: ONLINE + ["--run", w / "r", "--pretrained", w / "model.pt",
                                                  "--gamma", "-0.1"], ["--gamma"]),
    ("online-pretrained-missing", lambda w: ONLINE + ["--run", w / "r", "--pretrained", w / "none.pt"],
     ["--pretrained", "none.pt"]),
    ("online-pretrained-wrong-domain", lambda w: ["online", "--scenario", "source_watering", "--run", w / "r",
                                                  "--pretrained", w / "model.pt"], ["--pretrained", "domain"]),
    ("online-scenario-bad", lambda w: ONLINE[:1] + ["--scenario", scenario_file(w, "rope: {mass: -1}\n"),
                                                    "--run", w / "r", "--pretrained", w / "model.pt"],
     ["bad.yaml", "rope.mass"]),
    ("online-run-is-a-file", lambda w: ONLINE + ["--run", w / "notes.txt", "--pretrained", w / "model.pt"],
     ["--run", "notes.txt"]),
    ("online-new-run-over-existing", lambda w: ONLINE + ["--run", w / "run", "--pretrained", w / "model.pt"],
     ["--run", "already holds a run"]),
    ("online-resume-nothing", lambda w: ["online", "--run", w / "norun", "--resume"], ["config.json"]),
    ("online-resume-other-seed", lambda w: ["online", "--run", w / "run", "--resume", "--seed", "9"],
     ["config.json", "seed"]),
    ("online-resume-swapped-model", lambda w: (shutil.copy(w / "hidden32.pt", w / "run" / "models" / "dynamics_000.pt"),
                                               ["online", "--run", w / "run", "--resume", "--no-progress"])[1],
     ["dynamics_000.pt", "shapes.hidden"]),
    ("online-resume-foreign-episode", lambda w: (foreign_trajectory(w, w / "run" / "data" / "traj_000000.npz"),
                                                 ["online", "--run", w / "run", "--resume", "--no-progress"])[1],
     ["traj_000000.npz", "scenario_name", "target_rope_soft"]),
    # --- view, plan, evaluate -------------------------------------------------------------
    ("view-port-negative", lambda w: ["view", "--scenario", "source_rope", "--port", "-1"], ["--port"]),
    ("view-port-too-large", lambda w: ["view", "--scenario", "source_rope", "--port", "70000"], ["--port"]),
    ("view-duration-0", lambda w: ["view", "--scenario", "source_rope", "--duration", "0"], ["--duration"]),
    ("plan-task-out-of-range", lambda w: ["plan", "--scenario", "source_rope", "--model", w / "model.pt",
                                          "--task", "99"], ["--task"]),
    ("plan-d-max-negative", lambda w: ["plan", "--scenario", "source_rope", "--model", w / "model.pt",
                                       "--d-max", "-1"], ["--d-max"]),
    ("view-run-missing", lambda w: ["view", "--run", w / "norun", "--episode", "0"], ["--run", "norun"]),
    ("view-episode-negative", lambda w: ["view", "--run", w / "run", "--episode", "-1"], ["--episode"]),
    ("plan-model-missing", lambda w: ["plan", "--scenario", "source_rope", "--model", w / "none.pt"],
     ["--model", "none.pt"]),
    ("evaluate-run-missing", lambda w: ["evaluate", "--run", w / "norun"], ["--run", "norun"]),
    ("evaluate-iterations-garbage", lambda w: ["evaluate", "--run", w / "run", "--iterations", "x,y"],
     ["--iterations"]),
    # evaluate: an iteration the run has not fine-tuned is refused before anything is written
    ("evaluate-iteration-missing", lambda w: (finished_iteration(w, 0),
                                              ["evaluate", "--run", w / "run", "--iterations", "7"])[1],
     ["--iterations 7", "no fine-tuned iteration 7", "(finished: 0)"]),
    ("evaluate-some-iterations-missing", lambda w: (finished_iteration(w, 0),
                                                    ["evaluate", "--run", w / "run", "--iterations", "0-1,5"])[1],
     ["--iterations 0-1,5", "no fine-tuned iteration 1, 5", "(finished: 0)"]),
    ("evaluate-nothing-fine-tuned", lambda w: ["evaluate", "--run", w / "run"],
     ["--run", "no fine-tuned iteration to evaluate yet"]),
    ("sweep-eval-iterations-beyond", lambda w: ["sweep", "--root", w / "s", "--scenario", "source_rope",
                                                "--pretrained", w / "model.pt", "--iterations", "3",
                                                "--eval-iterations", "2,5-7"],
     ["--eval-iterations", "5-7", "3 iterations"]),
    # sweep: a method or a seed listed twice would be two runs writing one folder
    *((f"sweep-{name}", lambda w, flags=flags: [*sweep_shipped(w), *flags], words) for name, flags, words in (
        ("method-twice", ("--methods", "focus, all_data,focus"), ["--methods: focus listed twice"]),
        ("method-unknown", ("--methods", "focus,alldata"),
         ["--methods: unknown alldata; known: focus, all_data, all_data_no_mde"]),
        ("methods-empty", ("--methods", ","), ["--methods: none given; known: focus"]),
        ("seed-twice", ("--seeds", "0-2,1"), ["--seeds: 1 listed twice, got '0-2,1'"]))),
    # view: a missing episode is refused before Meshcat starts (test_no_server_before_refusal)
    ("view-episode-missing", lambda w: ["view", "--run", w / "run", "--episode", "99"],
     ["--episode 99", "no online episode 99", "none recorded yet"]),
    ("view-eval-episode-missing", lambda w: ["view", "--run", w / "run", "--eval-iteration", "1", "--episode", "0"],
     ["--eval-iteration 1 --episode 0", "no evaluation episode 0 of iteration 1", "focus-drake evaluate"]),
    ("view-run-without-episode", lambda w: ["view", "--run", w / "run"], ["--run needs --episode"]),
    ("view-episode-without-run", lambda w: ["view", "--scenario", "source_rope", "--episode", "2"],
     ["--episode", "--run"]),
    # validate: data collected in another scenario than the one named
    ("validate-target-data-other-scenario",
     lambda w: (shutil.copytree(w / "src", w / "src2"),
                ["validate", "--target-scenario", "target_rope", "--target-train-data", w / "src",
                 "--target-validation-data", w / "src2", "--model", w / "model.pt", "--out", w / "v"])[1],
     ["--target-train-data", "src", "scenario 'source_rope'", "manifest.json", "--target-scenario is 'target_rope'"]),
    ("validate-validation-data-other-scenario",
     lambda w: ["validate", "--target-scenario", "target_rope_soft", "--target-validation-data", w / "src",
                "--model", w / "model.pt", "--out", w / "v"],
     ["--target-validation-data", "'source_rope'", "--target-scenario is 'target_rope_soft'"]),
    ("validate-source-data-other-scenario",
     lambda w: ["validate", "--source-scenario", "target_rope_soft", "--source-data", w / "src", "--out", w / "v"],
     ["--source-data", "'source_rope'", "--source-scenario is 'target_rope_soft'"]),
    ("validate-data-other-scenario-no-manifest",
     lambda w: ((w / "src" / "manifest.json").unlink(),
                ["validate", "--target-scenario", "target_rope", "--target-train-data", w / "src",
                 "--model", w / "model.pt", "--out", w / "v"])[1],
     ["--target-train-data", "'source_rope'", "traj_000000.npz"]),
    # online settings are named as the user typed them: the flag, or the resumed run's field
    ("online-episodes-per-iteration-0", lambda w: ONLINE + ["--run", w / "r", "--pretrained", w / "model.pt",
                                                            "--episodes-per-iteration", "0"],
     ["--episodes-per-iteration: must be >= 1, got 0"]),
    ("online-execution-unknown", lambda w: ONLINE + ["--run", w / "r", "--pretrained", w / "model.pt",
                                                     "--execution", "sometimes"],
     ["--execution: unknown 'sometimes'", "open_loop, closed_loop"]),
    ("online-method-unknown", lambda w: ONLINE + ["--run", w / "r", "--pretrained", w / "model.pt",
                                                  "--method", "magic"], ["--method: unknown method 'magic'"]),
    ("online-phi-counter-unknown", lambda w: ONLINE + ["--run", w / "r", "--pretrained", w / "model.pt",
                                                       "--phi-counter", "local"], ["--phi-counter: unknown 'local'"]),
    ("online-closed-loop-every-0", lambda w: ONLINE + ["--run", w / "r", "--pretrained", w / "model.pt",
                                                       "--closed-loop-every", "0"], ["--closed-loop-every: must be >= 1"]),
    ("online-extensions-per-round-0", lambda w: ONLINE + ["--run", w / "r", "--pretrained", w / "model.pt",
                                                          "--planner-extensions-per-round", "0"],
     ["--planner-extensions-per-round: must be >= 1"]),
    ("online-resume-bad-config-field", lambda w: (edit_run_config(w, episodes_per_iteration=0),
                                                  ["online", "--run", w / "run", "--resume"])[1],
     ["config.json: field 'episodes_per_iteration': must be >= 1, got 0"]),
    ("sweep-execution-unknown", lambda w: ["sweep", "--root", w / "s", "--scenario", "source_rope",
                                           "--pretrained", w / "model.pt", "--execution", "sometimes"],
     ["--execution: unknown 'sometimes'"]),
    # --- BOOL flags: only true/false, yes/no, on/off, 1/0 (once "maybe" silently meant False)
    ("online-bool-flag-not-a-bool", lambda w: ONLINE + ["--planner-random-accepts", "maybe",
                                                        "--out", w / "new"],
     ["--planner-random-accepts", "maybe"]),
    ("online-bool-flag-typo", lambda w: ONLINE + ["--async-finetune", "Ture", "--out", w / "new"],
     ["--async-finetune", "Ture"]),
]

# --- the new-user trial of session 8: runs pooled across scenarios, hand-edited config.json,
# folders of two kinds, a demo folder of other settings
CASES += [
    ("evaluate-runs-of-two-domains", lambda w: ["evaluate", "--run", w / "run",
                                                other_run(w, "water", "target_watering"), "--episodes", "1"],
     ["--run:", "run is of scenario source_rope (domain rope)", "water of target_watering (domain water)"]),
    ("evaluate-runs-of-two-scenarios", lambda w: ["evaluate", "--run", w / "run",
                                                  other_run(w, "soft", "target_rope_soft"), "--episodes", "1"],
     ["source_rope", "soft of target_rope_soft (domain rope)", "separately"]),
    ("evaluate-same-run-twice", lambda w: (finished_iteration(w, 0, figure=False),
                                           ["evaluate", "--run", w / "run", f"{w}/./run/", "--episodes", "1"])[1],
     ["--run:", "are the same run, given twice"]),
    ("online-resume-config-wrong-type", lambda w: (edit_run_config(w, episodes_per_iteration="ten"),
                                                   ["online", "--run", w / "run", "--resume"])[1],
     ["run/config.json: field 'episodes_per_iteration': expected int, got str 'ten'"]),
    ("online-resume-config-unknown-field", lambda w: (edit_run_config(w, episodes_per_iteraton=3),
                                                      ["online", "--run", w / "run", "--resume"])[1],
     ["run/config.json: field 'episodes_per_iteraton': unknown field (did you mean 'episodes_per_iteration'?)"]),
    ("online-resume-config-fractional-count", lambda w: (edit_run_config(w, iterations=2.5),
                                                         ["online", "--run", w / "run", "--resume"])[1],
     ["run/config.json: field 'iterations': expected int, got float 2.5"]),
    ("evaluate-config-wrong-type", lambda w: (finished_iteration(w, 0, figure=False),
                                              edit_run_config(w, planner_random_accepts="yes"),
                                              ["evaluate", "--run", w / "run", "--episodes", "1"])[2],
     ["run/config.json: field 'planner_random_accepts': expected bool, got str 'yes'"]),
    ("online-resume-other-scenario-flag", lambda w: ["online", "--run", w / "run", "--resume",
                                                     "--scenario", "target_watering"],
     ["--scenario 'target_watering' (the run's: 'source_rope')", "start a new run"]),
    ("collect-into-an-online-run", lambda w: COLLECT + ["--out", w / "run"],
     ["--out", "run: holds an online run (config.json, iterations/), not a dataset"]),
    ("collect-resume-into-an-online-run", lambda w: COLLECT + ["--out", w / "run", "--resume"],
     ["--out", "holds an online run"]),
    ("online-run-into-a-dataset", lambda w: ONLINE + ["--run", w / "src", "--pretrained", w / "model.pt"],
     ["--run", "src: holds a dataset (manifest.json), not an online run"]),
    ("sweep-root-is-an-online-run", lambda w: ["sweep", "--root", w / "run", "--scenario", "source_rope",
                                               "--pretrained", w / "model.pt", "--iterations", "3"],
     ["--root", "run: holds an online run (config.json, iterations/), not a sweep root"]),
    ("validate-out-is-a-dataset", lambda w: ["validate", "--model", w / "model.pt", "--out", w / "src"],
     ["--out", "src: holds a dataset (manifest.json), not a validation run"]),
    ("demo-online-run-other-budgets", lambda w: ["demo", "--out", legacy_demo(w), "--scenario", "source_rope",
                                                 "--iterations", "2", "--episodes", "1", "--model", w / "model.pt"],
     ["--out", "its online run online_focus was started with other settings", "(the run's:", "--fresh"]),
    ("demo-other-settings-in-out", lambda w: ["demo", "--out", legacy_demo(w), "--scenario", "target_watering"],
     ["--out", "--scenario target_watering (the demo's: source_rope)", "--episodes 4 (the demo's: 1)",
      "--out NEW", "--fresh"]),
]


@pytest.mark.parametrize("name, setup, words", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_named_line(name, setup, words, world, capsys):
    argv = setup(world)
    before = tree_hash(world)
    rc, err = run_cli(argv, capsys)
    lines = err.strip().splitlines()
    assert rc == 2, f"{name}: exit code {rc}, stderr {err!r}"
    assert len(lines) == 1, f"{name}: expected one stderr line, got {lines}"
    assert "Traceback" not in err
    assert "OnlineConfig" not in lines[0], f"{name}: a Python class name instead of the flag or field"
    for word in words:
        assert word in lines[0], f"{name}: {word!r} not in {lines[0]!r}"
    assert tree_hash(world) == before, f"{name}: files in the world changed"


NO_SERVER_CASES = ["plan-mde-is-a-dynamics-checkpoint", "plan-model-is-an-mde", "plan-model-other-domain",
                   "view-episode-missing", "view-eval-episode-missing"]


@pytest.mark.parametrize("name", NO_SERVER_CASES)
def test_no_server_before_refusal(name, world, capsys, monkeypatch):
    """Bad input of plan / view is refused before Meshcat (a server) starts."""
    import focus_drake.viz

    def no_server(*args, **kwargs):
        raise AssertionError("Meshcat started before the input was checked")

    monkeypatch.setattr(focus_drake.viz, "start_meshcat", no_server)
    setup, words = {c[0]: c[1:] for c in CASES}[name]
    rc, err = run_cli(setup(world), capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and words[0] in err, err


def test_evaluate_run_refuses_missing_iterations_before_writing(world):
    from focus_drake.runs.online.config import RunError
    from focus_drake.runs.online.evaluate import evaluate_run

    finished_iteration(world, 0, figure=False)
    before = tree_hash(world)
    with pytest.raises(RunError, match=r"no fine-tuned iteration 3 to evaluate \(finished: 0\)"):
        evaluate_run(world / "run", 1, iterations=[0, 3], progress=False)
    assert tree_hash(world) == before and not (world / "run" / "evaluation").exists()


def test_an_evaluation_episode_without_transitions_is_valid_json(world, capsys, monkeypatch):
    """An episode that executed nothing has no model error: null in its eval json (a bare NaN
    is not JSON), "-" in the printed table."""
    import json

    import focus_drake.runs.online.evaluate as evaluation
    from focus_drake.domains.base import get_domain

    finished_iteration(world, 0, figure=False)
    (world / "run" / "models").mkdir(exist_ok=True)
    shutil.copy(world / "model.pt", world / "run" / "models" / "dynamics_000.pt")
    domain = get_domain("rope")

    def nothing_executed(env, models, tasks, problem, cfg, it, e, limit):
        S, A = domain.state_dim, domain.action_dim
        traj = {"states": np.zeros((1, S)), "actions": np.zeros((0, A)), "contact": np.zeros(0, bool)}
        return traj, {"task": "t", "success": False, "plans": 0, "plans_reaching_goal": 0,
                      "transitions": 0, "model_error": float("nan"), "planning_seconds": 0.0}, []

    monkeypatch.setattr(evaluation, "eval_episode", nothing_executed)
    capsys.readouterr()
    assert main(["evaluate", "--run", str(world / "run"), "--episodes", "1", "--no-progress"]) == 0
    text = (world / "run" / "evaluation" / "eval_000_000.json").read_text()
    assert json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} is not JSON"))["model_error"] is None
    assert "model error -  data 3" in capsys.readouterr().out


def test_checkpoint_kinds_name_both_formats():
    from focus_drake.learning.checkpoint import FORMAT, KINDS
    from focus_drake.learning.mde.estimator import CHECKPOINT_FORMAT

    assert set(KINDS) == {FORMAT, CHECKPOINT_FORMAT}


def test_format_numbers():
    from focus_drake.checks.inputs import format_numbers

    assert format_numbers([5, 0, 1, 2, 9, 8]) == "0-2, 5, 8-9"
    assert format_numbers([]) == "" and format_numbers([3]) == "3"


def test_the_suite_is_large_enough():
    assert len(CASES) >= 40


def test_valid_drake_style_number_loads(tmp_path):
    # PyYAML reads 2e-3 as a string; Drake's reader (and ours) as the number 0.002.
    from focus_drake.rope.scenario import load_scenario

    s = load_scenario("x.yaml", text="plant_config: {penetration_allowance: 2e-3}\nrope: {length: 8e-1}\n")
    assert s.plant_config.penetration_allowance == pytest.approx(0.002)
    assert s.rope.length == pytest.approx(0.8)


def test_internal_errors_keep_their_traceback(monkeypatch, tmp_path):
    # Only user errors become one line: a bug still raises with its traceback.
    import focus_drake.commands.collect as collect_cmd

    def broken(args):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(collect_cmd, "run", broken)
    with pytest.raises(ZeroDivisionError):
        main(["collect", "--scenario", "source_rope", "--trajectories", "1", "--out", str(tmp_path / "d")])


# ------------------------------------------------------------------------------------------
# one writer per folder
# ------------------------------------------------------------------------------------------


def test_second_writer_is_refused_naming_the_pid_and_lock_is_stale_safe(world, capsys):
    holder = hold_lock(world / "src")
    try:
        before = tree_hash(world)
        rc, err = run_cli(COLLECT[:4] + ["3", "--out", world / "src", "--resume", "--seed", "3",
                                         "--actions", "3"], capsys)
        assert rc == 2 and len(err.strip().splitlines()) == 1
        assert f"PID {holder.pid}" in err and "src" in err
        assert tree_hash(world) == before
    finally:
        holder.kill()  # kill -9: the kernel drops the flock with the process
        holder.wait()
    from focus_drake.locks import FolderLock, lock_holder

    assert lock_holder(world / "src") is None
    with FolderLock(world / "src"):
        assert lock_holder(world / "src") == os.getpid()


def test_online_resume_refused_while_another_process_runs(world, capsys):
    holder = hold_lock(world / "run")
    try:
        rc, err = run_cli(["online", "--run", world / "run", "--resume", "--no-progress"], capsys)
        assert rc == 2 and len(err.strip().splitlines()) == 1 and f"PID {holder.pid}" in err
    finally:
        holder.kill()
        holder.wait()


def test_two_concurrent_collections_one_wins(tmp_path):
    """Two real `collect` processes on one folder: one collects, the other is refused at once
    naming the first's PID; the manifest matches the files."""
    import json

    out = tmp_path / "d"
    cmd = [sys.executable, "-m", "focus_drake.cli", "collect", "--scenario", "source_rope",
           "--trajectories", "4", "--actions", "15", "--out", str(out), "--resume", "--no-progress"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    first = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.time() + 120
    from focus_drake.locks import lock_holder

    while lock_holder(out) is None and first.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    second = subprocess.run(cmd, capture_output=True, text=True, env=env)
    assert first.poll() is None, "the first collection ended before the second started: no overlap"
    first_err = first.communicate()[1]
    assert first.returncode == 0, first_err
    assert second.returncode == 2
    assert second.stderr.strip().splitlines() == [line for line in second.stderr.strip().splitlines()
                                                   if f"PID {first.pid}" in line]
    assert len(second.stderr.strip().splitlines()) == 1
    manifest = json.loads((out / "manifest.json").read_text())
    files = sorted(out.glob("traj_*.npz"))
    assert manifest["trajectories"] == len(files) == 4 and manifest["complete"]


# ------------------------------------------------------------------------------------------
# caches and children
# ------------------------------------------------------------------------------------------


def test_corrupt_voxel_cache_is_rebuilt_with_a_warning(tmp_path, capsys):
    from focus_drake.voxels.primitives import Primitive
    from focus_drake.voxels.grid import voxelize

    prims = [Primitive.box([0.2, 0.2, 0.2])]
    grid = voxelize(prims, [-0.3] * 3, [0.3] * 3, 0.05, cache_dir=tmp_path)
    (cache,) = tmp_path.glob("scene_*.npz")
    cache.write_bytes(cache.read_bytes()[: cache.stat().st_size // 2])  # truncated
    capsys.readouterr()
    again = voxelize(prims, [-0.3] * 3, [0.3] * 3, 0.05, cache_dir=tmp_path)
    err = capsys.readouterr().err
    assert "voxel cache" in err and "rebuilding" in err and len(err.strip().splitlines()) == 1
    np.testing.assert_array_equal(again.occupancy, grid.occupancy)
    # ... and the rebuilt cache is whole again.
    third = voxelize(prims, [-0.3] * 3, [0.3] * 3, 0.05, cache_dir=tmp_path)
    assert capsys.readouterr().err == ""
    np.testing.assert_array_equal(third.occupancy, grid.occupancy)


def test_step_with_both_grippers_at_one_point_is_refused():
    from focus_drake.domains.registry import make_environment

    env = make_environment("source_rope")
    env.reset()
    before = env.observe()
    tr = env.step(np.array([0.0, 0.0, 1.0, 0.0, 0.0, 1.0]))
    assert not tr.feasible and "diameter" in tr.reason
    np.testing.assert_array_equal(tr.next_state, before)


def test_files_without_fingerprint_load_with_one_warning(world, capsys):
    # Datasets written before fingerprints: the arrays removed, pretrain still works and says so once.
    for path in sorted((world / "src").glob("traj_*.npz")):
        z = {k: v for k, v in np.load(path).items() if k not in ("scenario_name", "scenario_hash", "seed")}
        np.savez(path, **z)
    manifest = (world / "src" / "manifest.json")
    import json

    m = json.loads(manifest.read_text())
    m.pop("scenario_hash")
    m.pop("files")  # (the files' hashes, recorded since: not in a manifest of then)
    manifest.write_text(json.dumps(m))
    rc, err = run_cli(PRETRAIN + ["--data", world / "src", "--out", world / "m.pt", "--val-fraction", "0.5"], capsys)
    assert rc == 0, err
    warnings = [line for line in err.strip().splitlines() if "warning" in line]
    assert len(warnings) == 1 and "no scenario fingerprint" in warnings[0] and "src" in warnings[0]
    assert (world / "m.pt").exists()


def test_bool_flags_read_every_documented_spelling():
    from focus_drake.commands.online import parse_bool

    for text in ("1", "true", "True", "YES", "on", " On "):
        assert parse_bool(text) is True
    for text in ("0", "false", "FALSE", "no", "off"):
        assert parse_bool(text) is False
    for text in ("", "maybe", "2", "t"):
        with pytest.raises(ValueError):
            parse_bool(text)

