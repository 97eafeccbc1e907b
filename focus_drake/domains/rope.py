"""The bimanual rope domain.

State (81): 25 rope points (x, y, z) from the left end to the right end (75), then the left
gripper (3) and the right gripper (3), metres, world frame.
Action (6): target positions of the left and right gripper, metres, world frame.
Model error d: L2 norm of the rope-point difference over the full 75-vector.
Goal: any of the middle rope points 7..17 within 0.045 m of the goal point.
"""

from __future__ import annotations

from focus_drake.domains.base import Domain, register_domain

NUM_POINTS = 25
ROPE_DIM = 3 * NUM_POINTS
LEFT_GRIPPER = slice(ROPE_DIM, ROPE_DIM + 3)
RIGHT_GRIPPER = slice(ROPE_DIM + 3, ROPE_DIM + 6)
GOAL_POINTS = tuple(range(7, 18))  # rope points 7..17 inclusive


def rope_domain() -> Domain:
    names = tuple(f"rope_{i}_{c}" for i in range(NUM_POINTS) for c in "xyz") + tuple(
        f"{g}_gripper_{c}" for g in ("left", "right") for c in "xyz"
    )
    return Domain(
        name="rope",
        state_dim=ROPE_DIM + 6,
        action_dim=6,
        state_names=names,
        gamma=0.08,
        # The original used 0.04; ours is gamma (docs/online.md: 0.04 is below what the
        # pre-trained model achieves even on source data, 0.062 m mean held-out error).
        d_max=0.08,
        centred_position_slices=((0, ROPE_DIM + 6),),
        reference_slice=(0, ROPE_DIM),
        action_reference_indices=tuple(range(ROPE_DIM, ROPE_DIM + 6)),
        distance_kind="l2",
        distance_indices=tuple(range(ROPE_DIM)),
        goal_indices=tuple(3 * i + c for i in GOAL_POINTS for c in range(3)),
        goal_tolerance=0.045,
        d_max_ratio=0.04 / 0.08,
    )


register_domain("rope", rope_domain)
