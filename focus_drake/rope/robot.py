"""The target scene's dual-arm robot and engine bay, on the Drake side.

The robot (``models/robot/dual_arm.urdf``) has 16 revolute joints: torso yaw, torso pitch, then
seven per arm (left arm on +y). It stands at the world origin facing +x. Each arm ends in a
``left_tool`` / ``right_tool`` frame (the point where a rope end is held, +z out of the
gripper). The engine bay (``models/engine_bay/engine_bay.sdf``) is a static model in front of
the robot; the key regions below are in world coordinates, metres.

Joint order: the plant's positions of the robot instance, its actuators and
``focus_drake.rope.kinematics.RobotKinematics`` all use ``JOINT_NAMES`` order.
"""

from __future__ import annotations

import numpy as np

ROBOT_URDF_URI = "package://focus_drake/robot/dual_arm.urdf"
ENGINE_BAY_SDF_URI = "package://focus_drake/engine_bay/engine_bay.sdf"
# The second mock-up (diagrams/target_rope_bay2.yaml): starts 10 cm clear, paths 5 cm clear.
ENGINE_BAY_V2_SDF_URI = "package://focus_drake/engine_bay/engine_bay_v2.sdf"
ROBOT_MODEL_NAME = "dual_arm"
ENGINE_BAY_MODEL_NAME = "engine_bay"

ARM_JOINT_NAMES = {
    side: tuple(f"{side}_joint_{i}" for i in range(1, 8)) for side in ("left", "right")
}
JOINT_NAMES = ("torso_yaw", "torso_pitch") + ARM_JOINT_NAMES["left"] + ARM_JOINT_NAMES["right"]
NUM_JOINTS = len(JOINT_NAMES)  # 16

LEFT_TOOL_FRAME = "left_tool"
RIGHT_TOOL_FRAME = "right_tool"
TOOL_FRAMES = (LEFT_TOOL_FRAME, RIGHT_TOOL_FRAME)
# Bodies whose geometry surrounds a tool point: the rope end held there should not collide
# with them (filter rope end vs these bodies).
GRIPPER_BODIES = {
    "left": ("left_link_7", "left_gripper", "left_tool"),
    "right": ("right_link_7", "right_gripper", "right_tool"),
}

# Both tools 0.36 m apart, 0.62 m in front of the robot at z 0.90 (above the engine bay),
# pointing straight down (tool z = -z world, tool x = +x world). Found by a symmetric IK with
# every joint inside 70 % of its range, then rounded: the nominal tool poses are defined as
# the forward kinematics of this q, not the round numbers.
Q_NOMINAL = np.array(
    [0.0, -0.171,
     -0.576, 1.356, 1.756, 1.356, -1.521, -1.466, -0.799,
     0.576, 1.356, -1.756, 1.356, 1.521, -1.466, 0.799]
)
NOMINAL_TOOL_POSITIONS = {"left": (0.62, 0.18, 0.90), "right": (0.62, -0.18, 0.90)}

# PD gains of the joint actuators (N m / rad, N m s / rad), torso first, then per arm joint.
# SAP treats actuator PD implicitly, so stiff gains stay stable at dt = 0.01 s.
TORSO_GAINS = ((4000.0, 400.0), (4000.0, 400.0))
ARM_GAINS = (
    (2000.0, 200.0), (2000.0, 200.0), (1000.0, 100.0), (1000.0, 100.0),
    (400.0, 40.0), (200.0, 20.0), (200.0, 20.0),
)

# Engine-bay regions (world, metres) as axis-aligned boxes (lower corner, upper corner).
BAY_FLOOR_Z = 0.25
ENGINE_BLOCK = ((0.78, -0.20, 0.42), (1.08, 0.20, 0.64))
UNDER_ENGINE = ((0.78, -0.13, 0.25), (1.08, 0.13, 0.42))  # the rope goal region
ENGINE_MOUNTS = (((0.89, 0.13, 0.25), (0.97, 0.19, 0.42)),
                 ((0.89, -0.19, 0.25), (0.97, -0.13, 0.42)))
NARROW_PASSAGE = ((0.83, 0.20, 0.25), (1.03, 0.29, 0.64))  # engine side to strut tower, 9 cm
STRUT_TOWER = ((0.83, 0.29, 0.25), (1.03, 0.35, 0.69))
ALTERNATOR = ((0.68, -0.18, 0.50), (0.78, -0.06, 0.62))  # bounding box of the protrusion
INTAKE_MANIFOLD = ((0.895, -0.18, 0.64), (0.965, 0.18, 0.71))
SIDE_RAILS = (((0.60, 0.39, 0.45), (1.30, 0.45, 0.55)),
              ((0.60, -0.45, 0.45), (1.30, -0.39, 0.55)))
RADIATOR_SUPPORT = ((1.22, -0.45, 0.56), (1.28, 0.45, 0.64))
STRUT_BRACE = ((1.115, -0.40, 0.755), (1.165, 0.40, 0.805))


def robot_urdf_path() -> str:
    """Filesystem path of the robot URDF (for Pinocchio, which has no package map)."""
    from focus_drake.paths import models_dir

    return str(models_dir() / "robot" / "dual_arm.urdf")


def add_robot(plant, parser, *, gravity_compensated: bool = True, set_gains: bool = True):
    """Adds the dual-arm robot to ``plant`` (not finalised), welded to the world at the origin.

    Registers the ``focus_drake`` package with the parser's package map, sets the PD gains of
    every joint actuator (so the plant's ``desired_state`` input of the robot instance tracks
    joint commands) and, with ``gravity_compensated``, disables gravity on the robot instance,
    which stands for an ideal gravity-compensation term in the joint controller. Returns the
    robot's ModelInstanceIndex.
    """
    from pydrake.multibody.tree import PdControllerGains

    from focus_drake.paths import package_map_add

    if plant.is_finalized():
        raise ValueError(
            "add_robot: the plant is already finalised; add the robot before Finalize()"
        )
    package_map_add(parser.package_map())
    (robot,) = parser.AddModels(url=ROBOT_URDF_URI)
    # The URDF's 'world' link is the plant's world body and world_to_base welds the base;
    # nothing more to weld. Check it did not come in as a floating base.
    if not plant.HasJointNamed("world_to_base", robot):
        raise RuntimeError(f"{ROBOT_URDF_URI}: expected the fixed joint world_to_base")
    if gravity_compensated:
        plant.set_gravity_enabled(robot, False)
    if set_gains:
        gains = dict(zip(JOINT_NAMES, TORSO_GAINS + ARM_GAINS + ARM_GAINS))
        # GetJointActuatorIndices(robot) is empty before Finalize(); scan all actuators.
        from pydrake.multibody.tree import JointActuatorIndex

        for i in range(plant.num_actuators()):
            actuator = plant.get_joint_actuator(JointActuatorIndex(i))
            if actuator.model_instance() != robot:
                continue
            kp, kd = gains[actuator.joint().name()]
            actuator.set_controller_gains(PdControllerGains(p=kp, d=kd))
    return robot


def add_engine_bay(plant, parser, url: str | None = None):
    """Adds a static engine-bay model (its frame is the world frame): ``url`` (a package:// URI
    or a file path; a scenario's ``engine_bay``), None for the original mock-up
    ``ENGINE_BAY_SDF_URI``. Returns its instance."""
    from focus_drake.paths import package_map_add

    package_map_add(parser.package_map())
    url = ENGINE_BAY_SDF_URI if url is None else url
    (bay,) = parser.AddModels(url=url) if "://" in url else parser.AddModels(url)
    return bay


def check_robot_ordering(plant, robot) -> None:
    """Raises if the robot's positions or actuators are not in ``JOINT_NAMES`` order.

    The controller, the kinematics and the ``desired_state`` input all assume that order.
    """
    joints = [plant.get_joint(i) for i in plant.GetJointIndices(robot)]
    by_position = sorted(
        (j for j in joints if j.num_positions() == 1), key=lambda j: j.position_start()
    )
    names = tuple(j.name() for j in by_position)
    if names != JOINT_NAMES:
        raise RuntimeError(f"robot position order {names} differs from JOINT_NAMES {JOINT_NAMES}")
    actuated = tuple(
        plant.get_joint_actuator(i).joint().name() for i in plant.GetJointActuatorIndices(robot)
    )
    if actuated != JOINT_NAMES:
        raise RuntimeError(
            f"robot actuator order {actuated} differs from JOINT_NAMES {JOINT_NAMES}"
        )


def position_limits(plant, robot) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper joint position limits (rad) of the robot, JOINT_NAMES order."""
    lower = plant.GetPositionLowerLimits()
    upper = plant.GetPositionUpperLimits()
    index = _position_indices(plant, robot)
    return lower[index], upper[index]


def velocity_limits(plant, robot) -> np.ndarray:
    """Joint velocity limits (rad/s, symmetric) of the robot, JOINT_NAMES order."""
    upper = plant.GetVelocityUpperLimits()
    joints = [plant.GetJointByName(name, robot) for name in JOINT_NAMES]
    return np.array([upper[j.velocity_start()] for j in joints])


def _position_indices(plant, robot) -> np.ndarray:
    return np.array([plant.GetJointByName(name, robot).position_start() for name in JOINT_NAMES])
