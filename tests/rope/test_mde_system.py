"""The MDE's Drake system gives what a direct call of the estimator gives."""

import numpy as np
import pytest
import torch
from mde_problems import ROPE, box_scene, obstacle_problem

from focus_drake.learning.mde.estimator import ModelDeviationEstimator

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def scene():
    return box_scene()


def test_system_output_equals_direct_call(scene):
    from pydrake.systems.framework import DiagramBuilder

    from focus_drake.systems.mde_system import ModelDeviationEstimatorSystem

    rng = np.random.default_rng(5)
    data = obstacle_problem(rng, 8)
    mde = ModelDeviationEstimator(ROPE, scene=scene, seed=1)
    mde.fit_normalisation(data)
    calls = []
    direct = mde.predict_error(data.states, data.actions, data.predicted_next)
    system = ModelDeviationEstimatorSystem(mde)
    original = mde.predict_error

    def counted(*args):
        calls.append(1)
        return original(*args)

    mde.predict_error = counted
    names = [system.get_input_port(i).get_name() for i in range(system.num_input_ports())]
    assert names == ["rope_state", "gripper_positions", "action", "predicted_rope_state",
                     "predicted_gripper_positions"]
    builder = DiagramBuilder()
    builder.AddSystem(system)
    context = system.CreateDefaultContext()
    out = system.GetOutputPort("predicted_error")
    for i in (0, 3):
        s, a, p = data.states[i], data.actions[i], data.predicted_next[i]
        system.GetInputPort("rope_state").FixValue(context, s[:75])
        system.GetInputPort("gripper_positions").FixValue(context, s[75:])
        system.GetInputPort("action").FixValue(context, a)
        system.GetInputPort("predicted_rope_state").FixValue(context, p[:75])
        system.GetInputPort("predicted_gripper_positions").FixValue(context, p[75:])
        n_before = len(calls)
        value = out.Eval(context)
        assert value.shape == (1,) and value[0] == pytest.approx(direct[i], rel=1e-6)
        out.Eval(context)
        assert len(calls) == n_before + 1  # the cache runs the network once per input change
    batch = system.predict_batch(data.states, data.actions, data.predicted_next)
    assert np.allclose(batch, direct)


def test_previous_error_port_of_an_open_loop_mde(scene):
    """An MDE with the previous-error input gets a ``previous_error`` port; unconnected it
    means 0 (an observed start state)."""
    from focus_drake.learning.mde.config import MDEConfig
    from focus_drake.systems.mde_system import ModelDeviationEstimatorSystem

    data = obstacle_problem(np.random.default_rng(6), 8)
    mde = ModelDeviationEstimator(ROPE, MDEConfig(previous_error_input=True), scene=scene, seed=2)
    mde.fit_normalisation(data)
    system = ModelDeviationEstimatorSystem(mde)
    context = system.CreateDefaultContext()
    s, a, p = data.states[0], data.actions[0], data.predicted_next[0]
    for name, value in (("rope_state", s[:75]), ("gripper_positions", s[75:]), ("action", a),
                        ("predicted_rope_state", p[:75]), ("predicted_gripper_positions", p[75:])):
        system.GetInputPort(name).FixValue(context, value)
    out = system.GetOutputPort("predicted_error")
    at_zero = out.Eval(context)[0]
    np.testing.assert_allclose(at_zero, mde.predict_error(s[None], a[None], p[None], [0.0])[0], rtol=1e-6)
    system.GetInputPort("previous_error").FixValue(context, [0.05])
    np.testing.assert_allclose(out.Eval(context)[0],
                               mde.predict_error(s[None], a[None], p[None], [0.05])[0], rtol=1e-6)
