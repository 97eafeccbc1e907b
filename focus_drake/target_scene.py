"""Target rope scene: the dual-arm robot holds the target rope in the engine bay.

Built from a scenario with a ``robot`` block (``diagrams/target_rope.yaml``). The rope ends
are held by ball constraints at the robot's ``left_tool`` / ``right_tool`` frames; the
``BimanualGripperController`` turns gripper-position actions into joint commands (straight
tool paths at 0.1 m/s, tool orientations held, Drake differential IK), PD-tracked by the
plant's joint actuators. Same exported ports as the source scene, plus ``robot_state``.
"""

from __future__ import annotations

import numpy as np
from pydrake.multibody.plant import AddMultibodyPlant
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from focus_drake.diagrams import RopeStation, add_obstacle, export_rope_ports
from focus_drake.viz import add_visualizer
from focus_drake.paths import make_parser
from focus_drake.robot import (
    GRIPPER_BODIES,
    JOINT_NAMES,
    LEFT_TOOL_FRAME,
    Q_NOMINAL,
    RIGHT_TOOL_FRAME,
    add_engine_bay,
    add_robot,
    check_robot_ordering,
)
from focus_drake.rope import add_rope, attach_rope_end, register_scene_graph
from focus_drake.scenario import Scenario
from focus_drake.systems.rope_sensor import RopeContactSensor, RopeStateSensor


def _geometries_of(plant, bodies):
    out = []
    for body in bodies:
        out += list(plant.GetCollisionGeometriesForBody(body))
    return out


def build_target_rope_diagram(scenario: Scenario, meshcat=None) -> RopeStation:
    from focus_drake.kinematics import RobotKinematics
    from focus_drake.systems.bimanual_controller import BimanualGripperController

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    register_scene_graph(plant, scene_graph)
    parser = make_parser(plant)
    robot = add_robot(plant, parser)
    add_engine_bay(plant, parser)
    for obstacle in scenario.obstacles:
        add_obstacle(plant, obstacle)
    for url in scenario.model_files:
        parser.AddModels(url=url) if "://" in url else parser.AddModels(url)
    rope = add_rope(plant, scenario.rope)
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
    controller = builder.AddSystem(BimanualGripperController(
        plant, robot, speed=scenario.robot.speed,
        max_tool_distance=scenario.max_stretch_ratio * scenario.rope.length,
        q_initial=q_initial))
    controller.set_name("bimanual_controller")
    builder.Connect(plant.get_state_output_port(robot), controller.GetInputPort("robot_state"))
    builder.Connect(controller.GetOutputPort("desired_state"), plant.get_desired_state_input_port(robot))
    if scenario.rope.bending_stiffness > 0:
        nq = sum(j.num_positions() for j in rope.joints)
        zero = builder.AddSystem(ConstantVectorSource(np.zeros(2 * nq)))
        builder.Connect(zero.get_output_port(), plant.get_desired_state_input_port(rope.model_instance))

    sensor = builder.AddSystem(RopeStateSensor(plant, rope, holders["left"][0], holders["right"][0]))
    sensor.set_name("rope_state_sensor")
    builder.Connect(plant.get_state_output_port(), sensor.get_input_port())
    contact = builder.AddSystem(RopeContactSensor(plant, rope, holders["left"][1] + holders["right"][1]))
    contact.set_name("rope_contact_sensor")
    builder.Connect(plant.get_contact_results_output_port(), contact.get_input_port())

    builder.ExportInput(controller.GetInputPort("action"), "action")
    builder.ExportOutput(controller.GetOutputPort("action_done"), "action_done")
    builder.ExportOutput(controller.GetOutputPort("tracking_error"), "tracking_error")
    builder.ExportOutput(controller.GetOutputPort("status"), "controller_status")
    export_rope_ports(builder, plant, sensor, contact)
    builder.ExportOutput(plant.get_state_output_port(robot), "robot_state")
    visualizer = add_visualizer(builder, scene_graph, meshcat, scenario)
    diagram = builder.Build()
    diagram.set_name(scenario.name)
    station = RopeStation(scenario, diagram, plant, scene_graph, rope,
                          [b for _f, hand in holders.values() for b in hand],
                          controller=controller, robot_instance=robot, meshcat=meshcat,
                          visualizer=visualizer)

    def set_holders(context, left, right):
        """Place the robot so its tools are at ``left``/``right`` (IK with held orientations)."""
        q, ok = kinematics.inverse_kinematics(np.asarray(left)[None], np.asarray(right)[None], q_initial)
        if not ok[0]:
            raise ValueError(f"{scenario.name}: the robot cannot hold the rope ends at "
                             f"{np.round(left, 3).tolist()} and {np.round(right, 3).tolist()}")
        pc = plant.GetMyMutableContextFromRoot(context)
        plant.SetPositions(pc, robot, q[0])
        plant.SetVelocities(pc, robot, np.zeros(len(JOINT_NAMES)))
        controller.reset(controller.GetMyMutableContextFromRoot(context), q[0])

    def controller_status(context):
        return controller.GetOutputPort("status").Eval(controller.GetMyContextFromRoot(context))

    station.extras.update(set_holders=set_holders, controller_status=controller_status, kinematics=kinematics,
                          reachable=lambda l, r: kinematics.reachable(l, r))
    return station
