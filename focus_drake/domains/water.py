"""The plant-watering domain.

State (9): controlled container [x, y, z, angle] (m, rad; the pose of its inner-floor centre
and its tilt about world +y), target container [x, y, z] (m, its inner-floor centre), control
volume and target volume (fractions of the initial volume; spilled = 1 - control - target).
Action (3): target [x, y, angle] of the controlled container (z is held).
Model error d: weighted sum of absolute differences over x, y, angle, control volume and target
volume (original weights 1, 1, 1, 0.5, 0.5: |d pose| + 0.5 |d target| + 0.5 |d control|).
Goal: at least 75% of the initial volume in the target with at most 2% spilled.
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


@dataclass(frozen=True)
class WaterDomain(Domain):
    """The watering :class:`Domain` with a volume goal instead of a goal point.

    A goal is ``(min_target_fraction, max_spilled_fraction)``; ``None`` means the task's
    (0.75, 0.02).
    """

    min_target_fraction: float = 0.75
    max_spilled_fraction: float = 0.02

    def _goal(self, goal):
        if goal is None:
            return self.min_target_fraction, self.max_spilled_fraction
        g = [float(v) for v in np.asarray(goal, dtype=float).reshape(-1)]
        if len(g) != 2:
            raise ValueError(f"water goal must be (min_target_fraction, max_spilled_fraction), got {goal}")
        return g[0], g[1]

    def spilled_fraction(self, states):
        return 1.0 - states[..., CONTROL_VOLUME] - states[..., TARGET_VOLUME]

    def goal_distance(self, states, goal=None):
        """How far batched states are from the goal (B,): the missing target fraction plus the
        excess spilled fraction; 0 exactly when the goal is reached."""
        lo, hi = self._goal(goal)
        missing = lo - states[..., TARGET_VOLUME]
        excess = self.spilled_fraction(states) - hi
        if isinstance(states, np.ndarray):
            return np.maximum(missing, 0.0) + np.maximum(excess, 0.0)
        return missing.clamp(min=0.0) + excess.clamp(min=0.0)

    def goal_reached(self, states, goal=None):
        lo, hi = self._goal(goal)
        # A small slack absorbs float rounding in the volume fractions.
        return (states[..., TARGET_VOLUME] >= lo - 1e-12) & (self.spilled_fraction(states) <= hi + 1e-12)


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
    )


register_domain("water", water_domain)
