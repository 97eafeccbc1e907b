"""LearnedDynamicsSystem: its outputs equal a direct model call, one forward pass per context."""

from __future__ import annotations

import numpy as np
import torch

from focus_drake.domains.base import get_domain
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
from focus_drake.systems.learned_dynamics import LearnedDynamicsSystem


def _model():
    torch.manual_seed(0)
    model = DynamicsModel(get_domain("rope"), DynamicsConfig(hidden=(32, 32)))
    rng = np.random.default_rng(0)
    s = rng.normal(size=(50, 81))
    a = s[:, 75:] + rng.normal(0, 0.05, size=(50, 6))
    model.fit_normalizers(s, a, s + rng.normal(0, 0.01, size=s.shape))
    return model


def test_outputs_equal_direct_model_call_and_forward_runs_once():
    model = _model()
    system = LearnedDynamicsSystem(model)
    assert [system.get_input_port(i).get_name() for i in range(3)] == ["rope_state", "gripper_positions", "action"]
    assert [system.get_output_port(i).get_name() for i in range(2)] == [
        "predicted_rope_state", "predicted_gripper_positions"]
    context = system.CreateDefaultContext()
    rng = np.random.default_rng(1)
    state = rng.normal(size=81)
    action = state[75:] + 0.05
    system.GetInputPort("rope_state").FixValue(context, state[:75])
    system.GetInputPort("gripper_positions").FixValue(context, state[75:])
    system.GetInputPort("action").FixValue(context, action)

    rope = system.GetOutputPort("predicted_rope_state").Eval(context)
    grippers = system.GetOutputPort("predicted_gripper_positions").Eval(context)
    system.GetOutputPort("predicted_rope_state").Eval(context)
    assert system.forward_count == 1
    expected = model.predict(state[None], action[None])[0]
    np.testing.assert_allclose(np.concatenate([rope, grippers]), expected, rtol=0, atol=1e-12)

    # a new input invalidates the cache: one more forward pass, new values
    system.GetInputPort("action").FixValue(context, action + 0.02)
    rope2 = system.GetOutputPort("predicted_rope_state").Eval(context)
    system.GetOutputPort("predicted_gripper_positions").Eval(context)
    assert system.forward_count == 2
    assert not np.allclose(rope2, rope)
    np.testing.assert_allclose(rope2, model.predict(state, action + 0.02)[:75], atol=1e-12)


def test_predict_batch_passthrough():
    model = _model()
    system = LearnedDynamicsSystem(model)
    rng = np.random.default_rng(2)
    s = rng.normal(size=(7, 81))
    a = rng.normal(size=(7, 6))
    np.testing.assert_array_equal(system.predict_batch(s, a), model.predict(s, a))
