"""Samplers the RRT draws from: candidate actions, random targets, and the state projection.

The planner core (:mod:`focus_drake.planning.rrt`) knows none of these by name; a domain (or a
script) hands them in as callables with the signatures below, so the watering domain can plug in
its own.

* ``sample_actions(state (S,), num_candidates K, rng) -> (actions (K, A), num_steps (K,) int)``:
  the first action of each candidate edge and how many times it is applied. Step ``k > 0``
  re-applies the same displacement from wherever step ``k - 1`` ended
  (``action_k = state_k[action_reference_indices] + (action_0 - state_0[...])``).
  Optionally ``sample_actions.batched(states (E, S), K, rng) -> (actions (E*K, A), num_steps
  (E*K,))`` draws a whole round of the planner at once.
* ``sample_target(rng) -> (P,)``: a random target in projection space (optionally
  ``sample_target.batched(rng, m) -> (m, P)``).
* ``projection(states (B, S)) -> (B, P)``: the low-dimensional view of a state used for
  nearest-neighbour search and for choosing the candidate closest to a random target.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from focus_drake.domains.base import Domain

ActionSampler = Callable[[np.ndarray, int, np.random.Generator], tuple[np.ndarray, np.ndarray]]


def uniform_unit_vectors(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Directions uniform on the unit sphere, shape ``shape + (3,)`` (normalised Gaussians;
    the original sampled each angle uniformly, which crowds the poles)."""
    v = rng.standard_normal(shape + (3,))
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    # A zero-length Gaussian sample has probability zero but would divide by zero.
    n[n == 0.0] = 1.0
    return v / n


def make_displacement_sampler(
    domain: Domain,
    max_displacement: float = 0.10,
    max_steps: int = 1,
) -> ActionSampler:
    """Action sampler for domains whose action is a set of 3-D position targets (the rope's two
    grippers): per point a displacement of length U[0, max_displacement] m in a uniformly random
    direction, added to the point's current position (``state[action_reference_indices]``), and
    applied for U{1..max_steps} steps.
    """
    ref = np.asarray(domain.action_reference_indices, dtype=int)
    if len(ref) != domain.action_dim or domain.action_dim % 3 != 0:
        raise ValueError(
            f"make_displacement_sampler: domain '{domain.name}' action_dim={domain.action_dim} "
            "is not a set of 3-D position targets referenced to the state"
        )
    if max_displacement < 0 or max_steps < 1:
        raise ValueError(
            f"make_displacement_sampler: need max_displacement >= 0 (got {max_displacement}) "
            f"and max_steps >= 1 (got {max_steps})"
        )
    num_points = domain.action_dim // 3

    def sample_actions(state, num_candidates, rng):
        state = np.asarray(state, dtype=float)
        directions = uniform_unit_vectors(rng, (num_candidates, num_points))
        lengths = rng.uniform(0.0, max_displacement, size=(num_candidates, num_points, 1))
        displacement = (directions * lengths).reshape(num_candidates, domain.action_dim)
        actions = state[ref][None, :] + displacement
        steps = rng.integers(1, max_steps + 1, size=num_candidates)
        return actions, steps

    def batched(states, num_candidates, rng):
        """E origins (E, S) at once: (actions (E*K, A), steps (E*K,)); for E = 1 the same
        draws as ``sample_actions``."""
        states = np.asarray(states, dtype=float).reshape(-1, domain.state_dim)
        total = len(states) * num_candidates
        directions = uniform_unit_vectors(rng, (total, num_points))
        lengths = rng.uniform(0.0, max_displacement, size=(total, num_points, 1))
        displacement = (directions * lengths).reshape(len(states), num_candidates,
                                                      domain.action_dim)
        actions = (states[:, ref][:, None, :] + displacement).reshape(total, domain.action_dim)
        steps = rng.integers(1, max_steps + 1, size=total)
        return actions, steps

    sample_actions.batched = batched
    sample_actions.max_displacement = max_displacement
    sample_actions.max_steps = max_steps
    return sample_actions


def per_point_max_norm(deltas: np.ndarray) -> np.ndarray:
    """Size of an action step that moves several 3-D points: the largest per-point
    displacement, (B, 3n) -> (B,). Use as the planner's ``action_norm`` for the rope so that a
    shortcut step is never longer per gripper than a sampled one."""
    deltas = np.asarray(deltas, dtype=float)
    points = deltas.reshape(*deltas.shape[:-1], deltas.shape[-1] // 3, 3)  # also for B = 0
    return np.linalg.norm(points, axis=-1).max(axis=-1)


def default_projection(domain: Domain) -> Callable[[np.ndarray], np.ndarray]:
    """Projection for nearest-neighbour search: the domain's reference point (rope: centroid)
    followed by the state entries the action refers to (rope: both grippers) - 9 numbers."""
    ref = list(domain.action_reference_indices)

    def projection(states):
        states = np.atleast_2d(np.asarray(states, dtype=float))
        return np.concatenate([domain.reference_point(states), states[:, ref]], axis=1)

    return projection


def make_box_target_sampler(lower, upper) -> Callable[[np.random.Generator], np.ndarray]:
    """Targets uniform in the box [lower, upper] of projection space."""
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    if lower.shape != upper.shape or np.any(upper < lower):
        raise ValueError(f"make_box_target_sampler: bad box lower={lower} upper={upper}")

    def sample_target(rng):
        return rng.uniform(lower, upper)

    def batched(rng, m):
        """(m, P) targets; for m = 1 the same draw as ``sample_target``."""
        return rng.uniform(lower, upper, size=(m, lower.size))

    sample_target.batched = batched
    return sample_target
