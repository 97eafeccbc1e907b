"""The target scene: robot + target rope + engine bay + differential-IK controller."""

import numpy as np
import pytest

from focus_drake.rope_env import RopeEnvironment
from focus_drake.rope.scenario import load_scenario


@pytest.fixture(scope="module")
def env():
    return RopeEnvironment(load_scenario("target_rope"))


def test_same_ports_as_the_source_scene(env):
    d = env.diagram
    for name, size in (("rope_state", 75), ("gripper_positions", 6), ("rope_contact", 1), ("robot_state", 32)):
        assert d.GetOutputPort(name).size() == size
    assert d.GetInputPort("action").size() == 6
    assert env.scenario.rope.bending_stiffness > 0 and len(env.tasks()) >= 10


def test_start_in_free_space_and_rope_held_by_the_tools(env):
    state = env.reset()
    pts = state[:75].reshape(25, 3)
    assert np.linalg.norm(pts[0] - state[75:78]) < 0.005 and np.linalg.norm(pts[-1] - state[78:81]) < 0.005
    assert env._contact_port.Eval(env.context)[0] == 0.0
    assert pts[:, 2].min() > 0.25  # above the bay floor


def test_random_actions_without_nan(env):
    env.reset()
    rng = np.random.default_rng(0)
    previous, executed = None, 0
    for _ in range(10):
        action, disp = env.sample_random_action(rng, previous)
        tr = env.step(action)
        previous = disp if tr.feasible else None
        if tr.feasible:
            executed += 1
            assert np.all(np.isfinite(tr.next_state))
            assert tr.info["controller_status"]
    assert executed >= 6


def test_rope_pressed_on_the_engine_is_contact(env):
    env.reset()
    # Tools 0.36 m apart over the engine block at a height where the 0.8 m rope must drape on it.
    tr = env.step(np.array([0.93, 0.18, 0.75, 0.93, -0.18, 0.75]))
    assert tr.feasible and tr.contact


def test_unreachable_action_is_refused(env):
    env.reset()
    tr = env.step(np.array([1.28, 0.18, 0.35, 1.28, -0.18, 0.35]))
    assert not tr.feasible and "unreachable" in tr.reason
