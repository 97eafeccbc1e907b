"""Target rope scene: the dual-arm robot holds the target rope in the engine bay.

Built from a scenario with a ``robot`` block (``diagrams/target_rope.yaml``) by
:func:`focus_drake.rope.station.MakeRopeStation`. The rope ends are held by ball constraints at
the robot's ``left_tool`` / ``right_tool`` frames; the ``BimanualGripperController`` turns
gripper-position actions into joint commands (straight tool paths at 0.1 m/s, tool
orientations held, Drake differential IK), PD-tracked by the plant's joint actuators. Same
exported ports as the source scene, plus ``tracking_error``, ``controller_status`` and
``robot_state``.
"""

import numpy as np
from pydrake.multibody.plant import AddMultibodyPlant

from focus_drake.rope.station_parts import (
    RopeStation,
    add_rope_stiffness_reference,
    add_scenario_models,
    export_rope_ports,
)
from focus_drake.paths import make_parser
from focus_drake.rope.robot import (
    GRIPPER_BODIES,
    LEFT_TOOL_FRAME,
    Q_NOMINAL,
    RIGHT_TOOL_FRAME,
    add_engine_bay,
    add_robot,
    check_robot_ordering,
)
from focus_drake.rope.model import add_rope, attach_rope_end
from focus_drake.rope.scenario import Scenario
from focus_drake.rope.systems.rope_sensor import RopeContactSensor, RopeStateSensor


def _geometries_of(plant, bodies):
    out = []
    for body in bodies:
        out += list(plant.GetCollisionGeometriesForBody(body))
    return out


def add_target_rope_scene(builder, station: RopeStation, scenario: Scenario) -> None:
    """Add the target scene's systems to ``builder`` and fill ``station``'s handles."""
    from focus_drake.rope.kinematics import RobotKinematics
    from focus_drake.rope.systems.bimanual_controller import BimanualGripperController

    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    parser = make_parser(plant)
    robot = add_robot(plant, parser)
    add_engine_bay(plant, parser, scenario.engine_bay)
    add_scenario_models(plant, scene_graph, parser, scenario)
    rope = add_rope(plant, scenario.rope, scene_graph=scene_graph)
    holders = {}
    for side, end, frame_name in (("left", "first", LEFT_TOOL_FRAME), ("right", "last", RIGHT_TOOL_FRAME)):
        frame = plant.GetFrameByName(frame_name, robot)
        hand = [plant.GetBodyByName(n, robot) for n in GRIPPER_BODIES[side] if plant.HasBodyNamed(n, robot)]
        p_holder = frame.GetFixedPoseInBodyFrame().translation()
        attach_rope_end(plant, rope, end, frame.body(), p_holder,
                        holder_geometries=_geometries_of(plant, hand))
        holders[side] = (frame, hand)
    plant.Finalize()
    check_robot_ordering(plant, robot)

    kinematics = RobotKinematics()
    q_initial = np.asarray(scenario.robot.q_initial or Q_NOMINAL, float)
    controller = builder.AddNamedSystem("bimanual_controller", BimanualGripperController(
        plant, robot, speed=scenario.robot.speed,
        max_tool_distance=scenario.max_stretch_ratio * scenario.rope.length,
        q_initial=q_initial))
    builder.Connect(plant.get_state_output_port(robot), controller.GetInputPort("robot_state"))
    builder.Connect(controller.GetOutputPort("desired_state"), plant.get_desired_state_input_port(robot))
    add_rope_stiffness_reference(builder, plant, rope)

    sensor = builder.AddNamedSystem(
        "rope_state_sensor", RopeStateSensor(plant, rope, holders["left"][0], holders["right"][0]))
    builder.Connect(plant.get_state_output_port(), sensor.get_input_port())
    contact = builder.AddNamedSystem(
        "rope_contact_sensor", RopeContactSensor(plant, rope, holders["left"][1] + holders["right"][1]))
    builder.Connect(plant.get_contact_results_output_port(), contact.get_input_port())

    builder.ExportInput(controller.GetInputPort("action"), "action")
    builder.ExportOutput(controller.GetOutputPort("action_done"), "action_done")
    builder.ExportOutput(controller.GetOutputPort("tracking_error"), "tracking_error")
    builder.ExportOutput(controller.GetOutputPort("status"), "controller_status")
    export_rope_ports(builder, plant, sensor, contact)
    builder.ExportOutput(plant.get_state_output_port(robot), "robot_state")

    station.scenario, station.plant, station.scene_graph, station.rope = scenario, plant, scene_graph, rope
    station.holder_bodies = [b for _f, hand in holders.values() for b in hand]
    station.controller = controller
    station.robot_instance = robot
    station.kinematics = kinematics
    station.ik_seed = q_initial
    station.holder_frames = (holders["left"][0], holders["right"][0])
