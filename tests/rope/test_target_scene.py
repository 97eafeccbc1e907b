"""The target scene: robot + target rope + engine bay + differential-IK controller."""

import numpy as np
import pytest

from focus_drake.rope.env import RopeEnvironment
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


def test_compiled_mde_inputs_equal_the_numpy_path_on_the_engine_bay_grid(env):
    # The MDE's compiled first layer against its numpy reference and the dense crops, on the
    # grid the planner uses (the engine bay at 2.5 cm), ropes all over the workspace.
    import torch

    from focus_drake.learning.mde.estimator import ModelDeviationEstimator
    from focus_drake.learning.mde.sparse_layer import SparseFirstLayer
    from focus_drake.voxels.patches import patch_crops

    torch.set_num_threads(1)
    grid = env.scene_voxels()
    rng = np.random.default_rng(3)
    lo, hi = np.asarray(env.scenario.workspace.lower), np.asarray(env.scenario.workspace.upper)
    n = 160
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    centres = rng.uniform(lo - 0.2, hi + 0.2, (n, 3))  # some crops leave the grid
    t = np.linspace(-0.4, 0.4, 25) * rng.uniform(0.5, 2.0, (n, 1))  # some ropes leave the crop
    pts = centres[:, None] + t[:, :, None] * dirs[:, None] + rng.normal(0, 0.01, (n, 25, 3))
    states = np.concatenate([pts.reshape(n, 75), pts[:, 0], pts[:, -1]], axis=1)
    states[0] = env.reset()
    mde = ModelDeviationEstimator(env.domain, scene=grid)
    with torch.no_grad():
        mde.net.cnn.levels[0].bias.normal_(0.0, 0.3)
    layer = SparseFirstLayer(mde.net.cnn, mde.crop_spec, grid)
    compiled = layer(states, backend="numba").numpy()
    reference = layer(states, backend="numpy").numpy()
    assert np.abs(compiled - reference).max() <= 1e-6 * max(1.0, np.abs(reference).max())
    enc = mde.net.cnn
    crops = patch_crops(states, mde.crop_spec, grid, enc.layout)
    with torch.no_grad():
        dense = enc.levels[0](torch.from_numpy(crops).reshape(n, -1, 256)).numpy()
    assert np.allclose(compiled, dense, rtol=1e-5, atol=1e-5)
    seen = crops[..., 0].sum(axis=1)
    assert (seen > 1.0).sum() > 20 and (seen == 0).sum() > 5  # the engine bay shows in crops
    actions = states[:, 75:81] + rng.uniform(-0.1, 0.1, (n, 6))
    predicted = states + rng.normal(0, 0.01, states.shape)
    fast = mde.predict_error(states, actions, predicted)
    mde.inference_backend = "numpy"
    slow = mde.predict_error(states, actions, predicted)
    assert np.ptp(slow) > 0 and np.all(np.abs(fast - slow) <= 1e-6 * np.abs(slow))
