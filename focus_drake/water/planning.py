"""The watering planning problem: action sampler, feasibility, projection and target sampler for
the planner (pure numpy, no Drake; :meth:`focus_drake.water.env.WaterEnvironment.planning_problem`
builds it from the scenario)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from focus_drake.water.scenario import WateringScenario


def make_water_planning_problem(scenario: WateringScenario, max_steps: int = 1):
    """The :class:`focus_drake.planning.problem.PlanningProblem` of a watering scenario (pure numpy; see
    :meth:`WaterEnvironment.planning_problem`)."""
    from focus_drake.water.domain import CONTAINER_ANGLE, TARGET_VOLUME
    from focus_drake.planning.problem import PlanningProblem

    if max_steps < 1:
        raise ValueError(f"planning_problem: max_steps must be >= 1, got {max_steps}")
    ws, pl = scenario.workspace, scenario.planning
    lower = np.array([ws.x[0], ws.y[0], ws.angle[0]], dtype=float)
    upper = np.array([ws.x[1], ws.y[1], ws.angle[1]], dtype=float)
    slack = np.array([0.02, 0.02, 0.05])
    pose = [0, 1, CONTAINER_ANGLE]

    def sample_actions(state, num_candidates, rng):
        current = np.asarray(state, dtype=float)[pose]
        heading = rng.uniform(0.0, 2.0 * np.pi, num_candidates)
        length = rng.uniform(0.0, pl.max_displacement_xy, num_candidates)
        d_angle = rng.uniform(-pl.max_delta_angle, pl.max_delta_angle, num_candidates)
        delta = np.stack([length * np.cos(heading), length * np.sin(heading), d_angle], axis=1)
        actions = np.clip(current[None, :] + delta, lower, upper)
        steps = rng.integers(1, max_steps + 1, size=num_candidates)
        return actions, steps

    def feasible(states, actions, next_states):
        actions = np.atleast_2d(np.asarray(actions, dtype=float))
        next_states = np.atleast_2d(np.asarray(next_states, dtype=float))
        ok = np.all((actions >= lower - 1e-9) & (actions <= upper + 1e-9), axis=1)
        p = next_states[:, pose]
        ok &= np.all((p >= lower - slack) & (p <= upper + slack), axis=1)
        return ok & np.isfinite(next_states).all(axis=1)

    scale = np.array([1.0, 1.0, pl.angle_scale, pl.volume_scale])

    def projection(states):
        states = np.atleast_2d(np.asarray(states, dtype=float))
        return states[:, [0, 1, CONTAINER_ANGLE, TARGET_VOLUME]] * scale

    box_lo = np.r_[lower, 0.0] * scale
    box_hi = np.r_[upper, 1.0] * scale

    def sample_target(rng):
        return rng.uniform(box_lo, box_hi)

    angle_weight = pl.max_displacement_xy / pl.max_delta_angle

    def action_norm(deltas):
        deltas = np.atleast_2d(np.asarray(deltas, dtype=float))
        return np.maximum(np.linalg.norm(deltas[:, :2], axis=1), np.abs(deltas[:, 2]) * angle_weight)

    return PlanningProblem(feasible=feasible, sample_actions=sample_actions, projection=projection,
                           sample_target=sample_target, action_norm=action_norm)
