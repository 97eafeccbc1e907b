"""The pour controller is a LeafSystem of the watering station (focus_drake/water/systems/).

The central check: driving the station through its ``goal`` input gives, bit for bit, the
container motion of the outer Python loop the environment ran before (per tick: filter the
command, ``FixValue`` the plant's desired state, ``AdvanceTo`` one tick), over two actions of
80 ticks, far enough for the running sum of tick periods to drift from the plant's steps.
"""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from focus_drake.water.scenario import load_watering_scenario
from focus_drake.water.station import MakeWateringStation
from focus_drake.water.systems.pour_controller import PourController
from port_docs import documented_ports

ACTIONS = ([0.25, 0.06, 0.4], [0.3, -0.05, -0.3])


def _run(station, outer_loop: bool):
    """Per tick (time, measured [x, y, z, theta], command) of ACTIONS from the initial pose."""
    s = station.scenario
    ctrl = s.control
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    q = station.initial_pose()
    station.SetContainerPose(context, q)
    if outer_loop:
        station.GetInputPort("desired_state").FixValue(context, np.r_[q, np.zeros(4)])
    else:
        station.GetInputPort("goal").FixValue(context, q)
    simulator.Initialize()
    gains = np.array([ctrl.k_pos, ctrl.k_pos, 0.0, ctrl.k_angle])
    decay = np.exp(-gains * ctrl.tick_period)
    command = q.copy()
    rows = []
    for a in ACTIONS:
        goal = np.array([a[0], a[1], command[2], a[2]])
        if not outer_loop:
            station.GetInputPort("goal").FixValue(context, goal)
        for _ in range(ctrl.ticks_per_action):
            if outer_loop:  # the environment's loop before the controller was a LeafSystem
                command = goal + (command - goal) * decay
                velocity = gains * (goal - command)
                station.GetInputPort("desired_state").FixValue(context, np.r_[command, velocity])
            simulator.AdvanceTo(context.get_time() + ctrl.tick_period)
            if not outer_loop:
                command = station.GetOutputPort("command").Eval(context).copy()
            x = station.GetOutputPort("container_state").Eval(context)[:4].copy()
            rows.append(np.r_[context.get_time(), x, command])
    return np.array(rows)


def test_goal_input_reproduces_the_outer_fixvalue_loop_bit_for_bit():
    scenario = load_watering_scenario("source_watering")
    # The station without its controller is the old one: desired_state drives the servos.
    old = MakeWateringStation(scenario, pour_controller=False)
    assert not old.HasInputPort("goal") and not old.HasOutputPort("command")
    loop = _run(old, outer_loop=True)
    system = _run(MakeWateringStation(scenario), outer_loop=False)
    assert len(loop) == 2 * scenario.control.ticks_per_action
    # The tick boundaries drift from the multiples of the tick period (the case that needs the
    # controller's running tick clock), and the container really moved and tilted.
    nominal = np.arange(1, len(loop) + 1) * scenario.control.tick_period
    assert np.count_nonzero(loop[:, 0] != nominal) > 10
    assert abs(loop[79, 4] - 0.4) < 0.01 and abs(loop[-1, 1] - 0.3) < 0.01
    np.testing.assert_array_equal(system, loop)


def test_goal_from_a_source_in_your_own_diagram_and_an_unconnected_goal_holds():
    scenario = load_watering_scenario("source_watering")
    builder = DiagramBuilder()
    station = builder.AddSystem(MakeWateringStation(scenario, name="pour_bench"))
    q0 = station.initial_pose()
    goal = np.array([0.2, -0.05, q0[2], 0.3])
    source = builder.AddSystem(ConstantVectorSource(goal))
    builder.Connect(source.get_output_port(), station.GetInputPort("goal"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(4.0)
    context = simulator.get_context()
    x = station.GetOutputPort("container_state").Eval(station.GetMyContextFromRoot(context))
    # 4 s of the first-order filter: e^-6 of the x, y move and e^-8 of the tilt remain.
    np.testing.assert_allclose(x[:4], goal, atol=3e-3)
    np.testing.assert_allclose(station.command(context), goal, atol=2e-3)

    alone = MakeWateringStation(scenario)
    simulator = Simulator(alone)
    simulator.AdvanceTo(1.0)
    c = alone.GetMyContextFromRoot(simulator.get_context())
    np.testing.assert_array_equal(alone.GetOutputPort("command").Eval(c), q0)
    np.testing.assert_allclose(alone.GetOutputPort("container_state").Eval(c)[:4], q0, atol=1e-4)


def test_environment_reads_the_controllers_command():
    from focus_drake.water.env import WaterEnvironment

    env = WaterEnvironment("source_watering")
    s0 = env.reset()
    np.testing.assert_array_equal(env.command(), s0[:4])
    tr = env.step([0.2, 0.05, 0.3])
    assert tr.feasible and tr.info["tracking_error"] > 0
    np.testing.assert_allclose(env.command(), [0.2, 0.05, s0[2], 0.3], atol=2e-3)
    assert env.command()[2] == s0[2]  # z is held exactly
    assert env.context.get_time() == pytest.approx(env.scenario.control.ticks_per_action
                                                   * env.scenario.control.tick_period)


@pytest.mark.parametrize("kwargs, match", [
    (dict(gains=[1.0, 1.0, 0.0], tick_period=0.05, plant_time_step=0.025), "4 numbers"),
    (dict(gains=[1.0, 1.0, 0.0, -1.0], tick_period=0.05, plant_time_step=0.025), ">= 0"),
    (dict(gains=[1.0, 1.0, 0.0, 1.0], tick_period=0.05, plant_time_step=0.02), "multiple"),
    (dict(gains=[1.0, 1.0, 0.0, 1.0], tick_period=0.0, plant_time_step=0.02), "> 0"),
])
def test_bad_parameters_are_one_clear_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PourController(initial_command=np.zeros(4), **kwargs)


def test_port_documentation_matches_the_systems():
    from focus_drake.water.systems.desired_state_hold import DesiredStateHold

    for doc, system in ((PourController.__doc__, PourController([1.0, 1.0, 0.0, 1.0], 0.05, 0.025, np.zeros(4))),
                        (DesiredStateHold.__doc__, DesiredStateHold(np.zeros(8)))):
        ports = documented_ports(doc)
        assert ports["input_ports"] == [system.get_input_port(i).get_name()
                                        for i in range(system.num_input_ports())]
        assert ports["output_ports"] == [system.get_output_port(i).get_name()
                                         for i in range(system.num_output_ports())]
