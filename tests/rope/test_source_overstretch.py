"""The source station refuses an over-stretching command on its ``controller_status`` port, as
the target station does, instead of failing in the solver (issue 29, item 1)."""

from __future__ import annotations

import re

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from focus_drake.rope.systems.controller_status import OVER_STRETCHED, REACHED, status_word
from focus_drake.rope.systems.gripper_driver import FloatingGripperDriver

# The issue's snippet, character for character (it ended at t = 2.75 s in "RuntimeError: Call
# to Solve() failed: factorization not ready").
ISSUE_SNIPPET = """\
from pydrake.all import DiagramBuilder, Simulator, ConstantVectorSource
from focus_drake.rope.station import MakeRopeStation
b = DiagramBuilder(); s = b.AddSystem(MakeRopeStation("source_rope"))
c = b.AddSystem(ConstantVectorSource([0, .6, 1, 0, -.6, 1]))
b.Connect(c.get_output_port(), s.GetInputPort("action")); Simulator(b.Build()).AdvanceTo(3)
"""


def test_the_issue_snippet_ends_with_a_refusal_on_the_status_port(monkeypatch):
    import pydrake.all

    made = []  # the snippet drops its Simulator: keep it to read the ports afterwards

    def kept_simulator(system, *args):
        simulator = Simulator(system, *args)
        made.append(simulator)
        return simulator

    monkeypatch.setattr(pydrake.all, "Simulator", kept_simulator)
    namespace = {}
    exec(ISSUE_SNIPPET, namespace)  # no exception
    (simulator,) = made
    station = namespace["s"]
    context = station.GetMyContextFromRoot(simulator.get_context())
    status = station.GetOutputPort("controller_status").Eval(context)
    assert status_word(status) == OVER_STRETCHED, status
    limit = station.scenario.max_stretch_ratio * station.scenario.rope.length  # 0.776 m
    assert re.fullmatch(r"over-stretched: grippers would be 0\.77[6-9] m apart "
                        r"\(max_gripper_distance 0\.776 m\)", status), status
    assert station.GetOutputPort("action_done").Eval(context)[0] == 1.0
    grippers = station.GetOutputPort("gripper_positions").Eval(context)
    gap = np.linalg.norm(grippers[:3] - grippers[3:])
    assert limit - 0.003 < gap < limit + 0.002  # stopped at the limit, not short of it
    assert np.all(np.isfinite(station.GetOutputPort("rope_state").Eval(context)))


def _run(driver, action, seconds, context=None):
    simulator = Simulator(driver, context) if context is not None else Simulator(driver)
    ctx = simulator.get_mutable_context()
    driver.GetInputPort("action").FixValue(ctx, action)
    simulator.AdvanceTo(ctx.get_time() + seconds)
    q, _ = driver.commanded(ctx)
    status = driver.GetOutputPort("status").Eval(ctx)
    done = driver.GetOutputPort("action_done").Eval(ctx)[0]
    return ctx, q, status, done


def test_the_driver_stops_where_the_next_step_would_exceed_the_limit():
    start = [0.0, 0.25, 1.0, 0.0, -0.25, 1.0]
    driver = FloatingGripperDriver(start, speed=0.1, period=0.01, max_gripper_distance=0.776)
    assert driver.GetOutputPort("status").Eval(driver.CreateDefaultContext()) == "idle"
    ctx, q, status, done = _run(driver, [0, 0.6, 1, 0, -0.6, 1], 6.0)
    gap = np.linalg.norm(q[:3] - q[3:])
    # Both move apart at 0.1 m/s each (0.002 m per 0.01 s step): the last gap within the limit.
    assert 0.776 - 0.002 < gap <= 0.776
    assert re.fullmatch(r"over-stretched: grippers would be 0\.77[6-8] m apart "
                        r"\(max_gripper_distance 0\.776 m\)", status), status
    assert done == 1.0
    _, v = driver.commanded(ctx)
    assert np.all(v == 0.0)  # stopped, not creeping on
    # A new action that brings them closer is executed.
    driver.GetInputPort("action").FixValue(ctx, start)
    Simulator(driver, ctx).AdvanceTo(ctx.get_time() + 3.0)
    np.testing.assert_allclose(driver.commanded(ctx)[0], start, atol=1e-12)
    assert driver.GetOutputPort("status").Eval(ctx) == REACHED


def test_too_far_apart_may_still_move_closer_and_no_limit_is_the_old_behaviour():
    apart = [0.0, 0.45, 1.0, 0.0, -0.45, 1.0]  # 0.9 m: beyond the limit already
    driver = FloatingGripperDriver(apart, max_gripper_distance=0.776)
    closer = [0.0, 0.4, 1.0, 0.0, -0.4, 1.0]
    _, q, status, _ = _run(driver, closer, 1.0)
    np.testing.assert_allclose(q, closer, atol=1e-12)
    assert status == REACHED
    # Without max_gripper_distance nothing is refused (the driver as it was).
    free = FloatingGripperDriver([0.0, 0.25, 1.0, 0.0, -0.25, 1.0])
    _, q, status, done = _run(free, [0, 0.6, 1, 0, -0.6, 1], 4.0)
    np.testing.assert_allclose(q, [0, 0.6, 1, 0, -0.6, 1], atol=1e-12)
    assert (status, done) == (REACHED, 1.0)
    with pytest.raises(ValueError, match="two grippers"):
        FloatingGripperDriver(np.zeros(9), max_gripper_distance=0.5)
