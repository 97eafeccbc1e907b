"""The online fine-tune's budget and kind of training (OnlineConfig fields), their record in the
run's config.json and iteration records, and run folders written before the fields existed."""

import json
import math
from dataclasses import asdict

import numpy as np
import pytest
import torch

from focus_drake.data import atomic_write_json, save_trajectory
from focus_drake.errors import InputError
from focus_drake.runs.online.config import OnlineConfig, RunError
from focus_drake.runs.online.config import LEGACY_FINETUNE
from focus_drake.runs.online.finetune import dynamics_train_config, finetune_iteration
from focus_drake.runs.online.run_folder import iteration_record_path, read_config

from toy_data import toy_trajectories  # tests/support

NEW_FIELDS = ("dynamics_epochs_per_iteration", "dynamics_repeat", "dynamics_training",
              "dynamics_trajectory_window", "mde_epochs_per_iteration")


def test_epochs_by_iteration_follow_the_original():
    # the original's script as it ran: int(load_prompt(..., 0.25)) = 0 per iteration
    cfg = OnlineConfig()
    assert {cfg.dynamics_epochs_at(i) for i in range(20)} == {2}
    assert {cfg.mde_epochs_at(i, i == 0) for i in range(20)} == {10}
    # the schedule read as 0.25 per iteration: int(2 + 0.25 i) = 2 for i = 0..3, ..., 6 for 16..19
    cfg = OnlineConfig(dynamics_epochs_per_iteration=0.25, mde_epochs_per_iteration=0.25)
    assert [cfg.dynamics_epochs_at(i) for i in range(20)] == [2] * 4 + [3] * 4 + [4] * 4 + [5] * 4 + [6] * 4
    assert cfg.mde_epochs_at(0, from_scratch=True) == 10
    assert cfg.mde_epochs_at(5, from_scratch=False) == 11 and cfg.mde_epochs_at(19, False) == 14
    old = OnlineConfig(**LEGACY_FINETUNE)
    assert {old.dynamics_epochs_at(i) for i in range(20)} == {2}
    assert {old.mde_epochs_at(i, i == 0) for i in range(20)} == {10}


def test_train_config_of_each_kind():
    cfg = OnlineConfig(seed=2)
    tc = dynamics_train_config(cfg, 7, gamma=0.05)
    assert (tc.epochs, tc.repeat, tc.batch_size, tc.examples, tc.trajectory_window) == (
        2, 100, 32, "trajectories", 100)
    assert dynamics_train_config(OnlineConfig(dynamics_epochs_per_iteration=0.25), 7, 0.05).epochs == 3
    assert tc.seed == 2007 and tc.gamma == 0.05 and tc.phi == "0.5j" and tc.phi_step_offset == 0
    # the same budget for every method
    assert all(asdict(dynamics_train_config(OnlineConfig(method=m, seed=2), 7, 0.05)) == asdict(tc)
               for m in ("all_data", "all_data_no_mde"))
    # one_step without repeats or a schedule: the trainer's settings before these fields
    from focus_drake.learning.trainer import TrainConfig

    old = dynamics_train_config(OnlineConfig(seed=2, **LEGACY_FINETUNE), 7, gamma=0.05, phi_step_offset=40)
    assert old == TrainConfig(epochs=2, batch_size=32, lr=1e-3, phi="0.5j", gamma=0.05, seed=2007,
                              phi_step_offset=40)


def write_run(run_dir, config: dict) -> None:
    atomic_write_json(run_dir / "config.json", {"config": config})
    (run_dir / "iterations").mkdir(parents=True, exist_ok=True)


def test_config_round_trip_and_old_run_folders(tmp_path):
    cfg = OnlineConfig(pretrained="source_rope", dynamics_repeat=7, dynamics_training="one_step",
                       dynamics_epochs_per_iteration=0.5, dynamics_trajectory_window=40,
                       mde_epochs_per_iteration=1.0)
    write_run(tmp_path / "new", asdict(cfg))
    assert read_config(tmp_path / "new") == cfg
    # A run folder written before the fields: its own (old) fine-tune, not the new defaults.
    old = {k: v for k, v in asdict(OnlineConfig(pretrained="source_rope")).items() if k not in NEW_FIELDS}
    write_run(tmp_path / "old", old)
    loaded = read_config(tmp_path / "old")
    assert {k: getattr(loaded, k) for k in NEW_FIELDS} == LEGACY_FINETUNE
    assert loaded.dynamics_training == "one_step" and loaded.dynamics_repeat == 1
    # A hand-edited field of the wrong type: one line naming the file and the field.
    write_run(tmp_path / "bad", {**old, "dynamics_repeat": "many"})
    with pytest.raises(RunError, match=r"config.json: field 'dynamics_repeat': expected int") as err:
        read_config(tmp_path / "bad")
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("field, value, words", [
    ("dynamics_training", "episodes", "OnlineConfig.dynamics_training: unknown 'episodes'; known: trajectory, one_step"),
    ("dynamics_repeat", 0, "OnlineConfig.dynamics_repeat: must be >= 1"),
    ("dynamics_epochs_per_iteration", -0.25, "OnlineConfig.dynamics_epochs_per_iteration: must be >= 0"),
    ("dynamics_trajectory_window", 0, "OnlineConfig.dynamics_trajectory_window: must be >= 1"),
    ("mde_epochs_per_iteration", -1.0, "OnlineConfig.mde_epochs_per_iteration: must be >= 0"),
])
def test_bad_values_are_one_line(field, value, words):
    with pytest.raises(InputError) as err:
        OnlineConfig(pretrained="source_rope", **{field: value}).validate()
    assert words in str(err.value) and "\n" not in str(err.value)


@pytest.fixture(scope="module")
def toy_model(tmp_path_factory):
    from focus_drake.domains.base import get_domain
    from focus_drake.data import trajectories_to_transitions
    from focus_drake.learning.checkpoint import save_dynamics
    from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
    from focus_drake.learning.trainer import pretrain, pretrain_config

    torch.set_num_threads(1)
    torch.manual_seed(0)
    domain = get_domain("rope")
    model = DynamicsModel(domain, DynamicsConfig(hidden=(32, 32)))
    pretrain(model, trajectories_to_transitions(toy_trajectories(0, n_traj=4, steps=8)), domain,
             pretrain_config(epochs=2))
    return save_dynamics(model, tmp_path_factory.mktemp("model") / "toy.pt")


@pytest.mark.parametrize("training", ["trajectory", "one_step"])
def test_finetune_iteration_records_its_budget(toy_model, tmp_path, training):
    """A run folder's fine-tune after iteration 1 (of 3 episodes each): the budget of that
    iteration over all 6 episodes, recorded in iterations/iteration_001.json."""
    cfg = OnlineConfig(method="all_data_no_mde", scenario="source_rope", pretrained=str(toy_model),
                       episodes_per_iteration=3, dynamics_epochs=1, dynamics_epochs_per_iteration=1.0,
                       dynamics_repeat=5, dynamics_training=training, seed=1)
    run = tmp_path / "run"
    write_run(run, asdict(cfg))
    lengths = [4, 7, 2, 5, 6, 3]
    for k, n in enumerate(lengths):
        tr = toy_trajectories(10 + k, n_traj=1, steps=n, follow=0.8)[0]
        save_trajectory(run / "data", k, tr["states"], tr["actions"], tr["contact"])
    import shutil

    (run / "models").mkdir()
    shutil.copy(toy_model, run / "models" / "dynamics_000.pt")  # iteration 0's fine-tuned model
    record = finetune_iteration(run, 1)
    assert json.loads(iteration_record_path(run, 1).read_text())["dynamics_budget"] == record["dynamics_budget"]
    budget = record["dynamics_budget"]
    examples = len(lengths) if training == "trajectory" else sum(lengths)
    assert budget["epochs"] == 2 and budget["repeat"] == 5
    assert budget["examples"] == ("trajectories" if training == "trajectory" else "windows")
    assert budget["steps"] == 2 * math.ceil(examples * 5 / 32)
    # the toy model's centroid frame has no hand-written backward (learning.bptt): autograd
    assert budget["backward"] == ("autograd" if training == "trajectory" else None)
    assert record["transitions"] == sum(lengths)
    if training == "trajectory":
        assert record["dynamics"]["weights_of"] == "rollout steps"
        assert np.isfinite(record["dynamics"]["rollout_mean_error"])
