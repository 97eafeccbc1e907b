"""The bimanual rope domain.

State (3 N + 6): N rope points (x, y, z) from the left end to the right end (3 N), then the left
gripper (3) and the right gripper (3), metres, world frame. N is the scenario's
``rope.num_points`` (25 in the shipped scenarios: a state of 81).
Action (6): target positions of the left and right gripper, metres, world frame.
Model error d: L2 norm of the rope-point difference over the full 3 N-vector.
Goal: any of the middle rope points within 0.045 m of the goal point (for 25 points: points
7..17, the middle 11; for N points the same fraction of the rope around its middle, see
:func:`goal_points`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from focus_drake.domains.base import Domain, register_domain

DEFAULT_NUM_POINTS = 25
# The layout of the default (25-point) rope. Code that may meet another point count uses the
# domain's own ``num_points`` / ``state_dim`` instead.
NUM_POINTS = DEFAULT_NUM_POINTS
ROPE_DIM = 3 * NUM_POINTS
# The grippers are the last six state entries whatever the point count.
LEFT_GRIPPER = slice(-6, -3)
RIGHT_GRIPPER = slice(-3, None)


def goal_points(num_points: int) -> tuple[int, ...]:
    """The rope points that may reach a goal: the middle ones, 5/24 of the rope either side of
    the middle point (25 points: 7..17 inclusive, as in the original)."""
    if num_points < 3:
        raise ValueError(f"a rope needs at least 3 points, got {num_points}")
    middle = (num_points - 1) // 2
    half = round(5 * (num_points - 1) / 24)
    return tuple(range(middle - half, middle + half + 1))


GOAL_POINTS = goal_points(DEFAULT_NUM_POINTS)  # rope points 7..17 inclusive


# Fields that follow from the number of points (the others, like goal_tolerance, may vary).
_LAYOUT_FIELDS = ("state_dim", "action_dim", "centred_position_slices", "reference_slice",
                  "action_reference_indices", "distance_indices", "goal_indices")


@dataclass(frozen=True)
class RopeDomain(Domain):
    """The rope :class:`Domain`; ``num_points`` sets the state layout (see the module docstring)."""

    num_points: int = DEFAULT_NUM_POINTS

    @property
    def rope_dim(self) -> int:
        return 3 * self.num_points

    @property
    def point_chain(self) -> bool:
        """The rope's state is its chain of points and the two grippers."""
        return True

    def crop_spec(self, **settings):
        """The MDE's voxel crop for this rope's state layout (its point count and the grippers'
        indices); ``settings``: size, resolution, ... of
        :class:`~focus_drake.voxels.crops.CropSpec`."""
        from focus_drake.voxels.crops import CropSpec

        n = self.num_points
        return CropSpec(num_points=n, left_gripper=3 * n, right_gripper=3 * n + 3, **settings)

    def rope_points(self, states) -> np.ndarray:
        """The rope's points ``(..., N, 3)`` of states ``(..., 3 N + 6)`` (m)."""
        states = np.asarray(states)
        return states[..., : self.rope_dim].reshape(*states.shape[:-1], self.num_points, 3)

    def gripper_positions(self, states) -> tuple[np.ndarray, np.ndarray]:
        """The left and right gripper positions ``(..., 3)`` of states ``(..., 3 N + 6)`` (m)."""
        states = np.asarray(states)
        r = self.rope_dim
        return states[..., r:r + 3], states[..., r + 3:r + 6]

    def state_parts(self) -> tuple[tuple[str, int, int], ...]:
        """``rope_state`` (3 N) then ``gripper_positions`` (6): the rope station's ports."""
        return (("rope_state", 0, self.rope_dim),
                ("gripper_positions", self.rope_dim, self.rope_dim + 6))

    def with_parameters(self, parameters: dict) -> "RopeDomain":
        """The rope of ``parameters["num_points"]`` points with the other parameters applied; the
        layout fields must be the ones that point count gives (ValueError naming the field)."""
        n = int(parameters.get("num_points", self.num_points))
        base = self if n == self.num_points else rope_domain(n)
        layout = base.parameters()
        for key in _LAYOUT_FIELDS:
            if key in parameters and parameters[key] != layout[key]:
                raise ValueError(f"{key} is {parameters[key]} but a {n}-point rope has {layout[key]}")
        return Domain.with_parameters(base, parameters)


def rope_domain(num_points: int = DEFAULT_NUM_POINTS) -> RopeDomain:
    """The rope domain for a rope of ``num_points`` points (>= 3)."""
    n = int(num_points)
    rope_dim = 3 * n
    names = tuple(f"rope_{i}_{c}" for i in range(n) for c in "xyz") + tuple(
        f"{g}_gripper_{c}" for g in ("left", "right") for c in "xyz"
    )
    return RopeDomain(
        name="rope",
        state_dim=rope_dim + 6,
        action_dim=6,
        state_names=names,
        gamma=0.08,
        # The original used 0.04; ours is gamma (docs/online.md: 0.04 is below what the
        # pre-trained model achieves even on source data, 0.062 m mean held-out error).
        d_max=0.08,
        centred_position_slices=((0, rope_dim + 6),),
        reference_slice=(0, rope_dim),
        action_reference_indices=tuple(range(rope_dim, rope_dim + 6)),
        distance_kind="l2",
        distance_indices=tuple(range(rope_dim)),
        goal_indices=tuple(3 * i + c for i in goal_points(n) for c in range(3)),
        goal_tolerance=0.045,
        d_max_ratio=0.04 / 0.08,
        num_points=n,
    )


register_domain("rope", rope_domain)
