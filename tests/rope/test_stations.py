"""Stations are Drake objects: MakeRopeStation / MakeWateringStation, as a Drake user uses them."""

import numpy as np
import pytest
from pydrake.geometry import Meshcat, MeshcatParams, MeshcatVisualizer
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, VectorLogSink

from focus_drake.rope.station import MakeRopeStation
from focus_drake.rope.station_parts import RopeStation
from focus_drake.rope.model import arc_points
from focus_drake.rope.scenario import load_scenario
from focus_drake.water.station import MakeWateringStation
from port_docs import documented_ports

COMMON_OUTPUTS = ("rope_state", "gripper_positions", "rope_contact", "action_done", "plant_state",
                  "contact_results", "query_object")


def _hangs_between_holders(station, context, left, right, tol=0.01):
    rope = station.GetOutputPort("rope_state").Eval(context).reshape(-1, 3)
    grippers = station.GetOutputPort("gripper_positions").Eval(context)
    np.testing.assert_allclose(grippers[:3], left, atol=tol)
    np.testing.assert_allclose(grippers[3:], right, atol=tol)
    assert np.linalg.norm(rope[0] - grippers[:3]) < 0.005
    assert np.linalg.norm(rope[-1] - grippers[3:]) < 0.005
    # Hanging: the middle below both ends, the links still one link length apart.
    assert rope[len(rope) // 2, 2] < min(grippers[2], grippers[5]) - 0.05
    links = np.linalg.norm(np.diff(rope, axis=0), axis=1)
    np.testing.assert_allclose(links, station.rope.link_length, rtol=0.02)
    return rope


@pytest.mark.parametrize("name", ["source_rope", "target_rope"])
def test_default_context_simulates_with_no_other_call(name):
    station = MakeRopeStation(name)
    assert isinstance(station, RopeStation)
    s = station.scenario
    simulator = Simulator(station)
    context = simulator.get_context()
    start = _hangs_between_holders(station, context, s.grippers.left_initial, s.grippers.right_initial)
    np.testing.assert_allclose(start, arc_points(start[0], start[-1], s.rope.length, s.rope.num_points),
                               atol=1e-6)
    simulator.AdvanceTo(5.0)
    end = _hangs_between_holders(station, context, s.grippers.left_initial, s.grippers.right_initial)
    # It settled: nearly at rest, near where it started (the arc is close to the hanging shape).
    v = station.plant.GetVelocities(station.plant.GetMyContextFromRoot(context), station.rope.model_instance)
    assert np.abs(v).max() < 0.05
    assert np.abs(end - start).max() < 0.06
    assert station.GetOutputPort("action_done").Eval(context)[0] == 1.0
    for port in COMMON_OUTPUTS:
        station.GetOutputPort(port)  # exported (raises otherwise)
    if s.robot is not None:
        assert station.GetOutputPort("controller_status").Eval(context) in ("idle", "reached")
        assert station.GetOutputPort("tracking_error").size() == 2


def test_two_stations_in_one_builder_with_their_own_action_sources_and_a_visualizer():
    builder = DiagramBuilder()
    first = builder.AddSystem(MakeRopeStation("source_rope"))
    second = builder.AddSystem(MakeRopeStation("source_rope"))  # default names do not clash
    named = builder.AddSystem(MakeRopeStation(load_scenario("source_rope"), name="my_station"))
    assert len({first.get_name(), second.get_name(), named.get_name()}) == 3
    assert named.get_name() == "my_station"
    for sub in ("plant", "scene_graph", "gripper_driver", "rope_state_sensor", "rope_contact_sensor"):
        assert first.GetSubsystemByName(sub).get_name() == sub
    s = first.scenario
    target = np.concatenate([np.add(s.grippers.left_initial, [0.05, 0.0, 0.0]),
                             np.add(s.grippers.right_initial, [0.05, 0.0, 0.0])])
    source = builder.AddNamedSystem("my_action", ConstantVectorSource(target))
    builder.Connect(source.get_output_port(), first.GetInputPort("action"))
    logger = builder.AddNamedSystem("logger", VectorLogSink(6))
    builder.Connect(first.GetOutputPort("gripper_positions"), logger.get_input_port())
    # A visualizer attached after the station was built, through the exported query_object.
    meshcat = Meshcat(MeshcatParams(host="127.0.0.1"))
    MeshcatVisualizer.AddToBuilder(builder, first.GetOutputPort("query_object"), meshcat)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(1.5)
    root = simulator.get_context()
    moved = first.GetOutputPort("gripper_positions").Eval(first.GetMyContextFromRoot(root))
    held = second.GetOutputPort("gripper_positions").Eval(second.GetMyContextFromRoot(root))
    np.testing.assert_allclose(moved, target, atol=2e-3)  # 5 cm at 0.1 m/s: done after 0.5 s
    np.testing.assert_allclose(held, np.concatenate([s.grippers.left_initial, s.grippers.right_initial]),
                               atol=2e-3)
    log = logger.FindLog(root)
    assert log.data().shape[0] == 6 and log.data().shape[1] > 100
    assert "/drake/visualizer" in meshcat.StaticHtml() or meshcat.HasPath("/drake/visualizer")


def test_set_rope_holders_starts_elsewhere():
    station = MakeRopeStation("source_rope")
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    left, right = np.array([0.1, 0.2, 0.9]), np.array([-0.1, -0.2, 1.0])
    actual = station.SetRopeHolders(context, left, right)
    np.testing.assert_allclose(actual, np.r_[left, right])
    simulator.Initialize()
    simulator.AdvanceTo(2.0)
    _hangs_between_holders(station, context, left, right)
    with pytest.raises(ValueError, match="apart"):
        station.SetRopeHolders(context, [0, 0.5, 1.0], [0, -0.5, 1.0])  # 1 m > the 0.8 m rope


def test_target_station_refuses_unreachable_holders():
    station = MakeRopeStation("target_rope")
    context = station.CreateDefaultContext()
    with pytest.raises(ValueError, match="cannot hold"):
        station.SetRopeHolders(context, [3.0, 0.2, 0.9], [3.0, -0.2, 0.9])


@pytest.mark.parametrize("name, pour_controller", [("source_watering", True), ("target_watering", True),
                                                   ("source_watering", False)])
def test_watering_station_default_context_simulates(name, pour_controller):
    station = MakeWateringStation(name, pour_controller=pour_controller)
    for port in ("container_state", "water_volumes", "query_object", "contact_results", "plant_state"):
        station.GetOutputPort(port)
    assert station.HasInputPort("goal") == station.HasOutputPort("command") == pour_controller
    assert station.HasInputPort("desired_state") != pour_controller
    for sub in ("plant", "scene_graph", "water", "pour_controller" if pour_controller else "desired_state_hold"):
        station.GetSubsystemByName(sub)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    q0 = station.initial_pose()
    simulator.AdvanceTo(5.0)
    np.testing.assert_allclose(station.GetOutputPort("container_state").Eval(context)[:4], q0, atol=1e-4)
    volumes = station.GetOutputPort("water_volumes").Eval(context)
    assert volumes[0] == pytest.approx(station.initial_volume) and volumes.sum() == pytest.approx(
        station.initial_volume)
    # Another start, held there; tilted far enough the water pours out.
    q = np.array([q0[0], q0[1], q0[2], 2.0])
    station.SetContainerPose(context, q)
    simulator.AdvanceTo(10.0)
    np.testing.assert_allclose(station.GetOutputPort("container_state").Eval(context)[:4], q, atol=1e-3)
    volumes = station.GetOutputPort("water_volumes").Eval(context)
    assert volumes[0] < 0.5 * station.initial_volume
    assert volumes.sum() == pytest.approx(station.initial_volume)


def test_port_documentation_matches_the_systems():
    from focus_drake.rope.systems.gripper_driver import FloatingGripperDriver
    from focus_drake.systems.planner import PlanExecutor

    for station in (MakeRopeStation("target_rope"), MakeWateringStation("source_watering")):
        doc = documented_ports(type(station).__doc__)  # the class's: what help() shows
        inputs = [station.get_input_port(i).get_name() for i in range(station.num_input_ports())]
        outputs = {station.get_output_port(i).get_name() for i in range(station.num_output_ports())}
        assert doc["input_ports"] == inputs
        assert set(doc["output_ports"]) == outputs
    for system in (FloatingGripperDriver(np.zeros(6)), PlanExecutor(6)):
        doc = documented_ports(type(system).__doc__)
        assert doc["input_ports"] == [system.get_input_port(i).get_name()
                                      for i in range(system.num_input_ports())]
        assert doc["output_ports"] == [system.get_output_port(i).get_name()
                                       for i in range(system.num_output_ports())]


def test_add_rope_and_make_parser_in_your_own_plant(monkeypatch):
    from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig

    from focus_drake.paths import make_parser
    from focus_drake.rope.model import add_rope
    from focus_drake.rope.scenario import RopeConfig

    monkeypatch.setenv("DRAKE_ALLOW_NETWORK", "meshcat")  # downloads refused, as in the tests
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.01), builder)
    parser = make_parser(plant)  # a plain Parser(plant) fails under this setting on Drake 1.51
    assert parser.package_map().Contains("focus_drake")
    import os

    assert os.environ["DRAKE_ALLOW_NETWORK"] == "meshcat"  # restored
    with pytest.raises(ValueError, match="scene_graph"):
        add_rope(plant, RopeConfig(), name="no_scene_graph")
    rope = add_rope(plant, RopeConfig(), scene_graph=scene_graph)
    plant.Finalize()
    assert len(rope.links) == 24 and len(rope.collision_geometries) == 24
