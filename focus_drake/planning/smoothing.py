"""Shortcut smoothing of a planned path through the learned model.

A try picks two states i < j of the path and replaces the actions between them by a straight
sequence that moves the action's reference entries (rope: the grippers) from where they are at
state i to where they are at state j, in fewer steps than the original sub-path. The new
sub-path and the unchanged rest of the actions are re-propagated through the dynamics model
(the rope ends up elsewhere, so everything after i changes) and re-checked: every new edge must
be feasible and under d_max; edges of the rest may keep a random accept they already had; the
end must stay in the goal (or, for a plan that missed it, get no farther from it). A plan is
therefore never made longer or invalid.

Tries run in batches of ``parallel``: that many (i, j) pairs are drawn against the current path,
their sub-paths are rolled out together (one dynamics call per step for the whole batch), the
goal test is applied first, then feasibility (one call) and the MDE (one call) on the survivors;
of the valid tries the one that removes the most actions is applied (ties: the first drawn).
``parallel=1`` is the original one-try-after-the-other loop. A batch can apply one shortcut
only (its other tries were made against the path before it), so a batch of 8 trades a little
shortening for 8x fewer model, feasibility and MDE calls.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from focus_drake.domains.base import Domain
from focus_drake.planning.mde_inputs import chained_errors


@dataclass
class SmoothingResult:
    states: np.ndarray  # (T+1, S)
    actions: np.ndarray  # (T, A)
    errors: np.ndarray  # (T,), NaN without an MDE
    random_accepted: np.ndarray  # (T,) bool
    shortcuts: int  # tries that were accepted
    propagations: int  # model transitions spent


def full_norm(deltas: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.asarray(deltas, dtype=float), axis=-1)


def rollout(
    start_state: np.ndarray,
    actions: np.ndarray,
    dynamics,
    mde,
    feasible,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Open-loop rollout of a single action sequence: (states (T+1, S), errors (T,), feasible
    (T,)). One batch-1 model call per step: a path is inherently sequential."""
    states = [np.asarray(start_state, dtype=float).reshape(1, -1)]
    errors = np.full(len(actions), np.nan)
    ok = np.ones(len(actions), dtype=bool)
    for t, action in enumerate(np.asarray(actions, dtype=float)):
        a = action.reshape(1, -1)
        nxt = np.asarray(dynamics.predict(states[-1], a), dtype=float).reshape(1, -1)
        if mde is not None:
            previous = errors[t - 1] if t > 0 else 0.0
            errors[t] = float(chained_errors(mde, states[-1], a, nxt, [1], [previous])[0])
        ok[t] = bool(np.isfinite(nxt).all())
        if feasible is not None:
            ok[t] &= bool(np.asarray(feasible(states[-1], a, nxt)).reshape(-1)[0])
        states.append(nxt)
    return np.concatenate(states, axis=0), errors, ok


def rollout_many(starts: np.ndarray, action_seqs: list, dynamics) -> list:
    """Open-loop rollouts of several action sequences (ragged lengths) from ``starts`` (P, S):
    one batched dynamics call per step over the sequences still running. Returns a list of
    (T_p + 1, S) state arrays."""
    lengths = np.array([len(a) for a in action_seqs], dtype=np.int64)
    num = len(action_seqs)
    horizon = int(lengths.max()) if num else 0
    dim = starts.shape[1]
    states = np.empty((horizon + 1, num, dim))
    states[0] = starts
    for t in range(horizon):
        idx = np.flatnonzero(lengths > t)
        u = np.stack([action_seqs[p][t] for p in idx])
        states[t + 1, idx] = np.asarray(dynamics.predict(states[t, idx], u),
                                        dtype=float).reshape(idx.size, dim)
    return [states[: lengths[p] + 1, p] for p in range(num)]


def shortcut_smooth(
    states: np.ndarray,
    actions: np.ndarray,
    errors: np.ndarray,
    random_accepted: np.ndarray,
    goal,
    dynamics,
    mde,
    feasible,
    domain: Domain,
    *,
    d_max: float,
    tries: int,
    max_step: float,
    rng: np.random.Generator,
    action_norm: Callable[[np.ndarray], np.ndarray] | None = None,
    parallel: int = 1,
) -> SmoothingResult:
    """Shortcut smoothing (see module docstring). ``max_step`` bounds ``action_norm`` of each
    straight step (rope: 0.10 m per gripper with :func:`~focus_drake.planning.sampling.
    per_point_max_norm`); ``action_norm`` defaults to the L2 norm of the whole step;
    ``parallel`` tries are rolled out per batch."""
    if parallel < 1:
        raise ValueError(f"shortcut_smooth: parallel must be >= 1, got {parallel}")
    norm = action_norm or full_norm
    ref = list(domain.action_reference_indices)
    states = np.asarray(states, dtype=float).copy()
    actions = np.asarray(actions, dtype=float).copy()
    errors = np.asarray(errors, dtype=float).copy()
    random_accepted = np.asarray(random_accepted, dtype=bool).copy()
    goal_reached = bool(domain.goal_reached(states[-1:], goal)[0])
    best_distance = float(domain.goal_distance(states[-1:], goal)[0])
    shortcuts = 0
    propagations = 0
    remaining = tries
    while remaining > 0:
        horizon = len(actions)
        if horizon < 2:
            break
        batch = min(parallel, remaining)
        remaining -= batch
        # Draw the batch's pairs first (the stream does not depend on what they turn into).
        tries_i, seqs, keeps, saved = [], [], [], []
        for _ in range(batch):
            i, j = np.sort(rng.choice(horizon + 1, size=2, replace=False))
            if j - i < 2:
                continue  # one action replaced by one action cannot be shorter
            delta = states[j, ref] - states[i, ref]
            size = float(norm(delta[None, :])[0])
            steps = max(1, int(np.ceil(size / max_step - 1e-9))) if max_step > 0 else j - i
            if steps >= j - i:
                continue
            fractions = np.arange(1, steps + 1, dtype=float)[:, None] / steps
            # The action is the reference entries' target, so the straight line is in their
            # space.
            straight = states[i, ref][None, :] + fractions * delta[None, :]
            tries_i.append(i)
            seqs.append(np.concatenate([straight, actions[j:]], axis=0))
            keeps.append(np.concatenate([np.zeros(steps, bool), random_accepted[j:]]))
            saved.append((j - i) - steps)
        if not seqs:
            continue
        rolled = rollout_many(states[tries_i], seqs, dynamics)
        propagations += sum(len(a) for a in seqs)
        # Cheap test first: the end must stay in the goal (or get no farther from it).
        ends = np.stack([r[-1] for r in rolled])
        finite = np.array([np.isfinite(r).all() for r in rolled])
        if goal_reached:
            keep_end = np.asarray(domain.goal_reached(ends, goal), dtype=bool) & finite
        else:
            with np.errstate(invalid="ignore"):
                keep_end = (np.asarray(domain.goal_distance(ends, goal), dtype=float)
                            <= best_distance) & finite
        cand = np.flatnonzero(keep_end)
        if cand.size == 0:
            continue
        lengths = np.array([len(seqs[c]) for c in cand])
        x = np.concatenate([rolled[c][:-1] for c in cand])
        u = np.concatenate([seqs[c] for c in cand])
        xn = np.concatenate([rolled[c][1:] for c in cand])
        starts = np.cumsum(lengths) - lengths
        ok = np.ones(len(x), dtype=bool)
        if feasible is not None:
            ok &= np.asarray(feasible(x, u, xn), dtype=bool).reshape(len(x))
        feasible_try = np.logical_and.reduceat(ok, starts)
        err = np.full(len(x), np.nan)
        under = np.ones(len(x), dtype=bool)
        if mde is not None:
            sel = np.flatnonzero(np.repeat(feasible_try, lengths))
            if sel.size:
                # each try's sub-path starts from the error at its first state (state i: the
                # error of the edge into it, 0 at the start; planning.mde_inputs)
                first = np.array([errors[tries_i[c] - 1] if tries_i[c] > 0 else 0.0
                                  for c in cand[feasible_try]])
                err[sel] = chained_errors(mde, x[sel], u[sel], xn[sel], lengths[feasible_try],
                                          first)
            under = err < d_max
        keep_all = np.concatenate([keeps[c] for c in cand])
        valid = np.logical_and.reduceat(ok & (under | keep_all), starts)
        if not valid.any():
            continue
        gains = np.array([saved[c] for c in cand])
        gains[~valid] = -1
        best = int(np.argmax(gains))  # first of the largest
        c = int(cand[best])
        sl = slice(starts[best], starts[best] + lengths[best])
        i = tries_i[c]
        states = np.concatenate([states[: i + 1], rolled[c][1:]], axis=0)
        actions = np.concatenate([actions[:i], seqs[c]], axis=0)
        errors = np.concatenate([errors[:i], err[sl]])
        random_accepted = np.concatenate([random_accepted[:i], keeps[c] & ~under[sl]])
        best_distance = float(domain.goal_distance(states[-1:], goal)[0])
        shortcuts += 1
    return SmoothingResult(states, actions, errors, random_accepted, shortcuts, propagations)
