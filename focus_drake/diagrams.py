"""Diagram builders: scenario -> Drake Diagram with named, exported ports.

``build_rope_diagram(scenario, meshcat=None)`` builds the source scene (two floating
grippers) or, when the scenario has a ``robot`` block, the target scene (dual-arm robot,
engine bay, controller). Both export the same ports:

=====================  ======  ===========================================================
port                   size    meaning
=====================  ======  ===========================================================
action (input)         6       target positions of the left and right gripper, m, world
rope_state             75      rope points, left end to right end, m, world
gripper_positions      6       left then right gripper (tool) position, m, world
rope_contact           1       1 if any rope link touches anything but its holders
action_done            1       1 once the latest action has been executed
plant_state            -       the plant's full state (for loggers)
contact_results        -       the plant's ContactResults
robot_state (target)   32      the robot's joint positions and velocities
=====================  ======  ===========================================================
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import Box, Cylinder, Sphere, ProximityProperties, AddContactMaterial
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import PdControllerGains, PrismaticJoint, SpatialInertia
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from focus_drake.paths import make_parser
from focus_drake.rope import Rope, add_rope, attach_rope_end, register_scene_graph
from focus_drake.scenario import ObstacleConfig, Scenario
from focus_drake.systems.gripper_driver import FloatingGripperDriver
from focus_drake.systems.rope_sensor import RopeContactSensor, RopeStateSensor
from focus_drake.viz import add_visualizer

GRIPPER_COLORS = {"left": np.array([0.2, 0.4, 0.9, 1.0]), "right": np.array([0.9, 0.2, 0.3, 1.0])}
OBSTACLE_COLOR = np.array([0.55, 0.57, 0.6, 1.0])


@dataclass
class RopeStation:
    """A built rope scene: the diagram plus handles to its parts."""

    scenario: Scenario
    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: object
    rope: Rope
    holder_bodies: list
    gripper_driver: object = None
    controller: object = None
    robot_instance: object = None
    meshcat: object = None
    visualizer: object = None
    extras: dict = field(default_factory=dict)


def add_obstacle(plant: MultibodyPlant, obstacle: ObstacleConfig):
    """Weld a primitive obstacle to the world (collision + visual)."""
    if obstacle.shape == "box":
        shape = Box(*obstacle.size)
    elif obstacle.shape == "cylinder":
        shape = Cylinder(obstacle.size[0], obstacle.size[1])
    else:
        shape = Sphere(obstacle.size[0])
    X = RigidTransform(RollPitchYaw(np.radians(obstacle.rpy_deg)), obstacle.xyz)
    props = ProximityProperties()
    AddContactMaterial(friction=CoulombFriction(obstacle.friction, obstacle.friction), properties=props)
    world = plant.world_body()
    plant.RegisterCollisionGeometry(world, X, shape, f"{obstacle.name}_collision", props)
    plant.RegisterVisualGeometry(world, X, shape, f"{obstacle.name}_visual", OBSTACLE_COLOR)


def add_floating_gripper(plant: MultibodyPlant, name: str, scenario: Scenario):
    """A sphere on three prismatic joints (x, y, z) from the world, PD-actuated, no gravity."""
    g = scenario.grippers
    instance = plant.AddModelInstance(f"{name}_gripper")
    tiny = SpatialInertia.SolidSphereWithMass(1e-3, 0.01)
    x_body = plant.AddRigidBody(f"{name}_x", instance, tiny)
    y_body = plant.AddRigidBody(f"{name}_y", instance, tiny)
    body = plant.AddRigidBody(f"{name}_gripper", instance,
                              SpatialInertia.SolidSphereWithMass(g.mass, g.radius))
    joints = []
    for axis, parent, child in (((1, 0, 0), plant.world_frame(), x_body.body_frame()),
                                ((0, 1, 0), x_body.body_frame(), y_body.body_frame()),
                                ((0, 0, 1), y_body.body_frame(), body.body_frame())):
        j = plant.AddJoint(PrismaticJoint(f"{name}_{'xyz'[int(np.argmax(axis))]}", parent, child, axis))
        actuator = plant.AddJointActuator(f"{j.name()}_motor", j)
        actuator.set_controller_gains(PdControllerGains(p=g.kp, d=g.kd))
        joints.append(j)
    props = ProximityProperties()
    AddContactMaterial(friction=CoulombFriction(0.5, 0.5), properties=props)
    geom = plant.RegisterCollisionGeometry(body, RigidTransform(), Sphere(g.radius),
                                           f"{name}_gripper_collision", props)
    plant.RegisterVisualGeometry(body, RigidTransform(), Sphere(g.radius),
                                 f"{name}_gripper_visual", GRIPPER_COLORS[name])
    plant.set_gravity_enabled(instance, False)
    return instance, body, joints, geom


def export_rope_ports(builder, plant, sensor, contact):
    """Export the ports every rope scene has (see the module docstring)."""
    builder.ExportOutput(sensor.GetOutputPort("rope_state"), "rope_state")
    builder.ExportOutput(sensor.GetOutputPort("gripper_positions"), "gripper_positions")
    builder.ExportOutput(contact.GetOutputPort("rope_contact"), "rope_contact")
    builder.ExportOutput(plant.get_state_output_port(), "plant_state")
    builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")


def build_rope_diagram(scenario: Scenario, meshcat=None) -> RopeStation:
    """Build the scene a rope scenario describes (source if it has no ``robot`` block)."""
    if scenario.robot is not None:
        from focus_drake.target_scene import build_target_rope_diagram

        return build_target_rope_diagram(scenario, meshcat)
    return build_source_rope_diagram(scenario, meshcat)


def build_source_rope_diagram(scenario: Scenario, meshcat=None) -> RopeStation:
    """Source scene: two floating grippers holding the rope in free space (plus any obstacles
    the scenario lists)."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    register_scene_graph(plant, scene_graph)
    parser = make_parser(plant)
    for obstacle in scenario.obstacles:
        add_obstacle(plant, obstacle)
    for url in scenario.model_files:
        parser.AddModels(url=url) if "://" in url else parser.AddModels(url)
    rope = add_rope(plant, scenario.rope)
    left = add_floating_gripper(plant, "left", scenario)
    right = add_floating_gripper(plant, "right", scenario)
    attach_rope_end(plant, rope, "first", left[1], holder_geometries=[left[3]])
    attach_rope_end(plant, rope, "last", right[1], holder_geometries=[right[3]])
    plant.Finalize()

    driver = builder.AddSystem(FloatingGripperDriver(
        np.concatenate([scenario.grippers.left_initial, scenario.grippers.right_initial]),
        speed=scenario.grippers.speed, period=scenario.plant_config.time_step))
    driver.set_name("gripper_driver")
    # The driver's desired state is [q_left(3), q_right(3), v_left(3), v_right(3)]; each
    # gripper instance takes its own [q(3), v(3)].
    from pydrake.systems.primitives import MatrixGain

    for k, (instance, *_rest) in enumerate((left, right)):
        select = np.zeros((6, 12))
        select[0:3, 3 * k:3 * k + 3] = np.eye(3)
        select[3:6, 6 + 3 * k:6 + 3 * k + 3] = np.eye(3)
        gain = builder.AddSystem(MatrixGain(select))
        gain.set_name(f"{'left' if k == 0 else 'right'}_desired_state")
        builder.Connect(driver.GetOutputPort("desired_state"), gain.get_input_port())
        builder.Connect(gain.get_output_port(), plant.get_desired_state_input_port(instance))
    if scenario.rope.bending_stiffness > 0:
        nq = 2 * len(rope.joints)
        zero = builder.AddSystem(ConstantVectorSource(np.zeros(nq)))
        builder.Connect(zero.get_output_port(), plant.get_desired_state_input_port(rope.model_instance))

    sensor = builder.AddSystem(RopeStateSensor(plant, rope, left[1].body_frame(), right[1].body_frame()))
    sensor.set_name("rope_state_sensor")
    builder.Connect(plant.get_state_output_port(), sensor.get_input_port())
    contact = builder.AddSystem(RopeContactSensor(plant, rope, [left[1], right[1]]))
    contact.set_name("rope_contact_sensor")
    builder.Connect(plant.get_contact_results_output_port(), contact.get_input_port())

    builder.ExportInput(driver.GetInputPort("action"), "action")
    builder.ExportOutput(driver.GetOutputPort("action_done"), "action_done")
    export_rope_ports(builder, plant, sensor, contact)
    visualizer = add_visualizer(builder, scene_graph, meshcat, scenario)
    diagram = builder.Build()
    diagram.set_name(scenario.name)
    return RopeStation(scenario, diagram, plant, scene_graph, rope, [left[1], right[1]],
                       gripper_driver=driver, meshcat=meshcat, visualizer=visualizer)
