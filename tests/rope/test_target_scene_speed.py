"""The streamlined Python of the target station (controller supervisor, rope sensor) gives the
same transitions as the reference code it replaced (docs/speed.md), bit for bit."""

import numpy as np
import pytest

from focus_drake.rope.env import RopeEnvironment

# Displacements of (left xyz, right xyz) from the current tool positions, m: a move down and
# forward, a sideways move of each tool, one tool alone, and a move back up (each one runs the
# supervisor's moving, reached and idle branches, and the settle).
DISPLACEMENTS = (
    (0.04, 0.0, -0.06, 0.04, 0.0, -0.06),
    (0.0, 0.03, 0.02, 0.0, -0.02, -0.03),
    (0.0, 0.0, 0.0, -0.03, 0.02, 0.01),
    (-0.02, -0.01, 0.05, -0.01, 0.01, 0.04),
)


@pytest.fixture(scope="module")
def transitions():
    out = {}
    for implementation in ("reference", "streamlined"):
        env = RopeEnvironment("target_rope_bay2", implementation=implementation)
        assert env.station.controller.supervisor.implementation == implementation
        trs = []
        for d in DISPLACEMENTS:
            trs.append(env.step(env.gripper_positions + np.asarray(d)))
        out[implementation] = (trs, env.context.get_time(),
                               env.station.plant.GetPositionsAndVelocities(
                                   env.station.plant.GetMyContextFromRoot(env.context)))
    return out


def test_streamlined_transitions_equal_the_reference_bit_for_bit(transitions):
    ref, fast = transitions["reference"], transitions["streamlined"]
    assert all(t.feasible for t in ref[0]), [t.reason for t in ref[0]]
    for a, b in zip(ref[0], fast[0]):
        np.testing.assert_array_equal(a.state, b.state)
        np.testing.assert_array_equal(a.action, b.action)
        np.testing.assert_array_equal(a.next_state, b.next_state)
        assert (a.contact, a.feasible, a.reason) == (b.contact, b.feasible, b.reason)
        assert a.info == b.info  # settle seconds and speed, controller status, tracking error
    assert ref[1] == fast[1]  # the same simulated time: the same settle decisions
    np.testing.assert_array_equal(ref[2], fast[2])  # the whole plant state, robot and velocities


def test_the_actions_move_the_rope(transitions):
    # A check of the check: the sequence is not a string of no-ops.
    for t in transitions["streamlined"][0]:
        assert np.abs(t.next_state - t.state).max() > 0.01
        assert t.info["controller_status"] == "reached"


def test_an_unknown_implementation_is_refused_naming_the_choices():
    with pytest.raises(ValueError, match="implementation: 'streamlined' or 'reference'"):
        RopeEnvironment("source_rope", implementation="fast")
