"""The rope's planning pieces (beside :mod:`focus_drake.water.planning`; the RRT core only sees
the callables): the feasibility of candidate transitions and the target box of the rope's
projection.

A feasibility callable has the signature
``feasible(states (B, S), actions (B, A), next_states (B, S)) -> bool (B,)``.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from focus_drake.rope.domain import LEFT_GRIPPER, RIGHT_GRIPPER

Feasibility = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def make_rope_feasibility(
    workspace_lower,
    workspace_upper,
    max_gripper_distance: float,
    point_in_obstacle: Callable[[np.ndarray], np.ndarray] | None = None,
    reachable: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    segment_samples: int = 5,
) -> Feasibility:
    """Feasibility of bimanual rope transitions (actions = left then right gripper target).

    A transition is feasible when
      * both gripper targets, and both predicted gripper positions, are inside the workspace box
        [workspace_lower, workspace_upper] (m);
      * the targets are at most ``max_gripper_distance`` (m) apart (the rope is not
        over-stretched);
      * ``point_in_obstacle(points (M, 3)) -> bool (M,)``, if given, is False at
        ``segment_samples`` points along each gripper's straight path from its current
        position to its target (the end point included), so that a gripper cannot jump through
        a thin obstacle;
      * ``reachable(left (B, 3), right (B, 3)) -> bool (B,)``, if given (robot kinematics; None
        for the floating grippers of the source scene), is True for the targets.

    The callable has ``stages``: (geometric tests, inverse kinematics), applied in that order
    (each on the survivors of the previous one) by ``feasible`` itself and by the planner's
    lazy checks, which run the MDE between the two.
    """
    lower = np.asarray(workspace_lower, dtype=float).reshape(3)
    upper = np.asarray(workspace_upper, dtype=float).reshape(3)
    if np.any(upper <= lower):
        raise ValueError(
            f"make_rope_feasibility: workspace_upper {upper} must exceed workspace_lower {lower}"
        )
    if not max_gripper_distance > 0:
        raise ValueError(
            f"make_rope_feasibility: max_gripper_distance must be > 0, got {max_gripper_distance}"
        )
    if segment_samples < 1:
        raise ValueError(
            f"make_rope_feasibility: segment_samples must be >= 1, got {segment_samples}")
    # Fractions along the path; 0 (the current position) is already known to be free.
    fractions = np.arange(1, segment_samples + 1, dtype=float) / segment_samples

    def inside(points):
        return np.all((points >= lower) & (points <= upper), axis=-1)

    def geometric(states, actions, next_states):
        """Workspace, stretch and obstacle tests (the obstacle lookups only where the others
        passed)."""
        states = np.atleast_2d(np.asarray(states, dtype=float))
        actions = np.atleast_2d(np.asarray(actions, dtype=float))
        next_states = np.atleast_2d(np.asarray(next_states, dtype=float))
        left, right = actions[:, 0:3], actions[:, 3:6]
        ok = inside(left) & inside(right)
        ok &= inside(next_states[:, LEFT_GRIPPER]) & inside(next_states[:, RIGHT_GRIPPER])
        ok &= np.linalg.norm(left - right, axis=1) <= max_gripper_distance
        if point_in_obstacle is not None and ok.any():
            idx = np.flatnonzero(ok)
            start = np.stack([states[idx][:, LEFT_GRIPPER], states[idx][:, RIGHT_GRIPPER]],
                             axis=1)
            end = np.stack([left[idx], right[idx]], axis=1)  # (b, 2, 3)
            path = start[:, None] + fractions[None, :, None, None] * (end - start)[:, None]
            hit = np.asarray(point_in_obstacle(path.reshape(-1, 3)), dtype=bool)
            ok[idx] = ~hit.reshape(idx.size, -1).any(axis=1)
        return ok

    def kinematic(states, actions, next_states):
        """The robot can reach the targets (inverse kinematics: the expensive test)."""
        actions = np.atleast_2d(np.asarray(actions, dtype=float))
        return np.asarray(reachable(actions[:, 0:3], actions[:, 3:6]),
                          dtype=bool).reshape(len(actions))

    def feasible(states, actions, next_states):
        ok = geometric(states, actions, next_states)
        # Inverse kinematics only where the cheaper tests passed.
        if reachable is not None and ok.any():
            idx = np.flatnonzero(ok)
            ok[idx] = kinematic(np.atleast_2d(states)[idx], np.atleast_2d(actions)[idx],
                                np.atleast_2d(next_states)[idx])
        return ok

    # The planner runs its MDE between the cheap and the expensive stage (rrt.feasibility_stages).
    feasible.stages = (geometric,) if reachable is None else (geometric, kinematic)

    return feasible


def rope_target_box(workspace_lower, workspace_upper) -> tuple[np.ndarray, np.ndarray]:
    """Projection-space box for the rope's default projection (centroid, left, right gripper):
    the workspace box three times over."""
    lo = np.asarray(workspace_lower, dtype=float).reshape(3)
    hi = np.asarray(workspace_upper, dtype=float).reshape(3)
    return np.tile(lo, 3), np.tile(hi, 3)
