"""Open-loop rollouts along recorded trajectories (pure torch, no Drake).

A recorded trajectory (an online episode: its executed plans joined) is used as the original
FOCUS code used it: one example, the model rolled out open loop from the trajectory's first
observed state along the executed actions, every predicted state compared with the observed one.

* :func:`trajectory_examples` - the examples of a :class:`~focus_drake.data.Transitions`: every
  unbroken run of consecutive executed transitions of one trajectory (a run ends at a trajectory
  boundary, a gap in the steps or a refused action), cut into consecutive pieces of at most
  ``window`` transitions. Returned as a padded index matrix and the lengths.
* :func:`ragged_rollout` - one batched rollout of examples of different lengths (no Python loop
  over examples): at step t only the examples still running are fed to the model, so padding
  costs nothing; the result is padded with zeros.

The MDE's cumulative labels along the same runs are :func:`focus_drake.learning.mde.dataset.open_loop_dataset`
(numpy, through the model's ``predict``; tested equal to the errors trajectory training measures).

Why pieces of at most ``window``: the original cut an episode longer than 100 states into pieces
of 100 (``ResultsToDynamicsDataset(traj_length=100)``,
link_bot_planning/scripts/online_rope_sim.py:190-196 and
link_bot_planning/src/link_bot_planning/results_to_dynamics_dataset.py:159-178). Here a piece
starts at the last observed state of the previous one, so no transition is lost at a cut (the
original dropped the one between two pieces).
"""

from __future__ import annotations


import numpy as np
import torch
import torch.nn.functional as F

from focus_drake.data import Transitions


def usable_mask(transitions: Transitions) -> np.ndarray:
    """Transitions that were executed (``feasible`` is True where the dataset records it)."""
    feasible = transitions.extra.get("feasible")
    if feasible is None:
        return np.ones(len(transitions), dtype=bool)
    return np.asarray(feasible, dtype=bool)


def executed_runs(transitions: Transitions) -> list[np.ndarray]:
    """Row indices of every unbroken run of consecutive executed transitions, each in step
    order (runs ordered by trajectory, then step)."""
    n = len(transitions)
    if n == 0:
        return []
    order = np.lexsort((transitions.step, transitions.trajectory))
    traj = transitions.trajectory[order]
    step = transitions.step[order]
    good = usable_mask(transitions)[order]
    # link[i]: order[i+1] directly continues order[i]
    link = (traj[1:] == traj[:-1]) & (step[1:] == step[:-1] + 1) & good[1:] & good[:-1]
    cuts = np.flatnonzero(~link) + 1
    return [order[piece] for piece in np.split(np.arange(n), cuts) if good[piece[0]]]


def trajectory_examples(transitions: Transitions, window: int | None = None):
    """(index (N, W) int64, lengths (N,) int64): the examples of trajectory training.

    Row k holds the transition rows of example k in step order, padded with its last row;
    ``lengths[k]`` is its number of transitions. ``window`` (None: no limit) is the longest
    example; a longer run is cut into consecutive pieces of ``window`` (the last one shorter).
    """
    if window is not None and int(window) < 1:
        raise ValueError(f"window must be >= 1 (or None), got {window}")
    pieces = []
    for run in executed_runs(transitions):
        size = len(run) if window is None else int(window)
        pieces.extend(run[i:i + size] for i in range(0, len(run), size))
    if not pieces:
        return np.zeros((0, 1), dtype=np.int64), np.zeros(0, dtype=np.int64)
    lengths = np.array([len(p) for p in pieces], dtype=np.int64)
    index = np.empty((len(pieces), int(lengths.max())), dtype=np.int64)
    for k, p in enumerate(pieces):
        index[k, :len(p)] = p
        index[k, len(p):] = p[-1]
    return index, lengths


def valid_steps(lengths: torch.Tensor, steps: int) -> torch.Tensor:
    """(B, steps) bool: step t of example b is inside its length."""
    return torch.arange(steps)[None, :] < torch.as_tensor(lengths)[:, None]


def ragged_rollout(model, states0: torch.Tensor, actions: torch.Tensor, lengths) -> torch.Tensor:
    """Open-loop rollout of B examples of different lengths in one batch.

    ``states0`` (B, S), ``actions`` (B, T, A), ``lengths`` (B,) with every length in 1..T ->
    predictions (B, T, S): prediction t of example b is the state after its action t, each step
    fed the previous prediction; zeros where ``t >= lengths[b]``. The model sees at step t only
    the examples still running (sorted by length, a shrinking prefix of the batch), so a batch
    costs the sum of its lengths, not B x T. Gradients flow as in ``model.rollout``.
    """
    lengths = torch.as_tensor(lengths, dtype=torch.long)
    b, t_max = actions.shape[0], actions.shape[1]
    if b == 0:
        return actions.new_zeros((0, t_max, states0.shape[-1]))
    order = torch.argsort(-lengths, stable=True)
    ordered = bool(torch.equal(order, torch.arange(b)))
    s = states0 if ordered else states0[order]
    a = actions if ordered else actions[order]
    running = (lengths[order][None, :] > torch.arange(t_max)[:, None]).sum(dim=1).tolist()
    out = []
    for t in range(t_max):
        n = running[t]
        if n == 0:
            break
        s = model(s[:n], a[:n, t])
        out.append(s if n == b else F.pad(s, (0, 0, 0, b - n)))
    pred = torch.stack(out, dim=1)
    if pred.shape[1] < t_max:
        pred = F.pad(pred, (0, 0, 0, t_max - pred.shape[1]))
    if ordered:
        return pred
    inverse = torch.empty_like(order)
    inverse[order] = torch.arange(b)
    return pred[inverse]
