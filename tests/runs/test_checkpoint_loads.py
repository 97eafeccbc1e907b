"""Each checkpoint a command uses is read from disk once in the command's own process: the
command-line check loads it in full and hands the model on (``args.checked_models``), and the
command, ``OnlineRun``, ``adapt_from_folders``, ``run_validation`` and the planner use that
model instead of loading the file again (issue 28, item 4). Counted by wrapping
``torch.load``; the run's own uses of its pre-trained model take copies, so what they do is
what they did when each loaded the file itself."""

from __future__ import annotations

import collections
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch

from focus_drake.cli import main
from focus_drake.domains.base import get_domain
from focus_drake.learning.checkpoint import load_dynamics, save_dynamics
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
from focus_drake.learning.mde.config import MDEConfig
from focus_drake.learning.mde.estimator import ModelDeviationEstimator

from toy_data import toy_trajectories, write_toy  # tests/support

ROPE = get_domain("rope")


class Stop(Exception):
    """Raised where the test has seen enough of a command (before its real work)."""


@pytest.fixture()
def files(tmp_path):
    model = save_dynamics(DynamicsModel(ROPE, DynamicsConfig(hidden=(8,))), tmp_path / "model.pt",
                          metadata={"note": "x"})
    mde = ModelDeviationEstimator(ROPE, MDEConfig(use_voxels=False)).save(tmp_path / "mde.pt")
    return model, mde


@pytest.fixture()
def reads(monkeypatch):
    """{resolved path: how many times torch.load read it}."""
    counts = collections.Counter()
    real = torch.load

    def counting(f, *args, **kwargs):
        counts[str(Path(f).resolve())] += 1
        return real(f, *args, **kwargs)

    monkeypatch.setattr(torch, "load", counting)
    return counts


def _stop(*args, **kwargs):
    raise Stop


def test_plan_reads_each_checkpoint_once_and_plans_with_the_checked_models(files, reads,
                                                                           monkeypatch):
    """plan: the check loads --model and --mde in full; the command plans with those very
    models (before issue 28 it loaded each at two places, a cache making that one read)."""
    import focus_drake.runs.replays
    import focus_drake.viz
    from focus_drake.commands import arguments

    model, mde = files
    checked = {}
    real_check = arguments.check_args

    def keeping(args):
        checked.update(real_check(args))
        return args.checked_models

    used = {}

    def record(env, models, *args, **kwargs):
        used["models"] = models
        raise Stop

    monkeypatch.setattr(arguments, "check_args", keeping)
    monkeypatch.setattr(focus_drake.viz, "start_meshcat", lambda: None)
    monkeypatch.setattr(focus_drake.runs.replays, "record_episode", record)
    with pytest.raises(Stop):
        main(["plan", "--scenario", "source_rope", "--model", str(model), "--mde", str(mde),
              "--record", str(model.parent / "r.html")])
    assert dict(reads) == {str(model.resolve()): 1, str(mde.resolve()): 1}
    assert used["models"].dynamics is checked["model"] and used["models"].mde is checked["mde"]


def test_online_reads_the_pretrained_checkpoint_once_new_and_resumed(files, reads, monkeypatch,
                                                                     tmp_path):
    """online: the check, the run's own check and its thresholds (a new run), the resume
    check of the run folder (--resume): one read of --pretrained each time, the model the
    command line checked being the run's."""
    from focus_drake.runs.online.loop import OnlineRun

    model, _ = files
    runs = []

    def stop_run(self, *args, **kwargs):
        runs.append(self)
        raise Stop

    monkeypatch.setattr(OnlineRun, "run", stop_run)  # after config.json is written
    run = ["online", "--run", str(tmp_path / "run"), "--no-progress"]
    with pytest.raises(Stop):
        main(run + ["--scenario", "source_rope", "--pretrained", str(model), "--iterations", "1"])
    assert (tmp_path / "run" / "config.json").is_file()
    assert dict(reads) == {str(model.resolve()): 1}
    with pytest.raises(Stop):
        main(run + ["--resume"])
    assert dict(reads) == {str(model.resolve()): 2}
    assert all(r.pretrained is not None and r.pretrained.checkpoint_path == str(model.resolve())
               for r in runs)
    # Resumed from Python (no model given), the run loads it itself: once, and a checkpoint
    # that is gone is one line naming it.
    reads.clear()
    assert OnlineRun(tmp_path / "run", resume=True).pretrained is not None
    assert dict(reads) == {str(model.resolve()): 1}
    model.unlink()
    from focus_drake.runs.online.config import RunError

    with pytest.raises(RunError, match=r"^the run's pre-trained model: checkpoint not found: "):
        OnlineRun(tmp_path / "run", resume=True)


def test_adapt_reads_the_model_once_and_fine_tunes_the_checked_one(files, reads, monkeypatch,
                                                                   tmp_path):
    import focus_drake.learning.workflow as workflow
    from focus_drake.commands import arguments

    model, _ = files
    data = write_toy(tmp_path / "target", 0, n_traj=2, steps=4)
    checked, tuned = {}, {}
    real_check, real_fine_tune = arguments.check_args, workflow.fine_tune

    def keeping(args):
        checked.update(real_check(args))
        return args.checked_models

    def fine_tune(m, *args, **kwargs):
        tuned["model"] = m
        return real_fine_tune(m, *args, **kwargs)

    monkeypatch.setattr(arguments, "check_args", keeping)
    monkeypatch.setattr(workflow, "fine_tune", fine_tune)
    assert main(["adapt", "--model", str(model), "--data", str(data), "--out",
                 str(tmp_path / "f.pt"), "--epochs", "1", "--no-progress"]) == 0
    assert reads[str(model.resolve())] == 1
    assert tuned["model"] is checked["model"]


def test_validate_reads_the_model_once(files, reads, monkeypatch, tmp_path):
    """validate --model: the check loads it into the target data's domain; the experiment
    starts from that model (stopped once it has it: at its first one-step errors)."""
    import focus_drake.learning.trainer as trainer

    model, _ = files
    train = write_toy(tmp_path / "train", 0, n_traj=2, steps=4)
    val = write_toy(tmp_path / "val", 1, n_traj=2, steps=4)
    seen = {}

    def first_errors(m, *args, **kwargs):
        seen["model"] = m
        raise Stop

    monkeypatch.setattr(trainer, "one_step_errors", first_errors)
    with pytest.raises(Stop):
        main(["validate", "--model", str(model), "--target-train-data", str(train),
              "--target-validation-data", str(val), "--out", str(tmp_path / "v"),
              "--no-progress"])
    assert reads[str(model.resolve())] == 1
    assert seen["model"].checkpoint_path == str(model.resolve())


def test_run_validation_refuses_a_given_model_of_another_domain(files, tmp_path, monkeypatch):
    """A model handed to run_validation is held to the target data's domain, as the load it
    replaces was (load_dynamics's line)."""
    import focus_drake.runs.validation.run as validation_run
    from focus_drake.learning.checkpoint import CheckpointError
    from focus_drake.runs.validation.config import small_config

    model, _ = files
    monkeypatch.setattr(validation_run, "prepare_datasets",
                        lambda config, run_dir, progress: {"target_train": "t", "target_validation": "v"})
    import focus_drake.learning.workflow as workflow

    monkeypatch.setattr(workflow, "dataset_domain", lambda folders: "water")
    config = small_config(pretrained_model=str(model))
    with pytest.raises(CheckpointError, match="field 'domain' is 'rope' but a 'water' model"):
        validation_run.run_validation(config, tmp_path / "v", progress=False, log=lambda *a: None,
                                      pretrained=load_dynamics(model))


# --- the online run's own uses of its pre-trained model ---------------------------------------
def _run_folder(run_dir, pretrained, thresholds=True, **overrides):
    """A run folder of 2 toy episodes (iteration 0 done playing, not fine-tuned)."""
    from focus_drake.data import atomic_write_json, save_trajectory
    from focus_drake.runs.online.config import OnlineConfig

    cfg = OnlineConfig(**{**dict(method="all_data_no_mde", scenario="source_rope",
                                 pretrained=str(pretrained), episodes_per_iteration=2,
                                 dynamics_epochs=1, seed=1), **overrides})
    record = {"config": asdict(cfg)}
    if thresholds:
        record["thresholds"] = {"gamma": 0.05, "d_max": 0.08, "gamma_source": "flag",
                                "d_max_source": "flag"}
    atomic_write_json(run_dir / "config.json", record)
    (run_dir / "iterations").mkdir(parents=True, exist_ok=True)
    (run_dir / "models").mkdir()
    for k, tr in enumerate(toy_trajectories(5, n_traj=2, steps=5, follow=0.8)):
        save_trajectory(run_dir / "data", k, tr["states"], tr["actions"], tr["contact"])
    return cfg


@pytest.mark.parametrize("recorded", [True, False], ids=["thresholds recorded", "legacy folder"])
def test_the_first_fine_tune_of_a_given_model_equals_the_one_that_loads_it(files, reads,
                                                                            tmp_path, recorded):
    """finetune_iteration(..., pretrained=model) reads no checkpoint, leaves the given model
    as it was, and writes the same model and record as the fine-tune that loads the file
    (a folder written before config.json recorded the thresholds resolves them from the given
    model too)."""
    from focus_drake.runs.online.finetune import finetune_iteration
    from focus_drake.runs.online.run_folder import dynamics_path

    model, _ = files
    given, loading = tmp_path / "given", tmp_path / "loading"
    for folder in (given, loading):
        _run_folder(folder, model, thresholds=recorded)
    pretrained = load_dynamics(model, ROPE)
    before = {k: v.clone() for k, v in pretrained.state_dict().items()}
    reads.clear()
    with_model = finetune_iteration(given, 0, pretrained=pretrained)
    assert not reads  # nothing read but the episodes' trajectories (np.load)
    by_path = finetune_iteration(loading, 0)
    assert reads[str(model.resolve())] == (1 if recorded else 2)  # (+ the thresholds' load)
    assert all(torch.equal(before[k], v) for k, v in pretrained.state_dict().items())
    assert with_model["dynamics_budget"]["steps"] > 0  # it trained
    def timeless(record):  # the wall-clock figures ("seconds", at any depth) aside
        if isinstance(record, dict):
            return {k: timeless(v) for k, v in record.items() if k != "seconds"}
        return [timeless(v) for v in record] if isinstance(record, list) else record

    assert timeless(with_model) == timeless(by_path)
    a, b = (load_dynamics(dynamics_path(f, 0)) for f in (given, loading))
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))


def test_the_first_episodes_plan_with_a_copy_of_the_given_model(files, reads, tmp_path):
    """models_for_iteration(..., pretrained=model): a copy (its precision is the run's; the
    given model stays as loaded for the fine-tune), equal in its weights; no read."""
    from focus_drake.runs.online.run_folder import models_for_iteration

    model, _ = files
    cfg = _run_folder(tmp_path, model, inference_precision="fp32")
    pretrained = load_dynamics(model, ROPE)
    reads.clear()
    models = models_for_iteration(tmp_path, cfg, 0, ROPE, pretrained=pretrained)
    assert not reads
    assert models.dynamics is not pretrained and models.mde is None
    assert all(torch.equal(x, y) for x, y in zip(models.dynamics.state_dict().values(),
                                                 pretrained.state_dict().values()))
    states = np.zeros((1, ROPE.state_dim))
    actions = np.zeros((1, ROPE.action_dim))
    assert np.array_equal(models.dynamics.predict(states, actions),
                          load_dynamics(model, ROPE).predict(states, actions))


def test_a_run_refuses_a_given_model_of_another_domain(files, tmp_path):
    """OnlineRun(..., pretrained=model) holds the model to the scenario's domain, as loading
    the checkpoint into it did (one line naming the field)."""
    from focus_drake.errors import InputError
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.loop import OnlineRun

    model, _ = files
    from focus_drake.rope.domain import rope_domain

    stranger = DynamicsModel(rope_domain(20), DynamicsConfig(hidden=(8,)))
    cfg = OnlineConfig(scenario="source_rope", pretrained=str(model), iterations=1)
    with pytest.raises(InputError, match=r"OnlineConfig.pretrained .*: the model given for it is "
                                         r"of the 'rope' domain \(its parameters\), expected"):
        OnlineRun(tmp_path / "run", cfg, pretrained=stranger)
    assert not (tmp_path / "run" / "config.json").exists()
    run = OnlineRun(tmp_path / "run", cfg, pretrained=load_dynamics(model, ROPE))
    recorded = json.loads((tmp_path / "run" / "config.json").read_text())["thresholds"]
    assert recorded["gamma"] == ROPE.gamma and run.pretrained.domain.name == "rope"


def test_a_resume_refuses_a_pre_trained_model_other_than_the_run_s(files, tmp_path):
    """A resumed run is held to the pre-trained model it started from (config.json's
    pretrained_fingerprint), whether the model is handed in (pretrained=) or its checkpoint file
    was replaced since: same domain and shapes with other weights is refused in one line, and
    nothing in the folder changes."""
    from focus_drake.runs.online.config import OnlineConfig, RunError
    from focus_drake.runs.online.loop import OnlineRun

    model, _ = files
    cfg = OnlineConfig(scenario="source_rope", pretrained=str(model), iterations=1)
    run_dir = tmp_path / "run"
    OnlineRun(run_dir, cfg)
    before = (run_dir / "config.json").read_bytes()
    other = load_dynamics(model, ROPE)
    with torch.no_grad():
        next(other.parameters()).add_(0.01)  # a fine-tune step away: same domain and shapes
    with pytest.raises(RunError, match=r"config.json: field 'pretrained_fingerprint': the run started from the "
                                       r"pre-trained model [0-9a-f]{12}, but the one given .* is [0-9a-f]{12}"):
        OnlineRun(run_dir, resume=True, pretrained=other)
    assert OnlineRun(run_dir, resume=True, pretrained=load_dynamics(model, ROPE)).pretrained is not None
    save_dynamics(other, model, metadata={"note": "x"})  # the checkpoint file replaced since
    with pytest.raises(RunError, match="pretrained_fingerprint"):
        OnlineRun(run_dir, resume=True)
    # ... also when the resume would extend the run: refused before config.json is rewritten
    with pytest.raises(RunError, match="pretrained_fingerprint"):
        OnlineRun(run_dir, OnlineConfig(scenario="source_rope", pretrained=str(model), iterations=2), resume=True)
    assert (run_dir / "config.json").read_bytes() == before
    record = json.loads(before)
    record["pretrained_fingerprint"] = 123  # hand-edited: one line, not a traceback
    (run_dir / "config.json").write_text(json.dumps(record))
    with pytest.raises(RunError, match=r"config.json: field 'pretrained_fingerprint' is 123, not a 'sha256:\.\.\.' "):
        OnlineRun(run_dir, resume=True)


def test_evaluate_reads_each_iteration_s_models_once(files, reads, monkeypatch, tmp_path):
    """evaluate: each fine-tuned iteration's checkpoints read once, for all of its episodes
    (the check reads none; the episodes themselves are stubbed)."""
    import shutil

    import focus_drake.runs.online.evaluate as evaluate
    import focus_drake.runs.stats as stats
    from focus_drake.data import atomic_write_json
    from focus_drake.runs.online.run_folder import dynamics_path, iteration_record_path, mde_path

    model, mde = files
    run = tmp_path / "run"
    _run_folder(run, model, method="focus", iterations=2)
    for it in (0, 1):
        shutil.copy(model, dynamics_path(run, it))
        shutil.copy(mde, mde_path(run, it))
        atomic_write_json(iteration_record_path(run, it), {"iteration": it, "transitions": 10,
                                                           "seconds": 1.0})
    planned = []

    def episode(env, models, tasks, problem, cfg, it, e, limit):
        planned.append((it, models.dynamics, models.mde))
        return {"states": np.zeros((1, 3))}, {"success": False}, []

    monkeypatch.setattr(evaluate, "eval_episode", episode)
    monkeypatch.setattr(stats, "summarize", lambda rows: [])
    monkeypatch.setattr(stats, "plot_online_results", lambda *args, **kwargs: None)
    reads.clear()
    assert main(["evaluate", "--run", str(run), "--episodes", "2", "--no-progress"]) == 0
    assert len(planned) == 4 and {it for it, _, _ in planned} == {0, 1}
    assert dict(reads) == {str(p.resolve()): 1 for it in (0, 1)
                           for p in (dynamics_path(run, it), mde_path(run, it))}
