"""The source rope scene: physics sanity, environment step, and the reusable systems."""

import numpy as np
import pytest

from focus_drake.rope.env import RopeEnvironment, max_gripper_distance_along_motion
from focus_drake.rope.scenario import load_scenario

L = 0.8


@pytest.fixture(scope="module")
def env():
    return RopeEnvironment(load_scenario("source_rope"))


def rope_points(state):
    return state[:75].reshape(25, 3)


def polyline_length(points):
    return np.linalg.norm(np.diff(points, axis=0), axis=1).sum()


def check_rope_holds(state, tol=0.02 * L):
    pts = rope_points(state)
    assert abs(polyline_length(pts) - L) < tol
    # The ends are held by the grippers (ball constraints).
    assert np.linalg.norm(pts[0] - state[75:78]) < 0.005
    assert np.linalg.norm(pts[-1] - state[78:81]) < 0.005


def test_hanging_rope_sags_in_the_middle(env):
    state = env.reset()
    check_rope_holds(state)
    pts = rope_points(state)
    lowest = int(np.argmin(pts[:, 2]))
    assert 10 <= lowest <= 14, f"lowest point is rope point {lowest}"
    assert pts[lowest, 2] < min(state[77], state[80]) - 0.1
    # Evenly spaced points: every link is 0.8 / 24 long.
    assert np.allclose(np.linalg.norm(np.diff(pts, axis=0), axis=1), L / 24, atol=1e-9)


def test_random_actions_reach_targets_without_explosion(env):
    env.reset()
    rng = np.random.default_rng(3)
    previous, executed = None, 0
    for _ in range(20):
        action, disp = env.sample_random_action(rng, previous)
        tr = env.step(action)
        previous = disp if tr.feasible else None
        if not tr.feasible:
            assert tr.reason and np.array_equal(tr.state, tr.next_state)
            continue
        executed += 1
        assert np.all(np.isfinite(tr.next_state))
        check_rope_holds(tr.next_state)
        # Grippers within 5 mm of their targets after the action.
        assert np.linalg.norm(tr.next_state[75:78] - action[:3]) < 0.005
        assert np.linalg.norm(tr.next_state[78:81] - action[3:]) < 0.005
        # No explosion: the rope stays near the grippers and is at rest after settling.
        assert np.abs(rope_points(tr.next_state) - tr.next_state[75:78]).max() < L + 0.01
        v = env.station.plant.GetVelocities(env.station.plant.GetMyContextFromRoot(env.context))
        assert np.abs(v).max() < 5.0
    assert executed >= 10


def test_rope_length_preserved_while_moving(env):
    env.reset()
    g = env.gripper_positions
    action = g + np.array([0.1, 0.0, 0.05, 0.1, 0.05, 0.05])
    env._action_port.FixValue(env.context, action)
    for _ in range(10):  # sample during the motion, not only after settling
        env.simulator.AdvanceTo(env.context.get_time() + 0.1)
        check_rope_holds(env.observe())


def test_refused_actions(env):
    env.reset()
    g = env.gripper_positions
    t_before, state_before = env.context.get_time(), env.observe()
    far_apart = np.concatenate([g[:3] + [0, 0.4, 0], g[3:] - [0, 0.4, 0]])
    tr = env.step(far_apart)
    assert not tr.feasible and "over-stretched" in tr.reason
    outside = np.concatenate([g[:3] + [0, 0, 5.0], g[3:]])
    tr = env.step(outside)
    assert not tr.feasible and "workspace" in tr.reason
    # Refused actions are not simulated: no time passed, nothing moved.
    assert env.context.get_time() == t_before
    np.testing.assert_array_equal(env.observe(), state_before)
    ok, reason = env.check_action(np.ones(5))
    assert not ok and "6 numbers" in reason


def test_stretch_check_sees_the_middle_of_the_motion():
    # Both end configurations are fine, but the left gripper arrives early and the right one
    # passes through a far point on its way.
    zero = np.zeros(3)
    d = max_gripper_distance_along_motion(zero, np.array([0.5, 0, 0]), zero, np.array([0.5, 0, 0]))
    assert d == pytest.approx(0.5)
    d = max_gripper_distance_along_motion(zero, np.array([0.0, 0.3, 0]), np.array([0.0, 0.1, 0]),
                                          np.array([0.0, 0.3, 0.0]))
    assert d == pytest.approx(0.3)


def test_systems_ports_are_named(env):
    d = env.diagram
    for name in ("rope_state", "gripper_positions", "rope_contact", "action_done"):
        assert d.HasOutputPort(name)
    assert d.GetInputPort("action").size() == 6
    assert d.GetOutputPort("rope_state").size() == 75
    sensor = d.GetSubsystemByName("rope_state_sensor")
    assert sensor.GetOutputPort("rope_state").size() == 75
    driver = d.GetSubsystemByName("gripper_driver")
    assert driver.GetOutputPort("desired_state").size() == 12


def test_quasi_static_step_ends_at_rest_or_is_flagged(env):
    """After a step the rope is at rest (largest point speed below the threshold) unless the
    settle cap was hit and flagged; the recorded settle time is what was simulated."""
    s = env.scenario
    assert s.settle_speed_threshold > 0 and s.settle_damping > 0
    env.reset()
    rng = np.random.default_rng(11)
    previous = None
    for _ in range(6):
        action, disp = env.sample_random_action(rng, previous)
        if not env.check_action(action)[0]:
            previous = None
            continue
        g = env.gripper_positions
        move = max(np.linalg.norm(action[:3] - g[:3]), np.linalg.norm(action[3:] - g[3:])) / s.grippers.speed
        t0 = env.context.get_time()
        tr = env.step(action)
        previous = disp
        info = tr.info
        assert s.settle_time - 1e-9 <= info["settle_seconds"] <= s.settle_time_max + 1e-9
        # Motion (move time + 2 time steps) then the settle: nothing else was simulated.
        elapsed = env.context.get_time() - t0
        assert elapsed == pytest.approx(move + 2 * s.plant_config.time_step + info["settle_seconds"], abs=1e-6)
        if info["settle_capped"]:
            assert info["settle_seconds"] == pytest.approx(s.settle_time_max)
            continue
        assert info["settle_speed"] < s.settle_speed_threshold
        # The instantaneous speeds agree: the rope is at rest, not at a turning point.
        assert env.rope_point_speeds().max() < 2 * s.settle_speed_threshold
        # The settle damping is only for the settle: the rope's own damping is back.
        pc = env.station.plant.GetMyContextFromRoot(env.context)
        for j in env.station.rope.joints:
            assert np.all(j.GetDampingVector(pc) == s.rope.joint_damping)
        assert np.all(env._first_link_joint().GetDampingVector(pc) == 0.0)


def test_settled_rope_stays_put_without_the_settle_damping(env):
    """The end state of a quasi-static transition is a rest state of the scene's own rope:
    simulating 3 s more with the rope's own (low) damping moves no point by more than 5 mm."""
    env.reset()
    rng = np.random.default_rng(5)
    for _ in range(3):
        action, _ = env.sample_random_action(rng)
        if env.check_action(action)[0]:
            tr = env.step(action)
            if not tr.info["settle_capped"]:
                break
    x = env.observe()[:75]
    env.simulator.AdvanceTo(env.context.get_time() + 3.0)
    moved = np.linalg.norm((env.observe()[:75] - x).reshape(-1, 3), axis=1).max()
    assert moved < 0.005, f"a rope point moved {moved:.4f} m after the settle"


def test_fixed_settle_when_threshold_is_zero():
    s = load_scenario("source_rope")
    s.settle_speed_threshold, s.settle_time = 0.0, 0.5
    e = RopeEnvironment(s)
    tr = e.step(e.gripper_positions + np.array([0.02, 0, 0, 0, 0, 0.02]))
    assert tr.info["settle_seconds"] == 0.5 and not tr.info["settle_capped"]


def test_settle_cap_is_flagged():
    s = load_scenario("source_rope")
    s.settle_speed_threshold, s.settle_time, s.settle_time_max = 1e-7, 0.1, 0.2
    e = RopeEnvironment(s)
    tr = e.step(e.gripper_positions + np.array([0.05, 0, 0, 0, 0.05, 0]))
    assert tr.info["settle_capped"] and tr.info["settle_seconds"] == pytest.approx(0.2)
