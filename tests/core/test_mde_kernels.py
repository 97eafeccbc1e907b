"""The MDE's compiled (numba) inference inputs against the numpy reference and the dense crops.

The compiled kernels (focus_drake/learning/mde_kernels.py) must compute what the numpy path of
SparseFirstLayer and mde_features compute (to float32 round-off), and both what the dense crops
of training give: random ropes in and around a box scene, ropes partly outside their crop,
grippers outside it, crops off the scene grid, points on voxel boundaries, and no scene.
"""

import numpy as np
import pytest
import torch
from mde_problems import ROPE, box_scene, obstacle_problem, random_ropes

from focus_drake.domains.base import get_domain
from focus_drake.learning.mde.estimator import ModelDeviationEstimator
from focus_drake.learning.mde.sparse_layer import SparseFirstLayer
from focus_drake.learning.mde.features import compiled_features, mde_features
from focus_drake.voxels.crops import crop_centres, crop_voxel_indices, rope_samples
from focus_drake.voxels.patches import patch_crops

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def scene():
    return box_scene()


def awkward_ropes(rng, n=240):
    """Ropes the crop cuts: stretched (partly outside the 0.8 m crop), one end pulled away,
    grippers off the rope, crops off the scene grid, and coordinates on the voxel lattice."""
    states = random_ropes(rng, n)
    pts = states[:, :75].reshape(n, 25, 3)
    mid = pts.mean(axis=1, keepdims=True)
    q = n // 6
    pts[:q] = mid[:q] + 2.2 * (pts[:q] - mid[:q])                  # 1.3 m long: ends outside
    pts[q:2 * q, -6:] += rng.uniform(-0.8, 0.8, (q, 1, 3))        # one end far away
    states[:, :75] = pts.reshape(n, 75)
    states[2 * q:3 * q, 75:81] += rng.uniform(-0.6, 0.6, (q, 6))  # grippers anywhere
    states[3 * q:4 * q] += np.array([1.2, -0.9, 0.0] * 27)        # partly or wholly off the grid
    states[4 * q:5 * q] = np.round(states[4 * q:5 * q] / 0.025) * 0.025  # on voxel boundaries
    states[5 * q:] = random_ropes(rng, n - 5 * q)
    states[5 * q:, 75:78] = states[5 * q:, :3]                     # ordinary ropes
    states[5 * q:, 78:81] = states[5 * q:, 72:75]
    return states


def estimator(scene, seed=2):
    mde = ModelDeviationEstimator(ROPE, scene=scene, seed=seed)
    with torch.no_grad():  # non-zero biases so that every term shows
        for layer in mde.net.cnn.levels:
            layer.bias.normal_(0.0, 0.3)
    return mde


def round_off(reference):
    return 1e-6 * max(1.0, float(np.abs(reference).max()))


@pytest.mark.parametrize("with_scene", [True, False])
def test_compiled_first_layer_equals_the_numpy_path_and_the_dense_crops(scene, with_scene):
    rng = np.random.default_rng(11)
    states = awkward_ropes(rng)
    mde = estimator(scene if with_scene else None)
    layer = SparseFirstLayer(mde.net.cnn, mde.crop_spec, mde.scene)
    compiled = layer(states, backend="numba").numpy()
    reference = layer(states, backend="numpy").numpy()
    assert compiled.shape == reference.shape == (len(states), 64, 32)
    assert np.abs(compiled - reference).max() <= round_off(reference)
    # The reference of both: encoder.levels[0] over the dense crops of training.
    enc = mde.net.cnn
    crops = torch.from_numpy(patch_crops(states, mde.crop_spec, mde.scene, enc.layout))
    with torch.no_grad():
        dense = enc.levels[0](crops.reshape(len(states), -1, enc.factors[0] ** 3 * 4)).numpy()
    assert np.allclose(compiled, dense, rtol=1e-5, atol=1e-5)
    # The cases the test means to cover do occur: ropes partly outside their crop, grippers
    # outside it, crops that see the obstacle and crops that see nothing of it.
    spec = mde.crop_spec
    _, inside = crop_voxel_indices(rope_samples(states, spec), crop_centres(states, spec), spec)
    share = inside.mean(axis=1)
    assert (share < 0.9).sum() > 20 and (share == 1.0).sum() > 20
    grippers_in = crops[..., 2:].sum(dim=(1, 2)).numpy()
    assert (grippers_in < 2).sum() > 10 and (grippers_in == 2).sum() > 10
    env_in = crops[..., 0].sum(dim=1).numpy()
    if with_scene:
        assert (env_in > 0).sum() > 20 and (env_in == 0).sum() > 20
    else:
        assert not env_in.any()


@pytest.mark.parametrize("with_scene", [True, False])
def test_predict_error_is_the_same_with_either_backend(scene, with_scene):
    rng = np.random.default_rng(12)
    data = obstacle_problem(rng, 300)
    data.states[:] = awkward_ropes(rng, 300)
    mde = estimator(scene if with_scene else None)
    mde.fit_normalisation(data)
    mde.inference_batch_size = 128  # several chunks, the last one short
    assert mde.inference_backend == "numba"
    compiled = mde.predict_error(data.states, data.actions, data.predicted_next)
    mde.inference_backend = "numpy"
    reference = mde.predict_error(data.states, data.actions, data.predicted_next)
    assert np.ptp(reference) > 1e-4
    assert np.all(np.abs(compiled - reference) <= 1e-6 * np.abs(reference))
    mde.inference_backend = "fortran"
    with pytest.raises(ValueError) as error:
        mde.predict_error(data.states, data.actions, data.predicted_next)
    assert str(error.value) == ("ModelDeviationEstimator.inference_backend: 'fortran' is not "
                                "one of numba, numpy")
    layer = SparseFirstLayer(mde.net.cnn, mde.crop_spec, mde.scene)
    with pytest.raises(ValueError) as error:
        layer(data.states, backend="fortran")
    assert str(error.value) == "SparseFirstLayer backend: 'fortran' is not one of numba, numpy"


def test_compiled_features_equal_mde_features_for_rope_and_water():
    rng = np.random.default_rng(13)
    for domain in (ROPE, get_domain("water")):
        n, s, a = 97, domain.state_dim, domain.action_dim
        states = rng.normal(size=(n, s))
        actions = rng.normal(size=(n, a))
        predicted = states + rng.normal(0, 0.05, (n, s))
        reference = mde_features(domain, states, actions, predicted).astype(np.float32)
        compiled = compiled_features(domain, states, actions, predicted)
        assert compiled.dtype == np.float32 and compiled.shape == reference.shape
        assert np.abs(compiled - reference).max() <= round_off(reference)
        # Strided inputs (a column slice) give the same.
        wide = np.concatenate([states, states], axis=1)[:, :s]
        assert np.array_equal(compiled_features(domain, wide, actions, predicted), compiled)


def test_a_domain_with_its_own_centring_keeps_the_numpy_features(scene):
    # The compiled features reproduce the base Domain's centred_state; a domain that
    # overrides it must not get them.
    from dataclasses import fields

    from focus_drake.domains.base import Domain
    from focus_drake.learning.mde.features import _base_features

    class Shifted(Domain):
        def centred_state(self, states):
            return super().centred_state(states) + 1.0

    shifted = Shifted(**{f.name: getattr(ROPE, f.name) for f in fields(Domain)})
    assert _base_features(ROPE) and not _base_features(shifted)
    rng = np.random.default_rng(14)
    data = obstacle_problem(rng, 64)
    mde = ModelDeviationEstimator(shifted, scene=scene, seed=3)
    mde.fit_normalisation(data)
    compiled = mde.predict_error(data.states, data.actions, data.predicted_next)
    mde.inference_backend = "numpy"
    assert np.allclose(compiled, mde.predict_error(data.states, data.actions,
                                                   data.predicted_next), rtol=1e-6, atol=0)
