"""The offline validation with trajectory fine-tuning (ValidationConfig.finetune_training), with
collection replaced by the toy rope (not a result)."""

from __future__ import annotations

import argparse

import pytest
import torch
from toy_data import write_toy_dataset

torch.set_num_threads(1)


def test_validation_with_trajectory_training(tmp_path, monkeypatch):
    import focus_drake.runs.collect
    from focus_drake.runs.validation.config import ValidationConfig
    from focus_drake.runs.validation.run import run_validation

    def fake_collect(scenario, n_trajectories, out_dir, seed=None, **kw):
        write_toy_dataset(out_dir, 100 + seed, n_trajectories,
                          **({} if scenario == "source_rope" else {"follow": 0.85, "distract_prob": 0.4}))
        return {}

    monkeypatch.setattr(focus_drake.runs.collect, "collect_dataset", fake_collect)
    from focus_drake.domains.base import get_domain
    from focus_drake.learning.checkpoint import save_dynamics
    from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel

    model = save_dynamics(DynamicsModel(get_domain("rope"), DynamicsConfig(hidden=(32, 32))),
                          tmp_path / "model.pt")  # untrained: the logic is what is tested
    config = ValidationConfig(pretrained_model=str(model), target_train_trajectories=5,
                              target_validation_trajectories=3,
                              finetune_epochs=2, finetune_repeat=3, finetune_training="trajectory",
                              seeds=(0,), validation_transitions=20, bootstrap_samples=50)
    results = run_validation(config, tmp_path / "run", progress=False, log=lambda *_: None)
    assert results["finetune_training"] == "trajectory" and results["finetune_repeat"] == 3
    # 5 trajectories of 20 transitions, 3 passes, batch 32: one step per epoch
    import json

    histories = json.loads((tmp_path / "run" / "histories.json").read_text())
    assert {h["steps"] for m in histories.values() for h in m} == {2}
    assert len(results["focus_rollout_fraction_below_gamma_per_epoch"]) == 3
    report = (tmp_path / "run" / "report.txt").read_text()
    assert "fine-tuning trajectory x3 per epoch" in report and "open-loop rollout steps" in report
    assert ValidationConfig.from_file(tmp_path / "run" / "config.json") == config


def test_validate_flags_choose_the_training():
    from focus_drake.commands import validate as validate_cmd
    from focus_drake.runs.validation.config import ValidationConfig

    p = argparse.ArgumentParser()
    validate_cmd.add_arguments(p)
    config = validate_cmd.build_config(p.parse_args(["--training", "trajectory", "--repeat", "5",
                                                     "--trajectory-window", "40"]))
    assert (config.finetune_training, config.finetune_repeat, config.trajectory_window) == ("trajectory", 5, 40)
    default = validate_cmd.build_config(p.parse_args([]))
    assert (default.finetune_training, default.finetune_repeat) == ("one_step", 1)  # as before
    with pytest.raises(Exception, match="finetune_training: unknown 'episodes'"):
        ValidationConfig(finetune_training="episodes")
