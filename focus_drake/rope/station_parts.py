"""The parts every rope station is built from: the :class:`RopeStation` Diagram class, station
names, obstacles, floating grippers, the exported ports and the stiffness reference.

Used by the source scene (:mod:`focus_drake.rope.station`) and the target scene
(:mod:`focus_drake.rope.target_scene`); :func:`focus_drake.rope.station.MakeRopeStation` chooses between
them. Kept apart from ``diagrams`` so that the scenes import their parts without importing the
function that dispatches to them (no import cycle).
"""

from __future__ import annotations

from collections import Counter
from typing import TYPE_CHECKING

import numpy as np
from pydrake.geometry import (AddContactMaterial, Box, Cylinder, Meshcat, MeshcatVisualizer,
                              ProximityProperties, SceneGraph, Sphere)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import (Frame, ModelInstanceIndex, PdControllerGains, PrismaticJoint,
                                    RigidBody, SpatialInertia)
from pydrake.systems.framework import Diagram
from pydrake.systems.primitives import ConstantVectorSource

from focus_drake.rope.model import Rope, arc_points
from focus_drake.rope.scenario import ObstacleConfig, Scenario

if TYPE_CHECKING:  # annotations only (the controller and the kinematics load Pinocchio)
    from focus_drake.rope.kinematics import RobotKinematics
    from focus_drake.rope.systems.bimanual_controller import BimanualGripperController
    from focus_drake.rope.systems.gripper_driver import FloatingGripperDriver

GRIPPER_COLORS = {"left": np.array([0.2, 0.4, 0.9, 1.0]), "right": np.array([0.9, 0.2, 0.3, 1.0])}
OBSTACLE_COLOR = np.array([0.55, 0.57, 0.6, 1.0])

_NAMES_USED = Counter()


def default_station_name(scenario_name: str) -> str:
    """``<scenario>_station`` for the first station of a scenario built in this process, then
    ``<scenario>_station_2``, ...: stations built with default names never clash in a builder."""
    _NAMES_USED[scenario_name] += 1
    k = _NAMES_USED[scenario_name]
    return f"{scenario_name}_station" if k == 1 else f"{scenario_name}_station_{k}"


class RopeStation(Diagram):
    """A built rope scene: what :func:`~focus_drake.rope.station.MakeRopeStation` makes (do
    not construct it directly), the source scene (floating grippers) or the target scene
    (dual-arm robot, engine bay, controller).

    .. pydrake_system::

        name: RopeStation
        input_ports:
        - action
        output_ports:
        - rope_state
        - gripper_positions
        - rope_contact
        - action_done
        - plant_state
        - contact_results
        - query_object
        - controller_status
        - tracking_error (target)
        - robot_state (target)

    =======================  ======  ============================================================
    port                     size    meaning
    =======================  ======  ============================================================
    action (input)           6       target positions of the left then right gripper (tool), m,
                                     world; optional: unconnected, the holders stay where they are
    rope_state               3N      the N rope points (x, y, z), left end to right end, m, world
    gripper_positions        6       left then right gripper (tool) position, m, world
    rope_contact             1       1 if any rope link touches anything but its holders, else 0
    action_done              1       1 once the latest action has been executed (or refused)
    controller_status        str     ``idle``, ``moving``, ``reached``, or why the motion stopped:
                                     ``over-stretched: ...`` (both: the holders would get further
                                     apart than ``max_stretch_ratio`` x ``rope.length``), target
                                     also ``unreachable: ...``, ``joint_limit: ...``; from the
                                     gripper driver (source) or the robot's controller (target)
    plant_state              -       the plant's full state [q; v] (rad, m, rad/s, m/s)
    contact_results          -       the plant's ContactResults (abstract)
    query_object             -       SceneGraph's QueryObject (abstract; for visualizers, queries)
    tracking_error (target)  2       distance of each measured tool position to its target, m
    robot_state (target)     32      the robot's joint positions (rad) and velocities (rad/s)
    =======================  ======  ============================================================

    N is the scenario's ``rope.num_points`` (25 in the shipped scenarios: rope_state has 75 entries).

    Named subsystems (``station.GetSubsystemByName``): ``plant``, ``scene_graph``,
    ``rope_state_sensor``, ``rope_contact_sensor``; source: ``gripper_driver``,
    ``left_desired_state``, ``right_desired_state``; target: ``bimanual_controller``; with
    bending stiffness: ``rope_stiffness_reference``; with a Meshcat: the ``MeshcatVisualizer``.

    Besides the Diagram API it keeps typed handles to its parts (None where a scene has no such part) and methods for
    what callers do with them:

    ================  ==========================================================================
    field             what
    ================  ==========================================================================
    scenario          the :class:`~focus_drake.rope.scenario.Scenario` it was built from
    plant             the ``MultibodyPlant``; ``scene_graph`` its ``SceneGraph``
    rope              the :class:`~focus_drake.rope.model.Rope` (links, joints, model instance)
    holder_bodies     the bodies allowed to touch the rope (grippers or the robot's hands)
    holder_frames     (left, right) frames whose origins hold the rope's ends
    gripper_driver    source: the :class:`FloatingGripperDriver`
    controller        target: the :class:`BimanualGripperController`
    robot_instance    target: the robot's model instance
    kinematics        target: the :class:`~focus_drake.rope.kinematics.RobotKinematics` (IK)
    ik_seed           target: the joint angles IK starts from (the scenario's ``q_initial``)
    meshcat           the Meshcat it draws into; ``visualizer`` its MeshcatVisualizer
    ================  ==========================================================================

    Methods: ``SetRopeHolders`` (start elsewhere), ``holder_configuration``, ``reachable``,
    ``controller_status``, ``has_robot``. (They replace the untyped ``extras`` dict of closures
    the target scene used to carry.)
    """

    def __init__(self):
        """An empty station: :func:`~focus_drake.rope.station.MakeRopeStation` builds it and
        fills its handles."""
        super().__init__()
        self.scenario: Scenario | None = None
        self.plant: MultibodyPlant | None = None
        self.scene_graph: SceneGraph | None = None
        self.rope: Rope | None = None
        self.holder_bodies: list[RigidBody] = []
        self.holder_frames: tuple[Frame, Frame] | None = None
        self.gripper_driver: FloatingGripperDriver | None = None
        self.controller: BimanualGripperController | None = None
        self.robot_instance: ModelInstanceIndex | None = None
        self.kinematics: RobotKinematics | None = None
        self.ik_seed: np.ndarray | None = None
        self.meshcat: Meshcat | None = None
        self.visualizer: MeshcatVisualizer | None = None

    @property
    def diagram(self) -> Diagram:
        """The station itself (kept for code written when the station was a plain record)."""
        return self

    # --- starting states ----------------------------------------------------------------
    def holder_configuration(self, left, right) -> np.ndarray:
        """Joint positions that put the holders at ``left``/``right`` (m, world): the six
        gripper coordinates (source) or the robot's 16 joint angles (target, IK with the tools'
        held orientations). Raises ValueError naming the positions if the robot cannot."""
        left, right = np.asarray(left, float).reshape(3), np.asarray(right, float).reshape(3)
        if self.robot_instance is None:
            return np.concatenate([left, right])
        q, ok = self.kinematics.inverse_kinematics(left[None], right[None], self.ik_seed)
        if not ok[0]:
            raise ValueError(f"{self.scenario.name}: the robot cannot hold the rope ends at "
                             f"{np.round(left, 3).tolist()} and {np.round(right, 3).tolist()}")
        return q[0]

    def SetRopeHolders(self, context, left, right) -> np.ndarray:
        """Start from the holders at ``left``/``right`` (m, world), at rest, the rope on a
        sagging arc between them, the holders' references (gripper driver or controller) there,
        nothing pending.

        ``context`` is the root context of the diagram holding the station (or of the station
        itself). Returns the actual holder positions (6; the robot's IK may differ by less than
        its tolerance). Raises ValueError if the robot cannot reach them or the rope cannot span
        them."""
        plant = self.plant
        pc = plant.GetMyMutableContextFromRoot(context)
        q = self.holder_configuration(left, right)
        if self.robot_instance is None:
            for side, qs in (("left", q[:3]), ("right", q[3:])):
                instance = plant.GetModelInstanceByName(f"{side}_gripper")
                plant.SetPositions(pc, instance, qs)
                plant.SetVelocities(pc, instance, np.zeros(3))
            self.gripper_driver.set_positions(
                self.gripper_driver.GetMyMutableContextFromRoot(context), q)
        else:
            plant.SetPositions(pc, self.robot_instance, q)
            plant.SetVelocities(pc, self.robot_instance, np.zeros(len(q)))
            self.controller.reset(self.controller.GetMyMutableContextFromRoot(context), q)
        actual = self._holder_points(pc)
        self.rope.set_points(plant, pc, arc_points(actual[:3], actual[3:], self.rope.config.length,
                                                   self.rope.num_points))
        return actual

    def _holder_points(self, plant_context) -> np.ndarray:
        return np.concatenate([f.CalcPoseInWorld(plant_context).translation()
                               for f in self.holder_frames])

    def _set_default_state(self) -> None:
        """Default positions of the plant: holders at the scenario's initial positions, the
        rope on the arc between them (all velocities default to zero)."""
        s, plant = self.scenario, self.plant
        q = self.holder_configuration(s.grippers.left_initial, s.grippers.right_initial)
        scratch = plant.CreateDefaultContext()
        if self.robot_instance is None:
            for side, qs in (("left", q[:3]), ("right", q[3:])):
                instance = plant.GetModelInstanceByName(f"{side}_gripper")
                plant.SetDefaultPositions(instance, qs)
                plant.SetPositions(scratch, instance, qs)
        else:
            plant.SetDefaultPositions(self.robot_instance, q)
            plant.SetPositions(scratch, self.robot_instance, q)
        actual = self._holder_points(scratch)
        self.rope.set_points(plant, scratch, arc_points(actual[:3], actual[3:], s.rope.length,
                                                        s.rope.num_points))
        plant.SetDefaultPositions(self.rope.model_instance,
                                  plant.GetPositions(scratch, self.rope.model_instance))

    @property
    def has_robot(self) -> bool:
        """True for the target station (a robot holds the rope), False for floating grippers."""
        return self.robot_instance is not None

    def reachable(self, left, right):
        """(B,) bool: whether the robot's tools can be put at ``left`` / ``right`` (B, 3), m, world
        (inverse kinematics); all True for the floating grippers of the source station."""
        if self.kinematics is None:
            return np.ones(len(np.atleast_2d(left)), dtype=bool)
        return self.kinematics.reachable(left, right)

    def controller_status(self, context) -> str:
        """The ``controller_status`` port: the robot's controller (target) or the gripper
        driver (source) says ``idle``, ``moving``, ``reached`` or why it stopped."""
        return self.GetOutputPort("controller_status").Eval(self.GetMyContextFromRoot(context))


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


def add_rope_stiffness_reference(builder, plant, rope: Rope) -> None:
    """Zero desired bend angles for a stiff rope's PD "stiffness" actuators."""
    if rope.config.bending_stiffness > 0:
        nq = sum(j.num_positions() for j in rope.joints)
        zero = builder.AddNamedSystem("rope_stiffness_reference",
                                      ConstantVectorSource(np.zeros(2 * nq)))
        builder.Connect(zero.get_output_port(), plant.get_desired_state_input_port(rope.model_instance))


def add_scenario_models(plant, scene_graph, parser, scenario: Scenario) -> None:
    """The scenario's obstacles and extra model files."""
    for obstacle in scenario.obstacles:
        add_obstacle(plant, obstacle)
    for url in scenario.model_files:
        parser.AddModels(url=url) if "://" in url else parser.AddModels(url)
