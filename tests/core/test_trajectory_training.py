"""Trajectory training (each trajectory one example, rolled out open loop from its first state,
the product of consecutive masks) and the repeated epoch, on the toy rope (tests/support)."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from focus_drake.data import trajectories_to_transitions
from focus_drake.domains.base import get_domain
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
from focus_drake.learning.losses import (
    focus_weight, squared_error, trajectory_focus_weight, trajectory_low_initial_error_weight,
)
from focus_drake.learning.rollouts import (
    ragged_rollout, trajectory_examples,
)
from focus_drake.learning import trainer
from focus_drake.learning.trainer import build_segments, fine_tune, finetune_config, pretrain, pretrain_config

from toy_data import toy_trajectories  # tests/support

ROPE = get_domain("rope")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module", params=["centroid", "gripper"])
def source_model(request):
    """The centroid frame trains with autograd, the gripper frame with the hand-written backward
    (focus_drake.learning.bptt): every test below runs through both."""
    torch.manual_seed(0)
    model = DynamicsModel(ROPE, DynamicsConfig(hidden=(32, 32), frame=request.param))
    pretrain(model, trajectories_to_transitions(toy_trajectories(0, n_traj=8, steps=10)), ROPE,
             pretrain_config(epochs=3))
    return model


def episodes(lengths=(5, 9, 3, 12), seed=1):
    """Toy target episodes of the given lengths (distracting transitions included)."""
    trajs = [toy_trajectories(seed + k, n_traj=1, steps=n, follow=0.8, distract_prob=0.3)[0]
             for k, n in enumerate(lengths)]
    return trajectories_to_transitions(trajs)


# -- the product mask ---------------------------------------------------------------------
def test_product_mask_against_a_hand_computation():
    gamma, phi, j = 0.05, "0.5j+40", 2  # phi = 41 at j = 2
    e = torch.tensor([[0.01, 0.08, 0.03]])
    m = [1 - 1 / (1 + math.exp(-41 * (x - gamma))) for x in (0.0, 0.01, 0.08, 0.03)]
    expected = [m[0] * m[1], m[1] * m[2], m[2] * m[3]]  # the start state's error is 0
    got = trajectory_focus_weight(e, j, gamma, phi)
    assert got[0].tolist() == pytest.approx(expected, rel=1e-6)
    # At j = 0 with phi = 0.5 j every soft mask is 1/2: the product is 1/4, the first step too.
    assert trajectory_focus_weight(e, 0, gamma, "0.5j")[0].tolist() == pytest.approx([0.25] * 3)
    # The hard mask of LowInitialError: both neighbours below gamma (the start state is).
    hard = trajectory_low_initial_error_weight(torch.tensor([[0.01, 0.08, 0.03, 0.02]]), gamma)
    assert hard[0].tolist() == [1.0, 0.0, 0.0, 1.0]
    # No gradient through the weights.
    eg = e.clone().requires_grad_(True)
    assert not trajectory_focus_weight(eg, j, gamma, phi).requires_grad


# -- examples and the batched rollout ---------------------------------------------------------
def test_examples_are_whole_runs_cut_at_the_window():
    tr = episodes((5, 9, 3))
    index, lengths = trajectory_examples(tr)
    assert lengths.tolist() == [5, 9, 3]
    for row, n in zip(index, lengths):
        assert len(set(tr.trajectory[row[:n]])) == 1 and np.all(np.diff(tr.step[row[:n]]) == 1)
    index, lengths = trajectory_examples(tr, window=4)
    assert lengths.tolist() == [4, 1, 4, 4, 1, 3]  # every row used once:
    used = np.concatenate([row[:n] for row, n in zip(index, lengths)])
    assert sorted(used.tolist()) == list(range(len(tr)))
    # a refused action ends a run (and is in no example)
    tr.extra["feasible"] = np.ones(len(tr), bool)
    tr.extra["feasible"][2] = False
    _, lengths = trajectory_examples(tr)
    assert lengths.tolist() == [2, 2, 9, 3]


def test_ragged_rollout_equals_one_rollout_per_example(source_model):
    tr = episodes()
    index, lengths = trajectory_examples(tr)
    s, a = (torch.as_tensor(x, dtype=torch.float32) for x in (tr.states, tr.actions))
    idx = torch.as_tensor(index)
    pred = ragged_rollout(source_model, s[idx[:, 0]], a[idx], torch.as_tensor(lengths))
    for k, n in enumerate(lengths):
        alone = source_model.rollout(s[idx[k:k + 1, 0]], a[idx[k:k + 1, :n]])[0]
        torch.testing.assert_close(pred[k, :n], alone, rtol=1e-5, atol=1e-6)
        assert torch.all(pred[k, n:] == 0)
    # the MDE's open-loop labels (learning.mde.dataset.open_loop_dataset, through the numpy predict) are
    # the errors the trajectory fine-tune measures along the same examples (trainer._Trajectories)
    from focus_drake.learning.mde.dataset import open_loop_dataset
    from focus_drake.learning.trainer import _Trajectories

    ds, info = open_loop_dataset(tr, ROPE, source_model.predict)
    label_of = np.empty(len(tr))
    label_of[info["rows"]] = ds.labels
    previous_of = np.empty(len(tr))
    previous_of[info["rows"]] = ds.previous_errors
    f = torch.float32
    examples = _Trajectories(index, lengths, *(torch.as_tensor(np.asarray(x), dtype=f)
                                               for x in (tr.states, tr.actions, tr.next_states)), ROPE)
    errors = examples.errors(source_model).numpy()
    for k, n in enumerate(lengths):
        rows = index[k, :n]
        np.testing.assert_allclose(label_of[rows], errors[k, :n], rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(previous_of[rows], np.concatenate([[0.0], errors[k, :n - 1]]),
                                   rtol=1e-4, atol=1e-6)


# -- the loss covers every step -----------------------------------------------------------------
@pytest.mark.parametrize("method", ["all_data", "focus", "low_initial_error"])
def test_trajectory_loss_covers_every_step(source_model, method):
    """The first mini-batch holds every example (batch > N): its loss, recorded as epoch 1's
    train_loss (computed before the update), is the mean over EVERY step of every episode of
    the rollout's squared error times the product mask, computed here one episode at a time."""
    tr = episodes()
    phi, gamma = "0.5j+40", 0.05  # a phi that is not 0 at j = 0
    cfg = finetune_config(epochs=1, batch_size=64, examples="trajectories", phi=phi, gamma=gamma)
    _, history = fine_tune(source_model, tr, method, ROPE, cfg, in_place=False)
    assert history.steps == 1
    terms = []
    with torch.no_grad():
        for traj in np.unique(tr.trajectory):
            rows = np.flatnonzero(tr.trajectory == traj)
            s0 = torch.as_tensor(tr.states[rows[:1]], dtype=torch.float32)
            a = torch.as_tensor(tr.actions[rows][None], dtype=torch.float32)
            target = torch.as_tensor(tr.next_states[rows][None], dtype=torch.float32)
            pred = source_model.rollout(s0, a)
            e = ROPE.distance(pred, target)
            w = {"all_data": torch.ones_like(e), "focus": trajectory_focus_weight(e, 0, gamma, phi),
                 "low_initial_error": trajectory_low_initial_error_weight(e, gamma)}[method]
            terms.append((squared_error(pred, target) * w)[0])
    expected = torch.cat(terms)
    assert len(expected) == len(tr)  # every transition of every episode is a term
    assert history.epochs[1]["train_loss"] == pytest.approx(float(expected.mean()), rel=1e-4)
    rec = history.epochs[0]
    assert rec["weights_of"] == "rollout steps" and sum(rec["weight_hist"]) == len(tr)


# -- the repeated epoch -------------------------------------------------------------------------
def test_repeat_shows_every_example_repeat_times_per_epoch(source_model, monkeypatch):
    tr = episodes()  # 4 examples
    seen = []
    original = trainer._Trajectories.batch

    def spy(self, rows):
        out = original(self, rows)
        if self.fixed is None and torch.is_grad_enabled():
            seen.append(out[0].clone())
        return out

    monkeypatch.setattr(trainer._Trajectories, "batch", spy)
    cfg = finetune_config(epochs=2, batch_size=5, examples="trajectories", repeat=3, gamma=ROPE.gamma)
    _, history = fine_tune(source_model, tr, "all_data", ROPE, cfg, in_place=False)
    # ceil(4 examples x 3 / 5) = 3 optimiser steps per epoch
    assert history.steps == 2 * math.ceil(4 * 3 / 5)
    rows = torch.cat(seen).tolist()
    assert len(rows) == 2 * 12 and all(rows.count(k) == 6 for k in range(4))
    # windows: the same arithmetic over transitions
    cfg = finetune_config(epochs=2, batch_size=32, repeat=4, gamma=ROPE.gamma)
    _, history = fine_tune(source_model, tr, "focus", ROPE, cfg, in_place=False)
    assert history.steps == 2 * math.ceil(len(tr) * 4 / 32)


# -- one-step is the old trainer ----------------------------------------------------------------
def old_one_step_fine_tune(model, transitions, cfg):
    """The one-step FOCUS fine-tune as the trainer did it before trajectory training (a copy
    of its loop, kept here as the reference)."""
    model = copy.deepcopy(model)
    seg = torch.as_tensor(build_segments(transitions, 1), dtype=torch.long)
    generator = torch.Generator().manual_seed(int(cfg.seed))
    torch.manual_seed(int(cfg.seed))
    s_all, a_all, ns_all = (torch.as_tensor(x, dtype=torch.float32) for x in
                            (transitions.states, transitions.actions, transitions.next_states))
    optimiser = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=cfg.lr)
    step = 0
    model.train()
    for _ in range(cfg.epochs):
        perm = torch.randperm(len(seg), generator=generator)
        for i in range(0, len(seg), cfg.batch_size):
            idx = seg[perm[i:i + cfg.batch_size]]
            pred = model.rollout(s_all[idx[:, 0]], a_all[idx])
            target = ns_all[idx]
            w = focus_weight(ROPE.distance(pred.detach(), target), step, cfg.gamma, cfg.phi)
            loss = (squared_error(pred, target) * w).mean()
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip_norm)
            optimiser.step()
            step += 1
    return model


def test_one_step_training_is_the_old_trainer_bit_for_bit(source_model):
    tr = episodes()
    cfg = finetune_config(epochs=2, batch_size=8, gamma=0.05)
    assert (cfg.examples, cfg.horizon, cfg.repeat) == ("windows", 1, 1)
    new, _ = fine_tune(source_model, tr, "focus", ROPE, cfg, in_place=False)
    old = old_one_step_fine_tune(source_model, tr, cfg)
    for (name, p_new), p_old in zip(new.named_parameters(), old.parameters()):
        assert torch.equal(p_new, p_old), name


def test_bad_training_settings_are_refused(source_model):
    tr = episodes()
    with pytest.raises(ValueError, match="TrainConfig.examples"):
        fine_tune(source_model, tr, "focus", ROPE, finetune_config(examples="episodes"), in_place=False)
    with pytest.raises(ValueError, match="TrainConfig.repeat"):
        fine_tune(source_model, tr, "focus", ROPE, finetune_config(repeat=0), in_place=False)


# -- a diverged rollout (issue 26) --------------------------------------------------------------
def diverged(lengths=(5, 9, 3, 12), bad=1, drop=False):
    """Toy episodes where episode ``bad``'s observed states after its first are 3e38 away: the
    model's rollout from its (ordinary) first state has a squared error that overflows.
    ``drop``: the same episodes without that one."""
    trajs = [toy_trajectories(1 + k, n_traj=1, steps=n, follow=0.8)[0] for k, n in enumerate(lengths)]
    trajs[bad]["states"][1:] = 3e38  # the error itself overflows float32
    return trajectories_to_transitions([t for k, t in enumerate(trajs) if not (drop and k == bad)])


def test_an_example_whose_loss_overflows_is_left_out_of_its_step_and_counted(source_model):
    cfg = finetune_config(epochs=3, batch_size=64, examples="trajectories", gamma=0.05)
    tuned, history = fine_tune(source_model, diverged(), "all_data", ROPE, cfg, in_place=False)
    # one batch per epoch holds all four examples; the diverged one is left out of each step
    assert (history.steps, history.nonfinite_examples_dropped, history.nonfinite_steps_skipped) == (3, 3, 0)
    assert all(bool(torch.isfinite(p).all()) for p in tuned.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(tuned.parameters(), source_model.parameters()))
    # the step's loss is the mean over the other examples' steps
    rest = diverged(drop=True)
    _, clean = fine_tune(source_model, rest, "all_data", ROPE, finetune_config(
        epochs=1, batch_size=64, examples="trajectories", gamma=0.05), in_place=False)
    assert history.epochs[1]["train_loss"] == pytest.approx(clean.epochs[1]["train_loss"], rel=1e-5)
    # finite data: nothing dropped, nothing recorded
    _, ok = fine_tune(source_model, rest, "focus", ROPE, cfg, in_place=False)
    assert (ok.nonfinite_examples_dropped, ok.nonfinite_steps_skipped) == (0, 0)
    assert "rollout_nonfinite_steps" not in ok.epochs[-1]


def test_a_batch_with_nothing_finite_still_stops_training(source_model):
    tr = diverged(lengths=(6,), bad=0)
    cfg = finetune_config(epochs=1, batch_size=64, examples="trajectories", gamma=0.05)
    with pytest.raises(trainer.TrainingError, match="loss is (inf|nan) at epoch 1, step 0"):
        fine_tune(source_model, tr, "all_data", ROPE, cfg, in_place=False)


def test_a_step_whose_gradient_is_not_finite_makes_no_update(source_model, monkeypatch):
    model = copy.deepcopy(source_model)
    loss = sum(p.sum() for p in model.parameters()) * torch.tensor(float("inf"))
    loss.backward()
    assert not trainer._finite_gradients(model)
    model.zero_grad(set_to_none=True)
    assert trainer._finite_gradients(model)
    # the first step's gradient reported non-finite: no update for it, the rest as usual
    calls = []
    monkeypatch.setattr(trainer, "_finite_gradients", lambda m: bool(calls.append(1)) or len(calls) > 1)
    cfg = finetune_config(epochs=2, batch_size=64, examples="trajectories", gamma=0.05, grad_clip_norm=None)
    tuned, history = fine_tune(source_model, episodes(), "all_data", ROPE, cfg, in_place=False)
    assert (history.steps, history.nonfinite_steps_skipped, len(calls)) == (1, 1, 2)
    # epoch 1 made no update: its record is the source model's
    assert history.epochs[1]["train_mean_error"] == pytest.approx(history.epochs[0]["train_mean_error"], rel=1e-6)


def test_the_epoch_record_counts_infinite_rollout_errors_instead_of_averaging_them(source_model):
    class Rollouts:  # a diverged rollout: one step's error infinite, one not a number
        def errors_and_weights(self, model, method, gamma, phi_fn, step):
            return np.array([0.01, np.inf, 0.03, np.inf]), np.ones(4)

    tr = episodes()
    rec = trainer._epoch_record(source_model, tr, "all_data", 0.05, trainer.parse_phi("0.5j"), 0, None,
                                None, None, 0.0, rollouts=Rollouts())
    assert rec["rollout_mean_error"] == pytest.approx(0.02) and rec["rollout_nonfinite_steps"] == 2
    assert rec["rollout_fraction_below_gamma"] == 0.5
    # the batched errors: a NaN rollout error is an infinite one (never below gamma)
    index, lengths = trajectory_examples(tr)
    s_all, a_all, ns_all = trainer._tensors(tr)
    examples = trainer._Trajectories(index, lengths, s_all, a_all, ns_all, ROPE)
    broken = copy.deepcopy(source_model)
    with torch.no_grad():
        next(broken.parameters()).fill_(float("nan"))
    e = examples.errors(broken)
    valid = trainer.valid_steps(examples.lengths, e.shape[1])
    assert bool(torch.isinf(e[valid]).all()) and bool((e[~valid] == 0).all())


def test_a_loss_whose_sum_overflows_makes_no_update_and_is_counted(source_model):
    """Every example's squared errors finite (targets 1e18 away: about 1e37 per step), their
    sum not: the step makes no update and is counted, instead of stopping training."""
    trajs = [toy_trajectories(1 + k, n_traj=1, steps=n, follow=0.8)[0] for k, n in enumerate((5, 9, 3, 12))]
    for t in trajs:
        t["states"][1:] = 1e18
    tr = trajectories_to_transitions(trajs)
    cfg = finetune_config(epochs=2, batch_size=64, examples="trajectories", gamma=0.05)
    with torch.no_grad():  # the premise: every step finite, the batch's mean not
        index, lengths = trajectory_examples(tr)
        s_all, a_all, ns_all = trainer._tensors(tr)
        rows, lengths, s0, acts, target = trainer._Trajectories(index, lengths, s_all, a_all, ns_all,
                                                                ROPE).batch(torch.arange(4))
        sq = squared_error(ragged_rollout(source_model, s0, acts, lengths), target)
        assert bool(torch.isfinite(sq).all()) and not math.isfinite(float(sq.sum()))
    tuned, history = fine_tune(source_model, tr, "all_data", ROPE, cfg, in_place=False)
    assert (history.steps, history.nonfinite_steps_skipped, history.nonfinite_examples_dropped) == (0, 2, 0)
    assert all(torch.equal(a, b) for a, b in zip(tuned.parameters(), source_model.parameters()))
