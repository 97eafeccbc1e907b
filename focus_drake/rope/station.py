"""Rope stations: scenario -> a named Drake Diagram with exported ports.

``MakeRopeStation(scenario, meshcat=None, name=None)`` builds the station a rope scenario
describes, in the manner of manipulation's ``MakeHardwareStation``: the source scene (two
floating grippers) or, when the scenario has a ``robot`` block, the target scene (dual-arm
robot, engine bay, controller). The result is a :class:`RopeStation`, a ``Diagram`` you add
to your own builder (``builder.AddSystem(station)``) or simulate as it is::

    station = MakeRopeStation("source_rope")
    Simulator(station).AdvanceTo(5.0)     # the rope hangs between the grippers and settles

Its default context simulates: the plant's default positions put the holders (grippers or the
robot's tools) at the scenario's initial positions and the rope on a sagging arc between
them; the holders' references start there too; an unconnected ``action`` input means "hold".
``station.SetRopeHolders(context, left, right)`` starts elsewhere.

Ports and named subsystems: see :class:`~focus_drake.rope.station_parts.RopeStation`.
"""

import os

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.multibody.plant import AddMultibodyPlant
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import MatrixGain

from focus_drake.paths import make_parser
from focus_drake.rope.model import add_rope, attach_rope_end
from focus_drake.rope.scenario import Scenario, load_scenario
from focus_drake.rope.station_parts import (
    RopeStation,
    add_floating_gripper,
    add_rope_stiffness_reference,
    add_scenario_models,
    default_station_name,
    export_rope_ports,
)
from focus_drake.rope.systems.gripper_driver import FloatingGripperDriver
from focus_drake.rope.systems.rope_sensor import RopeContactSensor, RopeStateSensor
from focus_drake.rope.target_scene import add_target_rope_scene
from focus_drake.viz import add_visualizer


def MakeRopeStation(scenario: Scenario | str | os.PathLike, meshcat: Meshcat | None = None,
                    name: str | None = None) -> RopeStation:
    """Build the station of a rope scenario (a :class:`~focus_drake.rope.scenario.Scenario`, a
    scenario file as a ``str`` or ``pathlib.Path``, or a shipped name such as
    ``"source_rope"``); see the module docstring. A scenario of another domain (``domain:
    water``) is refused in one line naming that domain's station function.

    ``meshcat``: a ``pydrake.geometry.Meshcat`` to add a MeshcatVisualizer for (optional; a
    visualizer can also be attached later to the exported ``query_object``). ``name``: the
    station's system name (default ``<scenario>_station``, numbered from the second station of
    the same scenario on, so that several stations fit in one builder)."""
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    station = RopeStation()
    builder = DiagramBuilder()
    if scenario.robot is not None:
        add_target_rope_scene(builder, station, scenario)
    else:
        _add_source_rope_scene(builder, station, scenario)
    builder.ExportOutput(station.scene_graph.get_query_output_port(), "query_object")
    station.meshcat = meshcat
    station.visualizer = add_visualizer(builder, station.scene_graph, meshcat, scenario)
    builder.BuildInto(station)
    station.set_name(name or default_station_name(scenario.name))
    station._set_default_state()
    return station


def build_rope_diagram(scenario: Scenario, meshcat: Meshcat | None = None, name: str | None = None) -> RopeStation:
    """The same as :func:`MakeRopeStation` (the name environments and older code use)."""
    return MakeRopeStation(scenario, meshcat, name)


def build_target_rope_diagram(scenario: Scenario, meshcat: Meshcat | None = None, name=None) -> RopeStation:
    """The target station (a scenario with a ``robot`` block; was in focus_drake.rope.target_scene)."""
    if scenario.robot is None:
        raise ValueError(f"{scenario.name}: a target rope scenario needs a 'robot' block")
    return MakeRopeStation(scenario, meshcat, name)


def _add_source_rope_scene(builder, station: RopeStation, scenario: Scenario) -> None:
    """Source scene: two floating grippers holding the rope in free space (plus any obstacles
    the scenario lists)."""
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    parser = make_parser(plant)
    add_scenario_models(plant, scene_graph, parser, scenario)
    rope = add_rope(plant, scenario.rope, scene_graph=scene_graph)
    left = add_floating_gripper(plant, "left", scenario)
    right = add_floating_gripper(plant, "right", scenario)
    attach_rope_end(plant, rope, "first", left[1], holder_geometries=[left[3]])
    attach_rope_end(plant, rope, "last", right[1], holder_geometries=[right[3]])
    plant.Finalize()

    driver = builder.AddNamedSystem("gripper_driver", FloatingGripperDriver(
        np.concatenate([scenario.grippers.left_initial, scenario.grippers.right_initial]),
        speed=scenario.grippers.speed, period=scenario.plant_config.time_step,
        # The limit RopeEnvironment.check_action and the target's controller use.
        max_gripper_distance=scenario.max_stretch_ratio * scenario.rope.length))
    # The driver's desired state is [q_left(3), q_right(3), v_left(3), v_right(3)]; each
    # gripper instance takes its own [q(3), v(3)].
    for k, (instance, *_rest) in enumerate((left, right)):
        select = np.zeros((6, 12))
        select[0:3, 3 * k:3 * k + 3] = np.eye(3)
        select[3:6, 6 + 3 * k:6 + 3 * k + 3] = np.eye(3)
        gain = builder.AddNamedSystem(f"{'left' if k == 0 else 'right'}_desired_state",
                                      MatrixGain(select))
        builder.Connect(driver.GetOutputPort("desired_state"), gain.get_input_port())
        builder.Connect(gain.get_output_port(), plant.get_desired_state_input_port(instance))
    add_rope_stiffness_reference(builder, plant, rope)

    sensor = builder.AddNamedSystem(
        "rope_state_sensor", RopeStateSensor(plant, rope, left[1].body_frame(), right[1].body_frame()))
    builder.Connect(plant.get_state_output_port(), sensor.get_input_port())
    contact = builder.AddNamedSystem("rope_contact_sensor",
                                     RopeContactSensor(plant, rope, [left[1], right[1]]))
    builder.Connect(plant.get_contact_results_output_port(), contact.get_input_port())

    builder.ExportInput(driver.GetInputPort("action"), "action")
    builder.ExportOutput(driver.GetOutputPort("action_done"), "action_done")
    builder.ExportOutput(driver.GetOutputPort("status"), "controller_status")
    export_rope_ports(builder, plant, sensor, contact)
    station.scenario, station.plant, station.scene_graph, station.rope = scenario, plant, scene_graph, rope
    station.holder_bodies = [left[1], right[1]]
    station.gripper_driver = driver
    station.holder_frames = (left[1].body_frame(), right[1].body_frame())
