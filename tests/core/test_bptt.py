"""The hand-written backward pass of trajectory training (focus_drake.learning.bptt) against
autograd through ragged_rollout, on the toy rope (tests/support)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from focus_drake.data import trajectories_to_transitions
from focus_drake.domains.base import get_domain
from focus_drake.learning import bptt
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
from focus_drake.learning.losses import masked_weighted_loss, squared_error
from focus_drake.learning.rollouts import ragged_rollout, valid_steps
from focus_drake.learning.trainer import fine_tune, finetune_config, pretrain, pretrain_config

from toy_data import toy_trajectories  # tests/support

ROPE = get_domain("rope")

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def gripper_model():
    """A small MLP in the gripper frame, pre-trained a little (normalisers fitted, ReLUs on and
    off), the kind the online loop fine-tunes."""
    torch.manual_seed(0)
    model = DynamicsModel(ROPE, DynamicsConfig(hidden=(48, 40), frame="gripper"))
    pretrain(model, trajectories_to_transitions(toy_trajectories(0, n_traj=8, steps=10)), ROPE,
             pretrain_config(epochs=3))
    return model


def batch(dtype, lengths=(11, 9, 9, 6, 3, 1), seed=3):
    """A batch sorted longest first: s0 (B, S), actions (B, T, A), targets (B, T, S), lengths,
    and random per-step weights (the FOCUS weights are such a tensor, without gradient)."""
    trajs = toy_trajectories(seed, n_traj=len(lengths), steps=max(lengths), follow=0.8, distract_prob=0.3)
    s0 = torch.tensor(np.stack([t["states"][0] for t in trajs]), dtype=dtype)
    acts = torch.tensor(np.stack([t["actions"] for t in trajs]), dtype=dtype)
    target = torch.tensor(np.stack([t["states"][1:] for t in trajs]), dtype=dtype)
    weights = torch.rand(len(lengths), max(lengths), generator=torch.Generator().manual_seed(seed)).to(dtype)
    return s0, acts, target, torch.tensor(lengths), weights


def gradients(model, manual: bool, s0, acts, target, lengths, weights) -> torch.Tensor:
    """All parameter gradients (flat, float64) of the masked weighted trajectory loss."""
    model.zero_grad(set_to_none=True)
    if manual:
        rollout = bptt.ManualRollout(model)
        pred = rollout.forward(s0, acts, lengths).requires_grad_(True)
    else:
        pred = ragged_rollout(model, s0, acts, lengths)
    loss = masked_weighted_loss(squared_error(pred, target), weights, valid_steps(lengths, pred.shape[1]))
    loss.backward()
    if manual:
        rollout.backward(pred.grad)
    return torch.cat([p.grad.double().ravel() for p in model.parameters() if p.requires_grad])


def test_the_manual_forward_is_the_models_rollout_bit_for_bit(gripper_model):
    s0, acts, _, lengths, _ = batch(torch.float32)
    with torch.no_grad():
        expected = ragged_rollout(gripper_model, s0, acts, lengths)
    got = bptt.ManualRollout(gripper_model).forward(s0, acts, lengths)
    assert got.shape == expected.shape and torch.equal(got, expected)
    assert bool((got[-1, 1:] == 0).all())  # zeros past each length


def small_gripper_model(hidden, seed=0):
    """A gripper-frame MLP of ``hidden`` layers, its normalisers fitted on toy data, in float64."""
    torch.manual_seed(seed)
    tr = trajectories_to_transitions(toy_trajectories(seed, n_traj=4, steps=6))
    model = DynamicsModel(ROPE, DynamicsConfig(hidden=hidden, frame="gripper"))
    return model.fit_normalizers(tr.states, tr.actions, tr.next_states).double()


@pytest.mark.parametrize("hidden", [(7,), (16, 12, 9)])
def test_any_number_of_layers_gets_autograds_gradient_in_float64(hidden):
    model = small_gripper_model(hidden)
    data = batch(torch.float64)
    auto = gradients(model, False, *data)
    assert float((gradients(model, True, *data) - auto).abs().max()) <= 1e-9 * float(auto.abs().max())


def test_the_gradient_is_added_to_what_is_there_and_frozen_parameters_get_none():
    model = small_gripper_model((10, 8))
    s0, acts, target, lengths, weights = data = batch(torch.float64)
    auto = gradients(model, False, *data)
    # autograd's gradient left in .grad, then the manual backward on top: twice the gradient
    rollout = bptt.ManualRollout(model)
    pred = rollout.forward(s0, acts, lengths).requires_grad_(True)
    masked_weighted_loss(squared_error(pred, target), weights, valid_steps(lengths, pred.shape[1])).backward()
    rollout.backward(pred.grad)
    both = torch.cat([p.grad.double().ravel() for p in model.parameters()])
    assert float((both - 2 * auto).abs().max()) <= 1e-9 * float(auto.abs().max())
    # a frozen layer gets no gradient, the others the same as autograd's
    first = model.net[0]
    first.weight.requires_grad_(False)
    frozen_auto = gradients(model, False, *data)
    frozen_manual = gradients(model, True, *data)
    assert first.weight.grad is None
    assert float((frozen_manual - frozen_auto).abs().max()) <= 1e-9 * float(frozen_auto.abs().max())


def test_the_manual_gradient_equals_autograds_in_float64(gripper_model):
    """In float64 the chain rule by hand and autograd agree to rounding: the yaw, the origin, the
    action delta and the normalisers are all on the path (the rollout feeds predictions back)."""
    model = copy.deepcopy(gripper_model).double()
    data = batch(torch.float64)
    auto = gradients(model, False, *data)
    manual = gradients(model, True, *data)
    assert float(auto.abs().max()) > 1e-3  # the premise: a gradient worth comparing
    assert float((manual - auto).abs().max()) <= 1e-9 * float(auto.abs().max())
    # the gradient flows through time: a loss on the last step alone reaches the first layer
    s0, acts, target, lengths, weights = data
    last_only = torch.zeros_like(weights)
    last_only[0, lengths[0] - 1] = 1.0
    late = gradients(model, True, s0, acts, target, lengths, last_only)
    assert float(late.abs().max()) > 0
    assert float((late - gradients(model, False, s0, acts, target, lengths, last_only)).abs().max()) \
        <= 1e-9 * float(late.abs().max())


def test_in_float32_the_manual_gradient_is_as_close_to_float64_as_autograds(gripper_model):
    reference = gradients(copy.deepcopy(gripper_model).double(), False, *batch(torch.float64))
    data = batch(torch.float32)
    model = copy.deepcopy(gripper_model)
    err_auto = float((gradients(model, False, *data) - reference).norm() / reference.norm())
    err_manual = float((gradients(model, True, *data) - reference).norm() / reference.norm())
    assert err_auto < 1e-5 and err_manual < 1e-5
    assert err_manual <= 3 * err_auto + 1e-7


def test_which_models_the_manual_backward_supports(gripper_model):
    assert bptt.supports(gripper_model)
    for cfg in (DynamicsConfig(hidden=(16,), frame="centroid"),
                DynamicsConfig(hidden=(16,), frame="gripper", activation="tanh"),
                DynamicsConfig(hidden=(16,), frame="gripper", absolute_inputs=True),
                DynamicsConfig(frame="gripper", architecture="conv1d", conv_channels=8, conv_layers=2)):
        model = DynamicsModel(ROPE, cfg)
        assert not bptt.supports(model)
        with pytest.raises(ValueError, match="not an MLP with ReLU in the gripper frame"):
            bptt.ManualRollout(model)
    assert not bptt.supports(DynamicsModel(get_domain("water"), DynamicsConfig(hidden=(16,))))


def test_misuse_is_refused_in_one_line(gripper_model):
    s0, acts, _, lengths, _ = batch(torch.float32)
    rollout = bptt.ManualRollout(gripper_model)
    with pytest.raises(ValueError, match="rows must be sorted longest first"):
        rollout.forward(s0.flip(0), acts.flip(0), lengths.flip(0))
    with pytest.raises(RuntimeError, match="call forward first"):
        rollout.backward(torch.zeros(len(lengths), int(lengths.max()), ROPE.state_dim))


def test_the_trainer_uses_it_where_it_can_and_records_which(gripper_model):
    tr = trajectories_to_transitions(
        [toy_trajectories(5 + k, n_traj=1, steps=n, follow=0.8, distract_prob=0.3)[0]
         for k, n in enumerate((7, 12, 4, 9, 10))])
    cfg = dict(epochs=4, batch_size=3, examples="trajectories", gamma=0.05, seed=2)
    tuned_m, manual = fine_tune(gripper_model, tr, "focus", ROPE, finetune_config(**cfg), in_place=False)
    tuned_a, auto = fine_tune(gripper_model, tr, "focus", ROPE,
                              finetune_config(trajectory_backward="autograd", **cfg), in_place=False)
    assert (manual.trajectory_backward_used, auto.trajectory_backward_used) == ("manual", "autograd")
    assert manual.config["trajectory_backward"] == "manual"
    # the same batches and predictions: epoch 1's loss (the mean of its batches' losses, each
    # computed before its update) equals autograd's to rounding, and so do the trained models
    assert manual.steps == auto.steps == 4 * 2
    assert manual.epochs[1]["train_loss"] == pytest.approx(auto.epochs[1]["train_loss"], rel=1e-4)
    assert manual.epochs[-1]["rollout_mean_error"] == pytest.approx(auto.epochs[-1]["rollout_mean_error"], rel=1e-3)
    assert manual.epochs[-1]["rollout_mean_error"] < manual.epochs[0]["rollout_mean_error"]
    # a model it does not support trains with autograd, and says so
    centroid = DynamicsModel(ROPE, DynamicsConfig(hidden=(16,)))
    centroid.fit_normalizers(tr.states, tr.actions, tr.next_states)
    _, fallback = fine_tune(centroid, tr, "focus", ROPE, finetune_config(**cfg), in_place=False)
    assert fallback.trajectory_backward_used == "autograd"
    # window examples: not applicable
    _, one_step = fine_tune(gripper_model, tr, "focus", ROPE, finetune_config(epochs=1, gamma=0.05), in_place=False)
    assert one_step.trajectory_backward_used is None


def test_an_unknown_backward_is_refused_naming_the_field(gripper_model):
    tr = trajectories_to_transitions(toy_trajectories(5, n_traj=2, steps=4))
    with pytest.raises(ValueError, match=r"TrainConfig.trajectory_backward: unknown 'fast'; known: \['manual', 'autograd'\]"):
        fine_tune(gripper_model, tr, "focus", ROPE,
                  finetune_config(examples="trajectories", gamma=0.05, trajectory_backward="fast"), in_place=False)


def test_the_finetune_benchmark_compares_both_backwards_in_one_run(tmp_path):
    """benchmarks/finetune_speed.py --backward both prints the same-run ratio and how far the two
    fine-tuned models' predictions are apart, as ``name value`` lines."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    out = subprocess.run(
        [sys.executable, str(root / "benchmarks/finetune_speed.py"), "--iterations", "0",
         "--episodes-per-iteration", "3", "--repeat", "2", "--backward", "both",
         "--episode-lengths", "2,6"],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
        env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert out.returncode == 0, out.stderr[-2000:]
    lines = dict(line.split(" ", 1) for line in out.stdout.splitlines() if " " in line)
    # the ratio is autograd's CPU seconds over manual's, as printed (to 0.05 s, their rounding)
    auto_s, manual_s = (float(lines[k]) for k in ("finetune_cpu_seconds_it0_autograd", "finetune_cpu_seconds_it0"))
    speedup = float(lines["finetune_backward_speedup_it0"])
    assert (auto_s - 0.05) / (manual_s + 0.05) - 0.005 <= speedup <= (auto_s + 0.05) / max(manual_s - 0.05, 1e-9) + 0.005
    assert float(lines["finetune_prediction_difference_max_it0"]) < 1e-3  # 2 x 1 steps: rounding
    assert {"finetune_seconds_it0", "finetune_seconds_it0_autograd", "finetune_steps_it0"} <= set(lines)
    assert "iteration 0 (manual)" in out.stderr and "iteration 0 (autograd)" in out.stderr
    bad = subprocess.run([sys.executable, str(root / "benchmarks/finetune_speed.py"),
                          "--episode-lengths", "5,2"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--episode-lengths: expected LO,HI" in bad.stderr
    # a model without the hand-written backward: nothing to compare, said in one line
    from focus_drake.learning.checkpoint import save_dynamics

    centroid = tmp_path / "centroid.pt"
    save_dynamics(DynamicsModel(ROPE, DynamicsConfig(hidden=(8,))), centroid)
    none = subprocess.run([sys.executable, str(root / "benchmarks/finetune_speed.py"), "--model", str(centroid),
                           "--backward", "both"], capture_output=True, text=True, timeout=120)
    assert none.returncode == 2 and "has no hand-written backward" in none.stderr
    assert len(none.stderr.strip().splitlines()) == 1


def test_an_empty_batch_adds_nothing(gripper_model):
    model = copy.deepcopy(gripper_model)
    model.zero_grad(set_to_none=True)
    rollout = bptt.ManualRollout(model)
    pred = rollout.forward(torch.zeros(0, ROPE.state_dim), torch.zeros(0, 4, ROPE.action_dim),
                           torch.zeros(0, dtype=torch.long))
    assert pred.shape == (0, 4, ROPE.state_dim)
    rollout.backward(torch.zeros_like(pred))
    assert all(p.grad is None for p in model.parameters())
