"""bf16 inference (focus_drake.learning.precision): close to fp32, fp32 unchanged, used only
where the CPU has native bf16 (how a run records it: tests/runs/test_inference_precision.py)."""

import numpy as np
import pytest
import torch

from focus_drake.domains.base import get_domain
from focus_drake.learning import precision
from focus_drake.learning.dynamics import DynamicsModel
from focus_drake.learning.mde.estimator import ModelDeviationEstimator

from mde_problems import ROPE, box_scene, obstacle_problem, random_actions, random_ropes

torch.set_num_threads(1)


def fitted_model(seed=0):
    rng = np.random.default_rng(seed)
    domain = get_domain("rope")
    states = random_ropes(rng, 256)
    actions = random_actions(rng, states)
    next_states = states + 0.01 * rng.standard_normal(states.shape)
    torch.manual_seed(seed)
    model = DynamicsModel(domain).fit_normalizers(states, actions, next_states)
    return model, states, actions


def test_bf16_dynamics_is_close_to_fp32_and_fp32_is_unchanged():
    model, states, actions = fitted_model()
    assert model.inference_precision == "fp32"
    with torch.no_grad():
        reference = model(torch.from_numpy(states.astype(np.float32)),
                          torch.from_numpy(actions.astype(np.float32))).numpy()
    fp32 = model.predict(states, actions)
    assert np.array_equal(fp32, reference.astype(np.float64))  # the fp32 path as before
    model.inference_precision = "bf16"
    bf16 = model.predict(states, actions)
    gap = model.domain.distance(bf16, fp32)
    assert gap.max() > 0  # the layers did run in bf16
    # bf16 keeps about 3 significant digits of the normalised delta: far below gamma (~0.05 m).
    assert gap.max() < 2e-3, gap.max()
    # Training is untouched: forward stays fp32 and differentiable.
    out = model(torch.from_numpy(states[:4].astype(np.float32)),
                torch.from_numpy(actions[:4].astype(np.float32)))
    assert out.dtype == torch.float32 and out.requires_grad


def test_bf16_copies_follow_the_weights():
    model, states, actions = fitted_model(1)
    model.inference_precision = "bf16"
    before = model.predict(states[:8], actions[:8])
    with torch.no_grad():
        model.net[-1].bias.add_(0.5)  # an in-place update, as an optimiser makes
    after = model.predict(states[:8], actions[:8])
    model.inference_precision = "fp32"
    assert not np.allclose(before, after)
    assert np.abs(after - model.predict(states[:8], actions[:8])).max() < 0.05


def test_unknown_precision_is_refused_with_its_name():
    model, states, actions = fitted_model()
    model.inference_precision = "fp16"
    with pytest.raises(ValueError, match="DynamicsModel.inference_precision.*fp32, bf16"):
        model.predict(states, actions)


@pytest.mark.parametrize("sparse", [True, False])
def test_bf16_mde_is_close_to_fp32(sparse):
    rng = np.random.default_rng(6)
    data = obstacle_problem(rng, 200)
    mde = ModelDeviationEstimator(ROPE, scene=box_scene(), seed=2)
    mde.fit_normalisation(data)
    mde.sparse_inference = sparse
    fp32 = mde.predict_error(data.states, data.actions, data.predicted_next)
    mde.inference_precision = "bf16"
    bf16 = mde.predict_error(data.states, data.actions, data.predicted_next)
    assert bf16.dtype == np.float64 and np.all(bf16 >= 0)
    assert 0 < np.abs(bf16 - fp32).max() < 0.02 * float(mde.net.label_scale) + 1e-3
    mde.inference_precision = "fp32"
    assert np.array_equal(mde.predict_error(data.states, data.actions, data.predicted_next), fp32)


def test_bf16_is_used_only_with_native_bf16():
    assert precision.resolve_precision("fp32", native=True) == "fp32"
    assert precision.resolve_precision("bf16", native=True) == "bf16"
    with pytest.warns(RuntimeWarning, match="no native bf16"):
        assert precision.resolve_precision("bf16", native=False) == "fp32"
    with pytest.raises(ValueError, match="unknown precision 'int8'"):
        precision.resolve_precision("int8")


def test_cpu_flags_are_read_from_cpuinfo():
    flags = precision.cpu_bf16_flags()
    assert set(flags) <= set(precision.NATIVE_BF16_FLAGS)
    assert precision.native_bf16() == bool(flags)
