"""Tests of the learning core: FOCUS weights, methods, training, segments, checkpoints, and the
offline validation logic.

All data here comes from a toy "rope" made for testing only (tests/support/toy_data.py; it is
not the simulated rope and nothing here is a result): 25 points that follow the two grippers
linearly. Source: the rope follows fully. Target: it follows a little less (similar dynamics,
D_ST), and a random subset of transitions is "distracting" (the rope is stuck, contact=True).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from focus_drake.data import trajectories_to_transitions
from focus_drake.domains.base import get_domain, register_domain
from focus_drake.rope.domain import rope_domain
from focus_drake.learning.checkpoint import CheckpointError, load_dynamics, read_checkpoint, save_dynamics
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
from focus_drake.learning.losses import focus_weight, low_initial_error_weight, parse_phi
from focus_drake.learning.trainer import (
    build_segments, fine_tune, finetune_config, one_step_errors, pretrain, pretrain_config,
    split_by_trajectory,
)
from toy_data import toy_trajectories, toy_transitions  # tests/support
from toy_data import write_toy_dataset as _write_toy_dataset

ROPE = get_domain("rope")


pytestmark = pytest.mark.usefixtures("one_torch_thread")

SMALL = DynamicsConfig(hidden=(64, 64))


@pytest.fixture(scope="module")
def source_model():
    torch.manual_seed(0)
    model = DynamicsModel(ROPE, SMALL)
    train, val = split_by_trajectory(toy_transitions(1, n_traj=40), 0.2, seed=0)
    history = pretrain(model, train, ROPE, pretrain_config(epochs=25, lr=3e-3), validation=val)
    return model, history


# -- FOCUS weights ----------------------------------------------------------------------------
def test_focus_weight_hardens_with_phi():
    e = torch.tensor([0.0, 0.01, 0.079, 0.081, 0.2, 1.0])
    w = focus_weight(e, step=1000, gamma=0.08, phi="0.5j")
    assert torch.all(w[:2] > 0.999) and torch.all(w[-2:] < 1e-3)
    assert w[2] > 0.5 > w[3]
    # at j = 0 with phi = 0.5 j the boundary is flat: every weight is 1/2
    assert torch.allclose(focus_weight(e, 0, 0.08, "0.5j"), torch.full_like(e, 0.5))
    # a constant term starts harder
    w3 = focus_weight(e, 0, 0.08, "5j+3")
    assert torch.all(w3[:4] > w3[4:].max())


def test_no_gradient_through_weights():
    e = torch.tensor([0.01, 0.1, 0.3], requires_grad=True)
    w = focus_weight(e, 10, 0.08, "5j+3")
    assert not w.requires_grad and w.grad_fn is None
    assert not low_initial_error_weight(e, 0.08).requires_grad
    # the gradient of the weighted loss is the weight times the gradient of the error term
    pred = torch.zeros(3, 2, requires_grad=True)
    target = torch.ones(3, 2)
    sq = ((pred - target) ** 2).sum(-1)
    w = focus_weight(sq, 3, 1.5, "j")
    (sq * w).mean().backward()
    expected = -2 * (target - pred.detach()) * w[:, None] / 3
    assert torch.allclose(pred.grad, expected)


def test_phi_parsing():
    assert parse_phi("0.5j")(4) == 2.0
    assert parse_phi("5j+3")(2) == 13.0
    assert parse_phi("5*j + 3")(0) == 3.0
    assert parse_phi("rope")(2) == 1.0
    assert parse_phi(7)(100) == 7.0
    with pytest.raises(ValueError, match="cannot parse phi"):
        parse_phi("5k+3")


# -- segments ---------------------------------------------------------------------------------
def test_segments_stay_inside_trajectories_and_skip_refused():
    trajs = toy_trajectories(0, n_traj=3, steps=5)
    for tr in trajs:
        tr["feasible"] = np.ones(5, dtype=bool)
    trajs[1]["feasible"][2] = False
    tr = trajectories_to_transitions(trajs)
    seg = build_segments(tr, 2)
    assert np.all(tr.trajectory[seg[:, 0]] == tr.trajectory[seg[:, 1]])
    assert np.all(tr.step[seg[:, 1]] == tr.step[seg[:, 0]] + 1)
    assert np.all(tr.extra["feasible"][seg])
    # 4 windows in each full trajectory, 2 in the broken one
    assert len(seg) == 4 + 2 + 4
    assert len(build_segments(tr, 1)) == 14
    assert len(build_segments(tr, 6)) == 0
    # shuffled order gives the same windows
    perm = np.random.default_rng(0).permutation(len(tr))
    shuffled = tr.subset(perm)
    seg2 = perm[build_segments(shuffled, 2)]
    assert sorted(map(tuple, seg2)) == sorted(map(tuple, seg))


def test_split_by_trajectory_keeps_trajectories_whole():
    tr = toy_transitions(0, n_traj=10, steps=5)
    train, val = split_by_trajectory(tr, 0.3, seed=1)
    assert len(train) + len(val) == len(tr)
    assert not set(train.trajectory) & set(val.trajectory)
    assert len(set(val.trajectory)) == 3


# -- the model --------------------------------------------------------------------------------
def test_predict_matches_forward_and_batches():
    torch.manual_seed(0)
    model = DynamicsModel(ROPE, SMALL)
    tr = toy_transitions(0, n_traj=2, steps=10)
    model.fit_normalizers(tr.states, tr.actions, tr.next_states)
    batch = model.predict(tr.states, tr.actions)
    assert batch.shape == (20, 81) and batch.dtype == np.float64
    single = model.predict(tr.states[3], tr.actions[3])
    assert single.shape == (81,)
    assert np.allclose(single, batch[3], atol=1e-5)
    with torch.no_grad():
        direct = model(torch.tensor(tr.states, dtype=torch.float32), torch.tensor(tr.actions, dtype=torch.float32))
    assert np.allclose(batch, direct.numpy(), atol=1e-6)
    # translation invariance: the model sees only centred positions and action deltas
    shift = np.tile([0.3, -0.2, 0.1], 27)
    moved = model.predict(tr.states + shift, tr.actions + shift[:6])
    assert np.allclose(moved - shift, batch, atol=1e-4)


def test_pretraining_reduces_loss(source_model):
    model, history = source_model
    losses = history.series("train_mean_sq_error")
    assert losses[-1] < 0.2 * losses[0]
    assert history.epochs[-1]["val_mean_error"] < 0.2 * history.epochs[0]["val_mean_error"]
    # the source model is accurate on source data: well under gamma
    assert history.epochs[-1]["val_mean_error"] < ROPE.gamma / 2


def test_multistep_training_runs_and_reduces_rollout_error():
    torch.manual_seed(0)
    model = DynamicsModel(ROPE, SMALL)
    tr = toy_transitions(3, n_traj=20, steps=10)
    history = pretrain(model, tr, ROPE, pretrain_config(epochs=30, horizon=4, lr=3e-3))
    assert history.steps == int(np.ceil(len(build_segments(tr, 4)) / 64)) * 30
    assert history.epochs[-1]["train_loss"] < 0.3 * history.epochs[1]["train_loss"]
    assert history.epochs[-1]["train_mean_sq_error"] < 0.2 * history.epochs[0]["train_mean_sq_error"]


# -- fine-tuning methods ----------------------------------------------------------------------
def test_low_initial_error_weights_fixed(source_model, monkeypatch):
    model, _ = source_model
    target = toy_transitions(5, n_traj=10, steps=20, follow=0.9, distract_prob=0.4)
    e0, _ = one_step_errors(model, target)
    expected = (e0 < ROPE.gamma).astype(float)
    seen = []
    import focus_drake.learning.trainer as trainer

    real = trainer.weighted_loss

    def spy(sq, weights):
        seen.append(None if weights is None else weights.clone())
        return real(sq, weights)

    monkeypatch.setattr(trainer, "weighted_loss", spy)
    tuned, history = fine_tune(model, target, "low_initial_error", ROPE,
                               finetune_config(epochs=3, seed=0, gamma=ROPE.gamma), in_place=False)
    assert all(w is not None for w in seen)
    assert set(torch.cat(seen).unique().tolist()) <= {0.0, 1.0}
    # every batch's weights are the initial mask of its transitions: the mean over one epoch
    n_batches = int(np.ceil(len(target) / 32))
    for epoch in range(3):
        w = torch.cat(seen[epoch * n_batches:(epoch + 1) * n_batches])
        assert float(w.sum()) == pytest.approx(expected.sum())
    # the recorded weights never change although the errors do
    assert len({rec["mean_weight"] for rec in history.epochs}) == 1
    assert history.epochs[0]["mean_weight"] == pytest.approx(expected.mean())
    assert history.epochs[-1]["train_mean_error"] != history.epochs[0]["train_mean_error"]
    # and the source model was not modified (in_place=False)
    assert np.allclose(one_step_errors(model, target)[0], e0)


def test_focus_beats_all_data_on_dst(source_model):
    model, _ = source_model
    train = toy_transitions(11, n_traj=30, steps=20, follow=0.85, distract_prob=0.4)
    val = toy_transitions(12, n_traj=10, steps=20, follow=0.85, distract_prob=0.4)
    val = val.subset(~val.contact)
    errors = {}
    histories = {}
    for method in ("focus", "all_data", "low_initial_error"):
        tuned, histories[method] = fine_tune(model, train, method, ROPE,
                                             finetune_config(epochs=20, seed=0, gamma=ROPE.gamma), in_place=False)
        errors[method] = one_step_errors(tuned, val)[0].mean()
    before = one_step_errors(model, val)[0].mean()
    assert errors["focus"] < 0.5 * errors["all_data"], errors
    assert errors["focus"] < before, (errors, before)
    # weights become bimodal and separate the distracting transitions
    hist = np.array(histories["focus"].epochs[-1]["weight_hist"])
    assert hist[0] + hist[-1] > 0.8 * hist.sum()
    # the records describe each epoch, epoch 0 being the model before training
    assert [r["epoch"] for r in histories["focus"].epochs] == list(range(21))


# -- checkpoints ------------------------------------------------------------------------------
def test_checkpoint_round_trip(tmp_path, source_model):
    model, _ = source_model
    path = save_dynamics(model, tmp_path / "m.pt", {"note": "test", "arr": np.arange(3)})
    loaded = load_dynamics(path, "rope")
    tr = toy_transitions(2, n_traj=2, steps=5)
    assert np.array_equal(loaded.predict(tr.states, tr.actions), model.predict(tr.states, tr.actions))
    assert torch.equal(loaded.input_normalizer.std, model.input_normalizer.std)
    assert loaded.config == model.config
    assert loaded.checkpoint_metadata == {"note": "test", "arr": [0, 1, 2]}
    raw = read_checkpoint(path)
    assert raw["versions"]["torch"] == torch.__version__.split("+")[0] or raw["versions"]["torch"]
    assert raw["shapes"]["input_dim"] == 87 and raw["shapes"]["output_dim"] == 81


def test_wrong_domain_or_shape_checkpoint_fails_clearly(tmp_path):
    import dataclasses

    small_rope = dataclasses.replace(rope_domain(), name="toy_rope_10", state_dim=36,
                                     state_names=tuple(f"s{i}" for i in range(36)),
                                     centred_position_slices=((0, 36),), reference_slice=(0, 30),
                                     action_reference_indices=tuple(range(30, 36)),
                                     distance_indices=tuple(range(30)), goal_indices=())
    register_domain("toy_rope_10", lambda: small_rope)
    other = DynamicsModel(small_rope, SMALL)
    path = save_dynamics(other, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match=r"other\.pt: field 'domain' is 'toy_rope_10'"):
        load_dynamics(path, "rope")
    assert load_dynamics(path).state_dim == 36
    # a checkpoint claiming the rope domain with other shapes
    payload = read_checkpoint(path)
    payload["domain"] = "rope"
    torch.save(payload, tmp_path / "forged_parameters.pt")
    # Its stored domain parameters contradict the rope's layout: refused, naming the field.
    with pytest.raises(CheckpointError, match=r"forged_parameters\.pt: field 'domain_parameters': "
                                              r"state_dim is 36 but a 25-point rope has 81"):
        load_dynamics(tmp_path / "forged_parameters.pt")
    del payload["domain_parameters"]  # as an older version wrote it: the shapes are checked
    torch.save(payload, tmp_path / "forged.pt")
    with pytest.raises(CheckpointError, match=r"forged\.pt: field 'shapes\.state_dim' is 36"):
        load_dynamics(tmp_path / "forged.pt", "rope")
    good = save_dynamics(DynamicsModel(ROPE, SMALL), tmp_path / "rope.pt")
    with pytest.raises(CheckpointError, match=r"rope\.pt: field 'shapes\.hidden'"):
        load_dynamics(good, "rope", hidden=(512, 512))
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt"):
        load_dynamics(tmp_path / "junk.pt")


# -- the offline validation logic (on toy folders; not a result) ------------------------------
def test_validation_statistics():
    from focus_drake.runs.stats import bootstrap_mean_ci, paired_tests

    rng = np.random.default_rng(0)
    base = rng.uniform(0.02, 0.1, size=(5, 400))
    better = base * 0.8
    lo, hi = bootstrap_mean_ci(base, 2000)
    assert lo < base.mean() < hi and hi - lo < 0.01
    t = paired_tests(better, base)
    assert t["p_two_sided"] < 1e-10 and t["p_focus_lower"] < 1e-10
    assert t["fraction_focus_lower"] == 1.0 and t["per_seed_focus_lower"] == 5
    same = paired_tests(base, base)
    assert same["p_two_sided"] == 1.0


def test_validation_refuses_training_folder_as_validation(tmp_path):
    from focus_drake.runs.validation.config import ValidationConfig
    from focus_drake.runs.validation.run import run_validation

    _write_toy_dataset(tmp_path / "t", 0, 2)
    config = ValidationConfig(target_train_data=str(tmp_path / "t"),
                              target_validation_data=str(tmp_path / "t"),
                              pretrained_model=str(tmp_path / "m.pt"))
    with pytest.raises(ValueError, match="not used for training"):
        run_validation(config, tmp_path / "run", progress=False)


def test_pretrain_and_adapt_verbs(tmp_path, capsys):
    from focus_drake.cli import main

    _write_toy_dataset(tmp_path / "source", 0, 6, steps=10)
    _write_toy_dataset(tmp_path / "target", 1, 4, steps=10, follow=0.85, distract_prob=0.4)
    model = tmp_path / "runs" / "m.pt"
    assert main(["pretrain", "--data", str(tmp_path / "source"), "--out", str(model), "--epochs", "2",
                 "--hidden", "32,32", "--val-fraction", "0.34", "--no-progress"]) == 0
    for name in ("m.pt", "m.loss.png", "m.history.json"):
        assert (tmp_path / "runs" / name).exists()
    meta = json.loads((tmp_path / "runs" / "m.history.json").read_text())
    assert meta["validation_transitions"] == 20 and len(meta["validation_trajectories"]) == 2
    assert load_dynamics(model).config.hidden == (32, 32)
    tuned = tmp_path / "runs" / "f.pt"
    assert main(["adapt", "--model", str(model), "--data", str(tmp_path / "target"), "--out", str(tuned),
                 "--method", "low_initial_error", "--epochs", "2", "--no-progress"]) == 0
    assert (tmp_path / "runs" / "f.weights.png").exists()
    assert load_dynamics(tuned).checkpoint_metadata["method"] == "low_initial_error"
    # a bad schedule is reported, not a traceback
    assert main(["adapt", "--model", str(model), "--data", str(tmp_path / "target"), "--out",
                 str(tmp_path / "g.pt"), "--phi", "5k+3", "--no-progress"]) == 2
    assert "cannot parse phi" in capsys.readouterr().err
