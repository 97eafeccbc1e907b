"""The streamlined Python of the target station (controller supervisor, rope sensor) gives the
same transitions as the code it replaced (docs/speed.md). At f1333ef both were run side by side
and equal bit for bit; the old code's output on these 4 actions is recorded in
``data/target_scene_reference.npz`` (made with ``implementation="reference"`` there)."""

import json
from pathlib import Path

import numpy as np
import pytest

from focus_drake.rope.env import RopeEnvironment

REFERENCE = Path(__file__).parent / "data" / "target_scene_reference.npz"
# Displacements of (left xyz, right xyz) from the current tool positions, m: a move down and
# forward, a sideways move of each tool, one tool alone, and a move back up (each one runs the
# supervisor's moving, reached and idle branches, and the settle).
DISPLACEMENTS = (
    (0.04, 0.0, -0.06, 0.04, 0.0, -0.06),
    (0.0, 0.03, 0.02, 0.0, -0.02, -0.03),
    (0.0, 0.0, 0.0, -0.03, 0.02, 0.01),
    (-0.02, -0.01, 0.05, -0.01, 0.01, 0.04),
)
# Another machine's Eigen kernels in Drake may round differently in the last bits; on the
# machine that recorded the file the arrays are equal.
ATOL = 1e-9


@pytest.fixture(scope="module")
def run():
    env = RopeEnvironment("target_rope_bay2")
    trs = [env.step(env.gripper_positions + np.asarray(d)) for d in DISPLACEMENTS]
    plant_state = env.station.plant.GetPositionsAndVelocities(
        env.station.plant.GetMyContextFromRoot(env.context))
    return trs, env.context.get_time(), plant_state


def test_transitions_equal_the_recorded_reference(run):
    trs, time, plant_state = run
    ref = np.load(REFERENCE)
    assert bool(ref["feasible"].all()) and [t.feasible for t in trs] == [True] * 4
    for key in ("states", "actions", "next_states"):
        got = np.array([getattr(t, key[:-1]) for t in trs])
        np.testing.assert_allclose(got, ref[key], rtol=0, atol=ATOL, err_msg=key)
    assert [bool(t.contact) for t in trs] == ref["contact"].tolist()
    assert [t.reason for t in trs] == json.loads(str(ref["reason"]))
    for got, want in zip([t.info for t in trs], json.loads(str(ref["info"]))):
        assert got["controller_status"] == want["controller_status"]
        assert got["settle_capped"] == want["settle_capped"]
        for k in ("settle_seconds", "settle_speed", "tracking_error"):
            assert got[k] == pytest.approx(want[k], abs=1e-7), k
    assert time == pytest.approx(float(ref["time"]), abs=1e-9)  # the same settle decisions
    np.testing.assert_allclose(plant_state, ref["plant_state"], rtol=0, atol=1e-7)  # robot too


def test_the_actions_move_the_rope(run):
    # A check of the check: the sequence is not a string of no-ops.
    for t in run[0]:
        assert np.abs(t.next_state - t.state).max() > 0.01
        assert t.info["controller_status"] == "reached"
