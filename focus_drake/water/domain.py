"""The plant-watering domain.

State (9): controlled container [x, y, z, angle] (m, rad; the pose of its inner-floor centre
and its tilt about world +y), target container [x, y, z] (m, its inner-floor centre), control
volume and target volume (fractions of the initial volume; spilled = 1 - control - target).
Action (3): target [x, y, angle] of the controlled container (z is held).
Model error d: weighted sum of absolute differences over x, y, angle, control volume and target
volume (original weights 1, 1, 1, 0.5, 0.5: |d pose| + 0.5 |d target| + 0.5 |d control|).
Goal: at least 75% of the initial volume in the target with at most 2% spilled; the goal
distance (for "the plan ending closest to the goal") is the missing plus the excess fraction,
plus a small pull toward the target container while the goal is not reached (see
``WaterDomain.approach_weight``).
The dynamics model sees the controlled container's position relative to the target container
(the original's "target container relative x, y").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from focus_drake.domains.base import Domain, register_domain

STATE_NAMES = ("container_x", "container_y", "container_z", "container_angle",
               "target_x", "target_y", "target_z", "control_volume", "target_volume")
CONTAINER_POSITION = slice(0, 3)
CONTAINER_ANGLE = 3
TARGET_POSITION = slice(4, 7)
CONTROL_VOLUME = 7
TARGET_VOLUME = 8
DEFAULT_DISTANCE_WEIGHTS = (1.0, 1.0, 1.0, 0.5, 0.5)  # x, y, angle, control, target
GOAL_SLACK = 1e-12  # absorbs float rounding in the volume fractions

# The watering experiments' run settings (phi 5 j + 3, 27 episodes per iteration, planner limits,
# the 3 x 128 model, the validation sizes) are in focus_drake/water/configs/{online,validation}.yaml,
# read by the command line (focus_drake.runs.domain_configs); gamma and d_max are the domain's own
# (water_domain below) for a checkpoint without calibrated ones.


@dataclass(frozen=True)
class WaterDomain(Domain):
    """The watering :class:`Domain` with a volume goal instead of a goal point.

    A goal is ``(min_target_fraction, max_spilled_fraction)``; ``None`` means the task's
    (0.75, 0.02).
    """

    min_target_fraction: float = 0.75
    max_spilled_fraction: float = 0.02
    # Weight (1/m) of the container's horizontal distance to the target container in
    # goal_distance while the goal is not reached. Without it every state before the first
    # predicted pour is equally far from the goal, so a plan that misses the goal ends at its
    # start (the tree's first node wins the tie) and an episode executes nothing. 0.02/m keeps
    # it below a 1% pour anywhere in the workspace.
    approach_weight: float = 0.02

    def _goal(self, goal):
        if goal is None:
            return self.min_target_fraction, self.max_spilled_fraction
        g = [float(v) for v in np.asarray(goal, dtype=float).reshape(-1)]
        if len(g) != 2:
            raise ValueError(f"water goal must be (min_target_fraction, max_spilled_fraction), got {goal}")
        return g[0], g[1]

    def spilled_fraction(self, states):
        return 1.0 - states[..., CONTROL_VOLUME] - states[..., TARGET_VOLUME]

    @property
    def goal_distance_unit(self) -> str:
        """What a printed goal distance is (:meth:`goal_distance`): fractions of the water, not m."""
        return (f"(water fractions missing from the target or spilled past the goal, plus {self.approach_weight:g}"
                " per m from the target while not reached; 0: reached)")

    def goal_distance(self, states, goal=None):
        """How far batched states are from the goal (B,): the missing target fraction plus the
        excess spilled fraction plus, while that is > 0, ``approach_weight`` times the
        container's horizontal distance to the target container; 0 exactly when the goal is
        reached."""
        lo, hi = self._goal(goal)
        # The slack of goal_reached, so that the distance is 0 exactly where the goal is reached.
        missing = lo - GOAL_SLACK - states[..., TARGET_VOLUME]
        excess = self.spilled_fraction(states) - hi - GOAL_SLACK
        offset = states[..., 0:2] - states[..., TARGET_POSITION][..., 0:2]
        if isinstance(states, np.ndarray):
            base = np.maximum(missing, 0.0) + np.maximum(excess, 0.0)
            return base + self.approach_weight * np.linalg.norm(offset, axis=-1) * (base > 0)
        base = missing.clamp(min=0.0) + excess.clamp(min=0.0)
        return base + self.approach_weight * offset.norm(dim=-1) * (base > 0)

    def goal_reached(self, states, goal=None):
        lo, hi = self._goal(goal)
        return (states[..., TARGET_VOLUME] >= lo - GOAL_SLACK) & (self.spilled_fraction(states) <= hi + GOAL_SLACK)

    def node_point(self, states):
        """The controlled container's position (inner-floor centre, m), (B, 3): a tree node is
        drawn there (the reference point, the target container, is the same for every node)."""
        return states[..., CONTAINER_POSITION]


def water_domain(distance_weights=DEFAULT_DISTANCE_WEIGHTS) -> WaterDomain:
    """The watering domain; ``distance_weights`` over (x, y, angle, control, target volume)."""
    weights = tuple(float(w) for w in distance_weights)
    if len(weights) != 5:
        raise ValueError(f"water distance_weights needs 5 numbers (x, y, angle, control, target), got {weights}")
    return WaterDomain(
        name="water",
        state_dim=len(STATE_NAMES),
        action_dim=3,
        state_names=STATE_NAMES,
        gamma=0.10,
        d_max=0.07,
        centred_position_slices=((0, 3), (4, 7)),
        reference_slice=(4, 7),
        action_reference_indices=(0, 1, CONTAINER_ANGLE),
        distance_kind="weighted_l1",
        distance_indices=(0, 1, CONTAINER_ANGLE, CONTROL_VOLUME, TARGET_VOLUME),
        distance_weights=weights,
        goal_indices=(),
        goal_tolerance=0.0,
        d_max_ratio=0.07 / 0.10,
    )


register_domain("water", water_domain)
