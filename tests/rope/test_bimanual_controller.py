"""BimanualGripperController on the dual-arm robot in a MultibodyPlant (no rope)."""

from __future__ import annotations

import builtins

import numpy as np
import pytest
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from focus_drake.paths import make_parser
from focus_drake.rope.kinematics import RobotKinematics, rotation_angle
from focus_drake.rope.robot import Q_NOMINAL, TOOL_FRAMES, add_engine_bay, add_robot
from focus_drake.rope.systems.controller_status import (
    JOINT_LIMIT,
    OVER_STRETCHED,
    REACHED,
    UNREACHABLE,
)
from focus_drake.rope.systems.bimanual_controller import add_bimanual_gripper_controller

TIME_STEP = 0.01


class Scene:
    """Robot + engine bay + controller, with a settable constant action."""

    def __init__(self, **controller_kwargs):
        builder = DiagramBuilder()
        plant, _ = AddMultibodyPlantSceneGraph(builder, TIME_STEP)
        parser = make_parser(plant)
        self.robot = add_robot(plant, parser)
        add_engine_bay(plant, parser)
        plant.Finalize()
        self.plant = plant
        self.controller = add_bimanual_gripper_controller(
            builder, plant, self.robot, time_step=TIME_STEP, **controller_kwargs
        )
        self.source = builder.AddSystem(ConstantVectorSource(np.zeros(6)))
        builder.Connect(self.source.get_output_port(), self.controller.GetInputPort("action"))
        self.diagram = builder.Build()
        self.lower = plant.GetPositionLowerLimits()
        self.upper = plant.GetPositionUpperLimits()

    def reset(self, q=Q_NOMINAL):
        self.context = self.diagram.CreateDefaultContext()
        self.plant_context = self.plant.GetMyMutableContextFromRoot(self.context)
        self.plant.SetPositions(self.plant_context, self.robot, q)
        self.controller_context = self.controller.GetMyContextFromRoot(self.context)
        self.source_context = self.source.GetMyContextFromRoot(self.context)
        self.set_action(np.zeros(6))
        self.simulator = Simulator(self.diagram, self.context)

    def set_action(self, action):
        value = self.source.get_mutable_source_value(self.source_context)
        value.set_value(np.asarray(action, float))

    def output(self, name):
        return self.controller.GetOutputPort(name).Eval(self.controller_context)

    def q(self):
        return self.plant.GetPositions(self.plant_context, self.robot)

    def run_action(self, action, max_seconds=6.0, settle=0.3):
        """Runs until action_done (then settle seconds); returns the joint samples seen."""
        self.set_action(action)
        if self.context.get_time() == 0.0:
            self.simulator.Initialize()
        samples = []
        t_end = self.context.get_time() + max_seconds
        while self.context.get_time() < t_end:
            self.simulator.AdvanceTo(self.context.get_time() + 0.05)
            samples.append(self.q())
            if self.output("action_done")[0] > 0.5:
                break
        self.simulator.AdvanceTo(self.context.get_time() + settle)
        samples.append(self.q())
        return np.array(samples)


@pytest.fixture(scope="module")
def scene():
    return Scene()


@pytest.fixture(scope="module")
def kinematics():
    return RobotKinematics()


def _tool_positions(kinematics, q):
    fk = kinematics.fk(q)
    return np.concatenate([fk[f][:3, 3] for f in TOOL_FRAMES])


def _random_reachable_action(kinematics, q, rng, step=0.1):
    current = _tool_positions(kinematics, q)
    for _ in range(200):
        action = current + rng.uniform(-step, step, 6)
        if np.linalg.norm(action[:3] - action[3:]) < 0.2:
            continue  # grippers would touch
        if kinematics.reachable(action[None, :3], action[None, 3:], q)[0]:
            return action
    raise AssertionError("no reachable random action found near the current tools")


def test_random_reachable_actions_track_within_5mm_and_2deg(scene, kinematics):
    rng = np.random.default_rng(7)
    scene.reset()
    held = {f: kinematics.nominal_poses[f][:3, :3] for f in TOOL_FRAMES}
    worst_position, worst_angle = 0.0, 0.0
    for _ in range(20):
        action = _random_reachable_action(kinematics, scene.q(), rng)
        samples = scene.run_action(action)
        status = scene.output("status")
        assert status == REACHED, status
        # Joint limits never exceeded (measured, at every 0.05 s sample; the SAP joint-limit
        # constraint allows only a sliver of penetration).
        assert np.all(samples >= scene.lower - 1e-4) and np.all(samples <= scene.upper + 1e-4)
        commanded = scene.output("desired_state")[:16]
        assert np.all(commanded >= scene.lower) and np.all(commanded <= scene.upper)
        fk = kinematics.fk(scene.q())
        measured = np.concatenate([fk[f][:3, 3] for f in TOOL_FRAMES])
        error = np.linalg.norm((measured - action).reshape(2, 3), axis=1)
        np.testing.assert_allclose(scene.output("tracking_error"), error, atol=1e-9)
        angle = builtins.max(float(rotation_angle(fk[f][:3, :3], held[f])) for f in TOOL_FRAMES)
        worst_position = builtins.max(worst_position, float(error.max()))
        worst_angle = builtins.max(worst_angle, angle)
    assert worst_position < 0.005, worst_position
    assert np.degrees(worst_angle) < 2.0, np.degrees(worst_angle)


def test_tools_move_in_straight_lines_at_the_set_speed(scene, kinematics):
    scene.reset()
    start = _tool_positions(kinematics, Q_NOMINAL)
    action = start + np.array([0.08, 0.0, -0.06, 0.0, 0.0, 0.0])  # left tool moves 0.1 m
    scene.set_action(action)
    scene.simulator.Initialize()
    scene.simulator.AdvanceTo(0.5)
    mid = _tool_positions(kinematics, scene.q())
    direction = (action[:3] - start[:3]) / 0.1
    travelled = float(np.dot(mid[:3] - start[:3], direction))
    off_line = np.linalg.norm(mid[:3] - start[:3] - travelled * direction)
    assert 0.04 < travelled < 0.055, travelled  # 0.1 m/s for ~0.5 s (minus PD lag)
    assert off_line < 0.002, off_line
    assert np.linalg.norm(mid[3:] - start[3:]) < 0.002  # the right tool stays put
    assert scene.output("action_done")[0] == 0.0


def test_unreachable_target_is_flagged_without_crash(scene, kinematics):
    scene.reset()
    start = _tool_positions(kinematics, Q_NOMINAL)
    action = start.copy()
    action[0] = 1.8  # left tool far beyond the arm's reach
    samples = scene.run_action(action, max_seconds=15.0)
    status = scene.output("status")
    assert status.split(":")[0] in (UNREACHABLE, JOINT_LIMIT), status
    assert scene.output("action_done")[0] == 1.0
    assert np.all(np.isfinite(samples))
    assert np.all(samples >= scene.lower - 1e-4) and np.all(samples <= scene.upper + 1e-4)
    # The robot stopped where it could still follow the line, and still obeys new actions.
    back = _random_reachable_action(kinematics, scene.q(), np.random.default_rng(3), 0.05)
    scene.run_action(back)
    assert scene.output("status") == REACHED


def test_over_stretch_stops_the_motion(kinematics):
    scene = Scene(max_tool_distance=0.45)
    scene.reset()
    start = _tool_positions(kinematics, Q_NOMINAL)
    action = start + np.array([0.0, 0.08, 0.0, 0.0, -0.08, 0.0])  # 0.36 -> 0.52 m apart
    scene.run_action(action)
    status = scene.output("status")
    assert status.startswith(OVER_STRETCHED), status
    tools = _tool_positions(kinematics, scene.q())
    assert np.linalg.norm(tools[:3] - tools[3:]) <= 0.45 + 0.002


def test_reachable_agrees_with_the_controller(scene, kinematics):
    # Targets straddling the edge of the workspace, one action each from the nominal pose.
    rng = np.random.default_rng(11)
    start = _tool_positions(kinematics, Q_NOMINAL)
    agree = 0
    cases = 8
    outcomes = []
    for _ in range(cases):
        action = start + np.concatenate([[rng.uniform(0.2, 0.5)], rng.uniform(-0.1, 0.1, 2),
                                         [rng.uniform(0.2, 0.5)], rng.uniform(-0.1, 0.1, 2)])
        predicted = bool(kinematics.reachable(action[None, :3], action[None, 3:])[0])
        scene.reset()
        scene.run_action(action, max_seconds=6.0, settle=0.0)
        reached = scene.output("status") == REACHED
        outcomes.append((predicted, reached))
        agree += predicted == reached
    predictions = [p for p, _ in outcomes]
    assert any(predictions) and not all(predictions), outcomes  # the sample tests both sides
    # What reachable() accepts, the controller reaches (the planner relies on that). The
    # converse fails near the workspace edge at times: IK from the nominal seed may miss a
    # configuration the straight-line motion finds (28 of 30 agreed in a longer run).
    assert all(reached for predicted, reached in outcomes if predicted), outcomes
    assert agree >= cases - 2, outcomes


def test_reset_to_an_ik_configuration_then_hold_and_move(scene, kinematics):
    left, right = np.array([0.60, 0.15, 0.95]), np.array([0.60, -0.20, 0.95])
    q, ok = kinematics.inverse_kinematics(left[None], right[None])
    assert ok[0]
    scene.reset(q[0])
    scene.simulator.Initialize()
    scene.controller.reset(scene.controller.GetMyMutableContextFromRoot(scene.context), q[0])
    np.testing.assert_allclose(scene.output("desired_state")[:16], q[0], atol=1e-12)
    assert scene.output("status") == "idle" and scene.output("action_done")[0] == 1.0
    # An action at the tools' own positions: nothing moves.
    fk = kinematics.fk(q[0])
    here = np.concatenate([fk[f][:3, 3] for f in TOOL_FRAMES])
    scene.run_action(here, settle=0.5)
    assert np.abs(scene.q() - q[0]).max() < 1e-3
    action = here + np.array([0.05, 0.0, -0.05, 0.0, -0.05, 0.0])
    scene.run_action(action)
    assert scene.output("status") == REACHED
    assert scene.output("tracking_error").max() < 0.005
    with pytest.raises(ValueError, match="16 finite"):
        scene.controller.reset(scene.controller.GetMyMutableContextFromRoot(scene.context),
                               np.zeros(3))
