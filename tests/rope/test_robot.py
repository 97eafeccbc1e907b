"""The dual-arm robot model, the engine bay, and Pinocchio vs Drake kinematics."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import DiagramBuilder

from focus_drake.rope import robot as R
from focus_drake.rope.kinematics import RobotKinematics, rotation_angle
from focus_drake.paths import make_parser, models_dir
from replay_masks import masks  # tests/support
from repo_scripts import load_script  # tests/support


@pytest.fixture(scope="module")
def kinematics():
    return RobotKinematics()


@pytest.fixture(scope="module")
def drake_robot():
    plant = MultibodyPlant(0.0)
    robot = R.add_robot(plant, make_parser(plant))
    plant.Finalize()
    return plant, robot, plant.CreateDefaultContext()


@pytest.fixture(scope="module")
def scene():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.01)
    parser = make_parser(plant)
    robot = R.add_robot(plant, parser)
    bay = R.add_engine_bay(plant, parser)
    plant.Finalize()
    diagram = builder.Build()
    return plant, scene_graph, robot, bay, diagram


def test_urdf_is_16_dof_with_primitive_geometry_and_limits():
    urdf = models_dir() / "robot" / "dual_arm.urdf"
    root = ET.parse(urdf).getroot()
    revolute = [j for j in root.findall("joint") if j.get("type") == "revolute"]
    assert [j.get("name") for j in revolute] == list(R.JOINT_NAMES)
    for joint in revolute:
        limit = joint.find("limit")
        for key in ("lower", "upper", "velocity", "effort"):
            assert limit is not None and float(limit.get(key)) != 0.0, (joint.get("name"), key)
    shapes = {g.tag for geometry in root.iter("geometry") for g in geometry}
    assert shapes <= {"box", "cylinder", "sphere"}, shapes
    assert root.find("link[@name='world']") is not None
    transmissions = {t.find("joint").get("name") for t in root.findall("transmission")}
    assert transmissions == set(R.JOINT_NAMES)
    # Masses are plausible for a torso with two arms (no massless moving link).
    masses = [float(link.find("inertial/mass").get("value"))
              for link in root.findall("link") if link.find("inertial") is not None]
    assert 50.0 < sum(masses) < 120.0 and min(masses) > 0.0


def test_the_shipped_urdf_is_what_its_generator_writes():
    generator = load_script("models/robot/generate_dual_arm.py")
    assert generator.build() == (models_dir() / "robot" / "dual_arm.urdf").read_text(), \
        "dual_arm.urdf differs from generate_dual_arm.py's output: run the script"


def test_no_robot_or_bay_colour_is_near_the_ropes_orange(scene):
    """A replay tells the rope by its orange: the left arm's orange (0.95, 0.55, 0.15) matched
    tests/rope/test_replay_browser.py's rope mask, and filled a third of the target scene's frame."""
    from pydrake.geometry import Role

    from focus_drake.rope.model import ROPE_COLOR

    _plant, scene_graph, *_ = scene
    inspector = scene_graph.model_inspector()
    colours = {}
    for geometry in inspector.GetAllGeometryIds(Role.kIllustration):
        props = inspector.GetIllustrationProperties(geometry)
        if props is not None and props.HasProperty("phong", "diffuse"):
            rgba = props.GetProperty("phong", "diffuse")
            name = f"{inspector.GetName(inspector.GetFrameId(geometry))}/{inspector.GetName(geometry)}"
            colours[name] = np.array([rgba.r(), rgba.g(), rgba.b()])
    assert len(colours) >= 20 and any("left_link" in name for name in colours), sorted(colours)
    for name, rgb in colours.items():
        assert not masks(255 * rgb[None, None])["rope"][0, 0], (name, rgb)  # the browser test's rope mask
        assert np.linalg.norm(rgb - ROPE_COLOR[:3]) > 0.3, (name, rgb, ROPE_COLOR)


def test_drake_loads_robot_welded_with_actuators_gains_and_no_gravity(scene):
    plant, _, robot, _, _ = scene
    assert plant.num_positions(robot) == 16 and plant.num_velocities(robot) == 16
    assert plant.num_actuated_dofs(robot) == 16
    R.check_robot_ordering(plant, robot)
    assert not plant.GetBodyByName("base", robot).is_floating_base_body()
    assert not plant.is_gravity_enabled(robot)
    for index in plant.GetJointActuatorIndices(robot):
        actuator = plant.get_joint_actuator(index)
        assert actuator.has_controller() and actuator.get_controller_gains().p > 0
    lower, upper = R.position_limits(plant, robot)
    assert np.all(np.isfinite(lower)) and np.all(upper > lower)
    assert np.all(R.velocity_limits(plant, robot) > 0)
    assert np.all(R.Q_NOMINAL > lower) and np.all(R.Q_NOMINAL < upper)
    for frame in R.TOOL_FRAMES:
        assert plant.HasFrameNamed(frame, robot)


def test_nominal_configuration_places_tools_in_front_above_the_bay_pointing_down(kinematics):
    poses = kinematics.fk(R.Q_NOMINAL)
    left, right = (poses[f][:3, 3] for f in R.TOOL_FRAMES)
    assert 0.3 <= np.linalg.norm(left - right) <= 0.4
    assert left[1] > 0 > right[1]  # left arm on +y
    engine_top = R.ENGINE_BLOCK[1][2]
    for p in (left, right):
        assert 0.4 < p[0] < R.ENGINE_BLOCK[0][0] and p[2] > engine_top + 0.15
    for f in R.TOOL_FRAMES:
        assert poses[f][:3, 2] @ np.array([0, 0, -1.0]) > 0.99  # tool z points down
    for side in ("left", "right"):
        np.testing.assert_allclose(poses[f"{side}_tool"][:3, 3], R.NOMINAL_TOOL_POSITIONS[side],
                                   atol=1e-3)


def test_pinocchio_and_drake_agree_on_tool_poses_and_jacobians(kinematics, drake_robot):
    plant, robot, context = drake_robot
    rng = np.random.default_rng(0)
    lower, upper = R.position_limits(plant, robot)
    world = plant.world_frame()
    worst_pose, worst_jacobian = 0.0, 0.0
    for _ in range(100):
        q = rng.uniform(lower, upper)
        plant.SetPositions(context, robot, q)
        poses = kinematics.fk(q)
        jacobians = kinematics.tool_jacobians(q)  # Drake's [w; v] rows
        for name in R.TOOL_FRAMES:
            frame = plant.GetFrameByName(name, robot)
            X = frame.CalcPoseInWorld(context).GetAsMatrix4()
            worst_pose = max(worst_pose, np.abs(X - poses[name]).max())
            J = plant.CalcJacobianSpatialVelocity(
                context, JacobianWrtVariable.kV, frame, np.zeros(3), world, world)
            worst_jacobian = max(worst_jacobian, np.abs(J - jacobians[name]).max())
    assert worst_pose < 1e-9, worst_pose
    assert worst_jacobian < 1e-9, worst_jacobian


def test_pinocchio_row_convention_is_linear_first(kinematics):
    q = R.Q_NOMINAL
    drake_rows = kinematics.tool_jacobians(q, "drake")["left_tool"]
    pin_rows = kinematics.tool_jacobians(q, "pinocchio")["left_tool"]
    np.testing.assert_array_equal(pin_rows[:3], drake_rows[3:])
    with pytest.raises(ValueError, match="convention"):
        kinematics.tool_jacobians(q, "ros")


def test_batched_numpy_kinematics_match_pinocchio(kinematics):
    rng = np.random.default_rng(1)
    Q = rng.uniform(kinematics.lower, kinematics.upper, (40, 16))
    positions, rotations, jac = kinematics.batch_fk(Q, with_jacobian=True)
    for i, q in enumerate(Q):
        poses = kinematics.fk(q)
        jacobians = kinematics.tool_jacobians(q, "pinocchio")
        for t, name in enumerate(R.TOOL_FRAMES):
            np.testing.assert_allclose(positions[i, t], poses[name][:3, 3], atol=1e-12)
            np.testing.assert_allclose(rotations[i, t], poses[name][:3, :3], atol=1e-12)
            np.testing.assert_allclose(jac[i, t], jacobians[name], atol=1e-12)


def test_inverse_kinematics_solutions_are_within_limits_and_on_target(kinematics):
    rng = np.random.default_rng(2)
    nominal = np.concatenate([kinematics.nominal_poses[f][:3, 3] for f in R.TOOL_FRAMES])
    targets = nominal + rng.uniform(-0.12, 0.12, (300, 6))
    q, ok = kinematics.inverse_kinematics(targets[:, :3], targets[:, 3:])
    assert ok.mean() > 0.9  # a small box around the nominal tools is inside the workspace
    assert np.all(q >= kinematics.lower) and np.all(q <= kinematics.upper)
    positions, rotations, _ = kinematics.batch_fk(q[ok])
    error = np.linalg.norm(positions - targets[ok].reshape(-1, 2, 3), axis=-1)
    assert error.max() < 0.005
    assert np.degrees(rotation_angle(rotations, kinematics.held_rotations[None]).max()) < 2.0


def test_reachable_rejects_targets_out_of_reach_and_checks_its_inputs(kinematics):
    far = np.array([[1.9, 0.2, 0.9], [0.6, 0.2, 2.5], [0.62, 0.18, 0.90]])
    near = np.array([[0.62, -0.18, 0.90], [0.62, -0.18, 0.90], [0.62, -0.18, 0.90]])
    assert kinematics.reachable(far, near).tolist() == [False, False, True]
    with pytest.raises(ValueError, match="left_positions"):
        kinematics.reachable(far[:, :2], near)
    with pytest.raises(ValueError, match="q_seed"):
        kinematics.reachable(far, near, q_seed=np.zeros(3))


def test_targets_near_the_nominal_pose_are_reached_within_tolerance(kinematics):
    # 4,000 targets within 0.1 m of the nominal tool positions: every one is reachable, the
    # returned q is within the joint limits and its tools are within the position tolerance.
    # (Speed is measured by benchmarks/reachability_speed.py, not here.)
    rng = np.random.default_rng(3)
    nominal = np.concatenate([kinematics.nominal_poses[f][:3, 3] for f in R.TOOL_FRAMES])
    targets = nominal + rng.uniform(-0.1, 0.1, (4000, 6))
    q, ok = kinematics.inverse_kinematics(targets[:, :3], targets[:, 3:])
    assert ok.all()
    assert np.all(q >= kinematics.lower) and np.all(q <= kinematics.upper)
    positions, _, _ = kinematics.batch_fk(q)
    tol = kinematics.settings.position_tolerance
    assert np.linalg.norm(positions[:, 0] - targets[:, :3], axis=1).max() < tol
    assert np.linalg.norm(positions[:, 1] - targets[:, 3:], axis=1).max() < tol


def test_engine_bay_is_static_and_its_regions_are_where_documented(scene):
    plant, scene_graph, robot, bay, diagram = scene
    assert plant.num_positions(bay) == 0
    context = diagram.CreateDefaultContext()
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), robot, R.Q_NOMINAL)
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    inspector = query.inspector()
    bay_geometries = set(plant.GetCollisionGeometriesForBody(plant.GetBodyByName("bay", bay)))
    assert len(bay_geometries) >= 10

    def distance_to_bay(point):
        results = query.ComputeSignedDistanceToPoint(np.asarray(point, float), threshold=1.0)
        return min(r.distance for r in results if r.id_G in bay_geometries)

    centre = lambda box: (np.array(box[0]) + np.array(box[1])) / 2  # noqa: E731
    assert distance_to_bay(centre(R.ENGINE_BLOCK)) < -0.05  # inside the block
    assert distance_to_bay(centre(R.UNDER_ENGINE)) > 0.04  # free, room for the rope
    assert distance_to_bay(centre(R.NARROW_PASSAGE)) > 0.03
    assert distance_to_bay(centre(R.NARROW_PASSAGE)) < 0.06  # but narrow
    assert distance_to_bay(centre(R.ALTERNATOR)) < 0.0
    assert distance_to_bay([0.9, 0.0, R.BAY_FLOOR_Z - 0.01]) < 0.0  # floor top at BAY_FLOOR_Z
    assert distance_to_bay([0.9, 0.0, R.BAY_FLOOR_Z + 0.01]) > 0.0
    # At the nominal configuration the robot touches neither itself nor the engine bay.
    assert len(query.ComputePointPairPenetration()) == 0
    names = {inspector.GetName(g) for g in bay_geometries}
    assert {"engine_block", "alternator", "strut_tower"} <= {re.sub(".*::", "", n) for n in names}


def test_add_robot_refuses_a_finalised_plant():
    plant = MultibodyPlant(0.0)
    plant.Finalize()
    with pytest.raises(ValueError, match="finalised"):
        R.add_robot(plant, make_parser(plant))
