"""The open-loop MDE (issue 25, item 3): cumulative labels from each episode's first state,
the previous error as an input (in training and along a planner's tree), calibration figures
and the accuracy at d_max that is undefined without a label below d_max."""

import numpy as np
import pytest
import torch

from focus_drake.data import Transitions
from focus_drake.learning.mde.config import MDEConfig, patch_levels_for
from focus_drake.learning.mde.estimator import ModelDeviationEstimator
from focus_drake.learning.mde.calibration import accuracy_at_threshold, calibration
from focus_drake.learning.mde.dataset import episode_segments, open_loop_dataset
from focus_drake.planning.mde_inputs import chained_errors
from mde_problems import ROPE, free_space_dynamics, random_actions, random_ropes


def biased_dynamics(states, actions):
    """The free-space model with a constant drift: its open-loop error grows step by step."""
    out = free_space_dynamics(states, actions)
    out[:, :75] += 0.004
    return out


def episodes(rng, lengths):
    """Observed episodes (free-space dynamics plus noise) as Transitions, trajectory by
    trajectory, rows shuffled (labels must follow trajectory and step, not row order)."""
    parts = []
    for e, t in enumerate(lengths):
        s = [random_ropes(rng, 1, spread=0.2)[0]]
        acts = []
        for _ in range(t):
            a = random_actions(rng, s[-1][None])[0]
            nxt = free_space_dynamics(s[-1][None], a[None])[0]
            nxt[:75] += rng.normal(0, 0.003, 75)
            acts.append(a)
            s.append(nxt)
        s, acts = np.array(s), np.array(acts)
        parts.append(Transitions(s[:-1], acts, s[1:], np.zeros(t, bool), np.full(t, e),
                                 np.arange(t), {}))
    tr = Transitions.concatenate(parts)
    return tr.subset(rng.permutation(len(tr)))


def test_cumulative_labels_equal_a_hand_rollout():
    rng = np.random.default_rng(0)
    tr = episodes(rng, [5, 3])
    ds, info = open_loop_dataset(tr, ROPE, biased_dynamics)
    assert info["episodes"] == 2 and info["restarts"] == 0
    np.testing.assert_array_equal(info["rows"], np.arange(len(tr)))
    for e in (0, 1):
        rows = np.flatnonzero(tr.trajectory == e)
        rows = rows[np.argsort(tr.step[rows])]
        pred = tr.states[rows[0]].copy()
        previous = 0.0
        for r in rows:  # the hand rollout: s^_0 = s_0, s^_{t+1} = f(s^_t, a_t)
            nxt = biased_dynamics(pred[None], tr.actions[r][None])[0]
            label = float(np.linalg.norm(nxt[:75] - tr.next_states[r][:75]))
            np.testing.assert_allclose(ds.states[r], pred)
            np.testing.assert_allclose(ds.predicted_next[r], nxt)
            np.testing.assert_allclose(ds.labels[r], label)
            np.testing.assert_allclose(ds.previous_errors[r], previous)
            np.testing.assert_array_equal(ds.next_states[r], tr.next_states[r])
            pred, previous = nxt, label
    # The drift accumulates: open-loop labels at the last step exceed the one-step ones.
    last = np.flatnonzero((tr.trajectory == 0) & (tr.step == 4))[0]
    one_step = np.linalg.norm(biased_dynamics(tr.states[last][None], tr.actions[last][None])[0, :75]
                              - tr.next_states[last, :75])
    assert ds.labels[last] > 2 * one_step


def test_a_window_cuts_an_episode_into_pieces_rolled_out_from_their_own_start():
    """window = 3 on an episode of 7: pieces of 3, 3 and 1 edges, each from its observed first
    state (its previous error 0), the same labels as three episodes of those lengths."""
    rng = np.random.default_rng(3)
    tr = episodes(rng, [7])
    whole, _ = open_loop_dataset(tr, ROPE, biased_dynamics)
    cut, info = open_loop_dataset(tr, ROPE, biased_dynamics, window=3)
    order = np.argsort(tr.step)
    starts = [0, 3, 6]
    np.testing.assert_allclose(cut.previous_errors[order][starts], 0.0)
    np.testing.assert_allclose(cut.states[order][starts], tr.states[order][starts])
    # within the first piece the labels are the whole episode's; after a cut they restart
    np.testing.assert_allclose(cut.labels[order][:3], whole.labels[order][:3])
    assert cut.labels[order][3] < whole.labels[order][3]
    for start, length in zip(starts, (3, 3, 1)):
        piece = tr.subset(order[start:start + length])
        alone, _ = open_loop_dataset(piece, ROPE, biased_dynamics)
        np.testing.assert_allclose(cut.labels[order][start:start + length], alone.labels[np.argsort(piece.step)])
    with pytest.raises(ValueError, match="window"):
        open_loop_dataset(tr, ROPE, biased_dynamics, window=0)


def test_rollout_restarts_at_a_gap_and_after_a_diverged_step():
    rng = np.random.default_rng(1)
    tr = episodes(rng, [6])
    order = np.argsort(tr.step)
    tr = tr.subset(order)
    tr.states[3] = tr.states[3] + 0.05  # step 3 does not start where step 2 ended
    assert [len(s) for s in episode_segments(tr)] == [3, 3]
    ds, info = open_loop_dataset(tr, ROPE, biased_dynamics)
    assert info["episodes"] == 2 and ds.previous_errors[3] == 0.0
    np.testing.assert_array_equal(ds.states[3], tr.states[3])
    # max_error: a rollout further than that from the observation restarts there
    _, info = open_loop_dataset(tr, ROPE, biased_dynamics, max_error=1e-6)
    assert info["restarts"] >= 1


def test_previous_error_is_an_input_the_mde_learns_to_use():
    rng = np.random.default_rng(2)
    n = 768
    states = random_ropes(rng, n)
    actions = random_actions(rng, states)
    pred = free_space_dynamics(states, actions)
    previous = rng.uniform(0.0, 0.06, n)
    labels = previous + 0.005  # the error only the previous error can tell
    from focus_drake.learning.mde.dataset import MDEDataset

    ds = MDEDataset(states, actions, pred, pred, labels, ROPE, previous)
    cfg = MDEConfig(use_voxels=False, previous_error_input=True, mlp_hidden=(64,),
                    head_hidden=32, lr=3e-3)
    mde = ModelDeviationEstimator(ROPE, cfg, seed=0)
    assert mde.uses_previous_error
    torch.manual_seed(0)
    mde.train(ds, epochs=15, seed=0)
    low = mde.predict_error(states[:64], actions[:64], pred[:64], np.full(64, 0.005))
    high = mde.predict_error(states[:64], actions[:64], pred[:64], np.full(64, 0.05))
    assert np.mean(high) > np.mean(low) + 0.02
    assert np.corrcoef(mde.predict_on(ds), labels)[0, 1] > 0.9
    # the one-step MDE has no such input: previous_errors are ignored
    plain = ModelDeviationEstimator(ROPE, MDEConfig(use_voxels=False), seed=0)
    assert not plain.uses_previous_error
    np.testing.assert_array_equal(plain.predict_error(states[:4], actions[:4], pred[:4]),
                                  plain.predict_error(states[:4], actions[:4], pred[:4], np.ones(4)))
    with pytest.raises(ValueError, match="previous_errors must be"):
        mde.predict_error(states[:4], actions[:4], pred[:4], np.ones(3))


class ChainMDE:
    """Predicts the previous error plus 0.01: along a path, edge k's error is 0.01 (k + 1)
    exactly when each edge reads the one before it (and the root reads 0)."""

    uses_previous_error = True

    def predict_error(self, states, actions, next_states, previous_errors=None):
        assert previous_errors is not None and len(previous_errors) == len(states)
        return np.asarray(previous_errors, float) + 0.01


def test_planner_tree_passes_the_parent_nodes_error():
    from focus_drake.planning.rrt import PlannerConfig, plan
    from focus_drake.planning.sampling import make_displacement_sampler

    start = random_ropes(np.random.default_rng(3), 1, spread=0.0)[0]
    goal = start[:3] + np.array([5.0, 0.0, 0.0])  # unreachable: the tree grows to the budget
    config = PlannerConfig(num_candidates=4, max_extensions=24, extensions_per_round=4,
                           smoothing_tries=0, d_max=10.0, time_limit_s=60.0)
    result = plan(start, goal, _Dyn(), ChainMDE(), None, make_displacement_sampler(ROPE, max_steps=3), ROPE, config,
                  rng=0)
    parents, errors = result.tree_parents, result.tree_errors
    assert len(parents) > 5
    for node in range(1, len(parents)):
        depth, p = 0, node
        while p > 0:
            p, depth = parents[p], depth + 1
        np.testing.assert_allclose(errors[node], 0.01 * depth)


class _Dyn:
    def predict(self, states, actions):
        return free_space_dynamics(np.asarray(states), np.asarray(actions))


def test_chained_errors_of_ragged_paths():
    x = np.zeros((5, 81))
    u = np.zeros((5, 6))
    out = chained_errors(ChainMDE(), x, u, x, [3, 2], [0.0, 0.5])
    np.testing.assert_allclose(out, [0.01, 0.02, 0.03, 0.51, 0.52])


def test_accuracy_at_d_max_is_undefined_without_a_label_below_it():
    labels = np.array([0.05, 0.08, 0.2])
    assert accuracy_at_threshold(np.full(3, 0.1), labels, 0.04) is None
    cal = calibration(np.full(3, 0.1), labels, 0.04)
    assert cal["accuracy_at_d_max"] is None and cal["labels_below_d_max"] == 0.0
    assert accuracy_at_threshold([0.01, 0.1], [0.02, 0.03], 0.04) == 0.5


def test_calibration_figures():
    labels = np.array([0.01, 0.02, 0.05, 0.10])
    predicted = labels / 10  # a 10x under-prediction
    cal = calibration(predicted, labels, 0.04, contact=np.array([False, False, True, True]))
    assert cal["ratio_of_means"] == pytest.approx(0.1)
    assert cal["free_space"]["mean_label"] == pytest.approx(0.015)
    assert cal["contact"]["mean_predicted"] == pytest.approx(0.0075)
    assert cal["accepted_above_d_max"] == pytest.approx(0.5)  # all accepted, half wrongly
    assert sum(b["edges"] for b in cal["by_label_quantile"]) == 4


def test_patch_levels_for_crop_sizes():
    assert patch_levels_for(16) == ((4, 32), (2, 64))
    assert patch_levels_for(32) == ((8, 32), (2, 64))
    with pytest.raises(ValueError, match="multiple of 4"):
        patch_levels_for(18)


def test_out_of_fold_labels_come_from_a_model_without_the_episode():
    """mde_label_policy = out_of_fold: each episode is labelled by a model refitted on the
    other folds (here a fake refit whose drift is the number of episodes it saw)."""
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.finetune import mde_labels

    rng = np.random.default_rng(4)
    tr = episodes(rng, [4, 4, 4, 4])
    seen = []

    class Refit:
        def __init__(self, subset):
            self.episodes = set(np.unique(subset.trajectory).tolist())
            seen.append(self.episodes)

        def predict(self, states, actions):
            out = free_space_dynamics(states, actions)
            out[:, :75] += 0.001 * len(self.episodes)
            return out

    cfg = OnlineConfig(pretrained="x", mde_label_policy="out_of_fold", mde_label_folds=2)
    ds, contact, info = mde_labels(cfg, ROPE, None, tr, Refit)
    assert info["folds"] == 2 and len(ds) == len(tr) == len(contact)
    assert seen == [{1, 3}, {0, 2}]  # interleaved folds, each model without its fold
    in_sample, _, _ = mde_labels(OnlineConfig(pretrained="x"), ROPE, biased_dynamics, tr)
    assert len(in_sample) == len(tr) and np.all(in_sample.previous_errors >= 0)
