"""The watering scene as a Drake diagram: MultibodyPlant + SceneGraph + WaterSystem.

Built in code from a :class:`~focus_drake.water.scenario.WateringScenario` (no model files: the
containers are 5 boxes each and the plant a cylinder with box leaves).

* Controlled container (model instance ``container``): world -> prismatic x -> prismatic y ->
  prismatic z -> revolute about +y (the tilt) -> the open box, whose frame sits at the centre of
  its inner floor. Every joint has a JointActuator with PD gains, so the plant's
  ``desired_state`` input for this instance (q_d, v_d over [x, y, z, theta]) drives it (SAP
  treats the PD implicitly); gravity is disabled for the instance because the servos would
  otherwise sag and the water's weight is not modelled.
* The pour controller (:class:`~focus_drake.water.systems.pour_controller.PourController`,
  subsystem ``pour_controller``): the station's ``goal`` input -> the filtered command and its
  feed-forward velocity, every ``control.tick_period`` -> the plant's desired state. Built with
  ``pour_controller=False`` the station has no controller: its ``desired_state`` input drives
  the joint servos directly (through ``desired_state_hold``: unconnected, the initial pose).
  Chosen over one station with both inputs and a Python switch between them, which cost 8% of
  the simulation speed.
* Target container (instance ``target``): an open box welded to the world.
* Plant (instance ``plant``, target scenes only): a stem and leaves welded to the world inside
  the target container; their geometry ids are returned for contact checks.

``MakeWateringStation(scenario, meshcat=None, name=None, pour_controller=True)`` returns a
:class:`WateringStation` (a Diagram, as manipulation's ``MakeHardwareStation``): add it to your
own builder or simulate it as it is. Its default context simulates: the container at its
initial pose, full, the target and the spill empty; with ``goal`` unconnected the controller
holds its command, the initial pose (without the controller: an unconnected ``desired_state``
holds it). ``station.SetContainerPose(context, q)`` starts elsewhere.

Ports and named subsystems: see :class:`WateringStation`.
"""

from __future__ import annotations

import math
import os

import numpy as np
from pydrake.geometry import Box, Cylinder, Meshcat, SceneGraph
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import (AddMultibodyPlant, CoulombFriction, MultibodyPlant,
                                     MultibodyPlantConfig)
from pydrake.multibody.tree import (PdControllerGains, PrismaticJoint, RevoluteJoint,
                                    SpatialInertia, UnitInertia)
from pydrake.systems.framework import Diagram, DiagramBuilder

from focus_drake.water.scenario import WateringScenario
from focus_drake.water.systems.desired_state_hold import DesiredStateHold
from focus_drake.water.systems.pour_controller import PourController
from focus_drake.water.water_model import (ContainerGeometry, PlantFootprint, TargetOpening,
                                           WaterParameters, WaterSystem)

CONTAINER_COLOR = np.array([0.3, 0.5, 0.9, 0.6])
TARGET_COLOR = np.array([0.6, 0.6, 0.6, 0.6])
STEM_COLOR = np.array([0.35, 0.25, 0.1, 1.0])
LEAF_COLOR = np.array([0.1, 0.6, 0.15, 1.0])


class WateringStation(Diagram):
    """What :func:`MakeWateringStation` builds (the scene is described in the module
    docstring): the Diagram, plus handles for environments and tests.

    .. pydrake_system::

        name: WateringStation
        input_ports:
        - goal
        output_ports:
        - container_state
        - water_volumes
        - query_object
        - contact_results
        - plant_state
        - command

    =======================  ====  ==============================================================
    port                     size  meaning
    =======================  ====  ==============================================================
    goal (input)             4     target [x, y, z, theta] of the container (m, rad) for the pour
                                   controller; optional: unconnected, it holds its command
    desired_state (input,    8     instead of ``goal``: commanded [x, y, z, theta, xdot, ydot,
    pour_controller=False)         zdot, thetadot] of the container (m, rad, m/s, rad/s) for the
                                   joint servos; optional: unconnected, the initial pose
    container_state          8     the same quantities, measured
    water_volumes            4     [control, target, spilled, on_plant], m^3 (see WaterSystem)
    query_object             -     SceneGraph's QueryObject (contact checks, visualizers)
    contact_results          -     the plant's ContactResults
    plant_state              -     the plant's full state [q; v]
    command                  4     the pour controller's latched command (the last completed
                                   tick's, m, rad); not with ``pour_controller=False``
    =======================  ====  ==============================================================

    Named subsystems: ``plant``, ``scene_graph``, ``water``, ``pour_controller`` (or
    ``desired_state_hold``), and the ``MeshcatVisualizer`` with a Meshcat.
    """

    def __init__(self):
        """An empty station: :func:`MakeWateringStation` builds it and fills its handles."""
        super().__init__()
        self.scenario = None
        self.plant = None
        self.scene_graph = None
        self.water = None
        self.container_instance = None
        self.plant_geometry_ids = frozenset()
        self.container_geometry = None
        self.target_opening = None
        self.plant_footprint = None
        self.initial_volume = 0.0
        self.visualizer = None  # the MeshcatVisualizer, when built with a meshcat
        self.meshcat = None
        self.pour_controller = None  # the PourController (None if built without it)
        self.hold = None  # the DesiredStateHold of a station built without the controller

    @property
    def diagram(self) -> Diagram:
        """The station itself (kept for code written when the scene was a plain record)."""
        return self

    def initial_pose(self) -> np.ndarray:
        """[x, y, z, theta] of the scenario's initial container pose (m, rad)."""
        c = self.scenario.container
        return np.array([*c.initial_position, c.initial_angle], dtype=float)

    def SetContainerPose(self, context, q, volumes=None) -> None:
        """Start with the container at ``q`` = [x, y, z, theta] (m, rad) at rest, the pour
        controller's command there (held while ``goal`` is unconnected or at ``q``), and the
        water ``volumes`` (4, m^3; default: full, the rest empty). ``context``: the root context
        of the diagram holding the station (or of the station itself)."""
        q = np.asarray(q, dtype=float).reshape(4)
        pc = self.plant.GetMyMutableContextFromRoot(context)
        self.plant.SetPositions(pc, self.container_instance, q)
        self.plant.SetVelocities(pc, self.container_instance, np.zeros(4))
        self.water.set_volumes(self.water.GetMyMutableContextFromRoot(context),
                               [self.initial_volume, 0.0, 0.0, 0.0] if volumes is None else volumes)
        if self.pour_controller is not None:
            self.pour_controller.set_command(self.pour_controller.GetMyMutableContextFromRoot(context), q)
        else:
            self.hold.set_held(self.hold.GetMyMutableContextFromRoot(context), np.r_[q, np.zeros(4)])

    def command(self, context) -> np.ndarray:
        """The pour controller's latched command [x, y, z, theta] (m, rad): at a tick boundary,
        the command of the tick that just ended. ``context``: the root context."""
        if self.pour_controller is None:
            raise RuntimeError(f"{self.get_name()}: built with pour_controller=False (no command)")
        return self.pour_controller.command(self.pour_controller.GetMyContextFromRoot(context))


def _open_box(plant: MultibodyPlant, body, name: str, width, depth, height, t, color, friction):
    """Register the 5 walls of an open box (inner dims) whose frame is at its inner-floor centre."""
    walls = {
        "bottom": (Box(width + 2 * t, depth + 2 * t, t), (0.0, 0.0, -0.5 * t)),
        "wall_px": (Box(t, depth + 2 * t, height), (0.5 * (width + t), 0.0, 0.5 * height)),
        "wall_nx": (Box(t, depth + 2 * t, height), (-0.5 * (width + t), 0.0, 0.5 * height)),
        "wall_py": (Box(width, t, height), (0.0, 0.5 * (depth + t), 0.5 * height)),
        "wall_ny": (Box(width, t, height), (0.0, -0.5 * (depth + t), 0.5 * height)),
    }
    ids = []
    for wall, (shape, xyz) in walls.items():
        X = RigidTransform(list(xyz))
        ids.append(plant.RegisterCollisionGeometry(body, X, shape, f"{name}_{wall}", friction))
        plant.RegisterVisualGeometry(body, X, shape, f"{name}_{wall}_visual", color)
    return ids


def _add_plant(plant: MultibodyPlant, scenario: WateringScenario, friction) -> tuple[list, PlantFootprint]:
    p, tg = scenario.plant, scenario.target
    instance = plant.AddModelInstance("plant")
    base = np.array([tg.position[0] + p.offset_xy[0], tg.position[1] + p.offset_xy[1], tg.position[2]])
    # A welded body (rather than the world body) keeps the plant's geometry in its own instance.
    body = plant.AddRigidBody("plant_stem", instance, SpatialInertia.SolidBoxWithMass(0.05, 0.01, 0.01, 0.01))
    plant.WeldFrames(plant.world_frame(), body.body_frame(), RigidTransform(base))
    ids = []
    stem = Cylinder(p.stem_radius, p.stem_height)
    X = RigidTransform([0.0, 0.0, 0.5 * p.stem_height])
    ids.append(plant.RegisterCollisionGeometry(body, X, stem, "stem", friction))
    plant.RegisterVisualGeometry(body, X, stem, "stem_visual", STEM_COLOR)
    lo, hi = p.leaf_height_fraction
    leaf = Box(p.leaf_length, p.leaf_width, p.leaf_thickness)
    for k in range(p.leaf_count):
        yaw = 2.0 * math.pi * k / max(p.leaf_count, 1)
        frac = lo + (hi - lo) * (k / max(p.leaf_count - 1, 1))
        centre = np.array([0.5 * p.leaf_length * math.cos(yaw), 0.5 * p.leaf_length * math.sin(yaw),
                           frac * p.stem_height])
        X = RigidTransform(RollPitchYaw(0.0, -0.3, yaw), centre)  # leaves tilted slightly up
        ids.append(plant.RegisterCollisionGeometry(body, X, leaf, f"leaf_{k}", friction))
        plant.RegisterVisualGeometry(body, X, leaf, f"leaf_{k}_visual", LEAF_COLOR)
    reach = p.leaf_length if p.leaf_count > 0 else p.stem_radius
    footprint = PlantFootprint(x=float(base[0]), y=float(base[1]), half_size=float(reach),
                               top=float(base[2] + p.stem_height))
    return ids, footprint


def MakeWateringStation(scenario: WateringScenario | str | os.PathLike, meshcat: Meshcat | None = None,
                        name: str | None = None, pour_controller: bool = True) -> WateringStation:
    """Build the watering station of a scenario (a :class:`WateringScenario`, a file or a
    shipped name such as ``"source_watering"``); adds a MeshcatVisualizer when ``meshcat`` is
    given. ``name`` as for :func:`focus_drake.rope.station.MakeRopeStation` (default
    ``<scenario>_station``, numbered from the second one on). ``pour_controller=False``: no
    controller, a ``desired_state`` input for the joint servos instead of ``goal``."""
    from focus_drake.rope.station_parts import default_station_name

    if not isinstance(scenario, WateringScenario):
        from focus_drake.water.scenario import load_watering_scenario

        scenario = load_watering_scenario(scenario)
    station = WateringStation()
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=scenario.time_step, discrete_contact_approximation="lagged"),
        builder)
    friction = CoulombFriction(0.5, 0.5)
    c = scenario.container
    inst = plant.AddModelInstance("container")
    # Small masses on the intermediate bodies: exactly massless links make the mass matrix
    # singular along the chain.
    link_inertia = SpatialInertia(0.01, np.zeros(3), UnitInertia.SolidSphere(0.01))
    parent = plant.world_frame()
    joints = []
    for axis_name, axis in (("x", [1, 0, 0]), ("y", [0, 1, 0]), ("z", [0, 0, 1])):
        link = plant.AddRigidBody(f"container_link_{axis_name}", inst, link_inertia)
        joint = plant.AddJoint(PrismaticJoint(f"container_{axis_name}", parent, link.body_frame(), axis))
        joints.append(joint)
        parent = link.body_frame()
    outer_h = c.height + c.wall_thickness
    box_inertia = SpatialInertia.SolidBoxWithMass(c.mass, c.width + 2 * c.wall_thickness,
                                                  c.depth + 2 * c.wall_thickness, outer_h)
    # The body frame is at the inner-floor centre; the box's centre of mass is half-way up.
    box_inertia = box_inertia.Shift([0.0, 0.0, -0.5 * c.height])
    box = plant.AddRigidBody("container", inst, box_inertia)
    tilt = plant.AddJoint(RevoluteJoint("container_tilt", parent, box.body_frame(), [0, 1, 0]))
    joints.append(tilt)
    _open_box(plant, box, "container", c.width, c.depth, c.height, c.wall_thickness, CONTAINER_COLOR, friction)
    gains = [(scenario.control.kp_translation, scenario.control.kd_translation)] * 3 + [
        (scenario.control.kp_tilt, scenario.control.kd_tilt)]
    for joint, (kp, kd) in zip(joints, gains):
        actuator = plant.AddJointActuator(f"{joint.name()}_actuator", joint)
        actuator.set_controller_gains(PdControllerGains(p=kp, d=kd))
    plant.set_gravity_enabled(inst, False)

    tg = scenario.target
    target_inst = plant.AddModelInstance("target")
    target_body = plant.AddRigidBody("target", target_inst, SpatialInertia.SolidBoxWithMass(1.0, 0.1, 0.1, 0.1))
    plant.WeldFrames(plant.world_frame(), target_body.body_frame(), RigidTransform(list(tg.position)))
    _open_box(plant, target_body, "target", tg.width, tg.depth, tg.height, tg.wall_thickness, TARGET_COLOR, friction)

    plant_ids, footprint = ([], None)
    if scenario.plant is not None:
        plant_ids, footprint = _add_plant(plant, scenario, friction)
    plant.Finalize()

    geometry = ContainerGeometry(c.width, c.depth, c.height)
    opening = TargetOpening(tuple(float(v) for v in tg.position), ContainerGeometry(tg.width, tg.depth, tg.height))
    w = scenario.water
    params = WaterParameters(viscosity=w.viscosity, viscosity_ref=w.viscosity_ref,
                             discharge_coefficient=w.discharge_coefficient, splash_fraction=w.splash_fraction)
    initial_volume = c.width * c.depth * w.fill_height
    water = builder.AddSystem(WaterSystem(geometry, params, opening, footprint, initial_volume, scenario.time_step))
    water.set_name("water")
    builder.Connect(plant.get_state_output_port(inst), water.get_input_port(0))

    q0 = np.array([*c.initial_position, c.initial_angle], dtype=float)
    controller = hold = None
    if pour_controller:
        ctrl = scenario.control
        controller = builder.AddNamedSystem("pour_controller", PourController(
            [ctrl.k_pos, ctrl.k_pos, 0.0, ctrl.k_angle], ctrl.tick_period, scenario.time_step, q0))
        builder.Connect(controller.GetOutputPort("desired_state"), plant.get_desired_state_input_port(inst))
        builder.ExportInput(controller.GetInputPort("goal"), "goal")
    else:
        hold = builder.AddNamedSystem("desired_state_hold", DesiredStateHold(np.r_[q0, np.zeros(4)]))
        builder.Connect(hold.get_output_port(), plant.get_desired_state_input_port(inst))
        builder.ExportInput(hold.get_input_port(), "desired_state")
    builder.ExportOutput(plant.get_state_output_port(inst), "container_state")
    builder.ExportOutput(water.get_output_port(0), "water_volumes")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
    builder.ExportOutput(plant.get_state_output_port(), "plant_state")
    if controller is not None:
        builder.ExportOutput(controller.GetOutputPort("command"), "command")
    visualizer = None
    if meshcat is not None:
        from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams

        visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, MeshcatVisualizerParams())
    builder.BuildInto(station)
    station.set_name(name or default_station_name(scenario.name))
    plant.SetDefaultPositions(inst, q0)
    station.scenario, station.plant, station.scene_graph, station.water = scenario, plant, scene_graph, water
    station.container_instance, station.pour_controller, station.hold = inst, controller, hold
    station.plant_geometry_ids = frozenset(
        plant.GetCollisionGeometriesForBody(plant.GetBodyByName("plant_stem"))) \
        if scenario.plant is not None else frozenset()
    station.container_geometry, station.target_opening = geometry, opening
    station.plant_footprint, station.initial_volume = footprint, initial_volume
    station.visualizer, station.meshcat = visualizer, meshcat
    return station


def build_watering_diagram(scenario: WateringScenario, meshcat: Meshcat | None = None, name: str | None = None,
                           pour_controller: bool = True) -> WateringStation:
    """The same as :func:`MakeWateringStation` (the name the environment and older code use)."""
    return MakeWateringStation(scenario, meshcat, name, pour_controller)


# The name of the scene record before the scene became a Diagram.
WateringScene = WateringStation
