"""Shortcut smoothing of a planned path through the learned model.

A try picks two states i < j of the path and replaces the actions between them by a straight
sequence that moves the action's reference entries (rope: the grippers) from where they are at
state i to where they are at state j, in fewer steps than the original sub-path. The new
sub-path and the unchanged rest of the actions are re-propagated through the dynamics model
(the rope ends up elsewhere, so everything after i changes) and re-checked: every new edge must
be feasible and under d_max; edges of the rest may keep a random accept they already had; the
end must stay in the goal (or, for a plan that missed it, get no farther from it). A plan is
therefore never made longer or invalid.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from focus_drake.domains.base import Domain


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
            errors[t] = float(np.asarray(mde.predict_error(states[-1], a, nxt)).reshape(-1)[0])
        ok[t] = bool(np.isfinite(nxt).all())
        if feasible is not None:
            ok[t] &= bool(np.asarray(feasible(states[-1], a, nxt)).reshape(-1)[0])
        states.append(nxt)
    return np.concatenate(states, axis=0), errors, ok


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
) -> SmoothingResult:
    """Shortcut smoothing (see module docstring). ``max_step`` bounds ``action_norm`` of each
    straight step (rope: 0.10 m per gripper with :func:`~focus_drake.planning.sampling.
    per_point_max_norm`); ``action_norm`` defaults to the L2 norm of the whole step."""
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
    for _ in range(tries):
        horizon = len(actions)
        if horizon < 2:
            break
        i, j = np.sort(rng.choice(horizon + 1, size=2, replace=False))
        if j - i < 2:
            continue  # one action replaced by one action cannot be shorter
        delta = states[j, ref] - states[i, ref]
        size = float(norm(delta[None, :])[0])
        steps = max(1, int(np.ceil(size / max_step - 1e-9))) if max_step > 0 else j - i
        if steps >= j - i:
            continue
        fractions = np.arange(1, steps + 1, dtype=float)[:, None] / steps
        # The action is the reference entries' target, so the straight line is in their space.
        straight = states[i, ref][None, :] + fractions * delta[None, :]
        tail = actions[j:]
        new_actions = np.concatenate([straight, tail], axis=0)
        new_states, new_errors, new_ok = rollout(states[i], new_actions, dynamics, mde, feasible)
        propagations += len(new_actions)
        keeps_random_accept = np.concatenate([np.zeros(steps, bool), random_accepted[j:]])
        if mde is not None:
            under = new_errors < d_max
            valid = new_ok & (under | keeps_random_accept)
        else:
            under = np.ones(len(new_actions), dtype=bool)
            valid = new_ok
        if not valid.all():
            continue
        end = new_states[-1:]
        if goal_reached:
            if not bool(domain.goal_reached(end, goal)[0]):
                continue
        elif float(domain.goal_distance(end, goal)[0]) > best_distance:
            continue
        states = np.concatenate([states[: i + 1], new_states[1:]], axis=0)
        actions = np.concatenate([actions[:i], new_actions], axis=0)
        errors = np.concatenate([errors[:i], new_errors])
        random_accepted = np.concatenate([random_accepted[:i], keeps_random_accept & ~under])
        best_distance = float(domain.goal_distance(states[-1:], goal)[0])
        shortcuts += 1
    return SmoothingResult(states, actions, errors, random_accepted, shortcuts, propagations)
