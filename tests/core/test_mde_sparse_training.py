"""Training's first layer without dense crops (learning.mde.training_first_layer) and the
sliced environment gather (voxels.environment_patches) equal their dense references."""

import numpy as np
import pytest
import torch

from focus_drake.learning.mde.config import MDEConfig, patch_levels_for
from focus_drake.learning.mde.estimator import ModelDeviationEstimator
from focus_drake.learning.mde.training import training_first_layer
from focus_drake.voxels.crops import CropSpec, crop_base_index, crop_centres, environment_grid
from focus_drake.voxels.patches import PatchLayout, environment_patches
from mde_problems import ROPE, box_scene, obstacle_problem, random_ropes


@pytest.mark.parametrize("size,resolution,oversample,factors", [
    (16, 0.05, 2, (4, 4)), (32, 0.025, 1, (2, 8)), (12, 0.03, 3, ()), (16, 0.05, 1, (2, 2, 4))])
def test_environment_patches_equal_the_clipped_gather(size, resolution, oversample, factors):
    scene = box_scene()
    rng = np.random.default_rng(0)
    # near the box, and far outside the scene grid (reads the empty ring)
    states = np.concatenate([random_ropes(rng, 24), random_ropes(rng, 8, spread=3.0)])
    spec = CropSpec.for_state_dim(81, size=size, resolution=resolution, env_oversample=oversample)
    layout = PatchLayout(size, factors)
    centres = crop_centres(states, spec)
    env = environment_grid(scene, spec)
    base = crop_base_index(centres, spec, env)
    steps = np.arange(size) * env.oversample
    idx = [np.clip(base[:, d:d + 1] + steps + 1, 0, env.grid.shape[d] + 1).reshape(
        layout.axis_shape(len(states), d)) for d in range(3)]
    reference = env.padded[idx[0], idx[1], idx[2]].reshape(len(states), -1).astype(np.float32)
    out = environment_patches(states, spec, scene, layout, centres)
    assert (reference > 0).sum() > 50  # the test sees obstacles
    np.testing.assert_array_equal(out, reference)


@pytest.mark.parametrize("size,resolution", [(16, 0.05), (32, 0.025)])
def test_training_first_layer_equals_the_dense_layer_and_its_gradient(size, resolution):
    data = obstacle_problem(np.random.default_rng(1), 16)
    spec = CropSpec.for_state_dim(81, size=size, resolution=resolution,
                                  env_oversample=CropSpec.oversample_for(resolution))
    mde = ModelDeviationEstimator(ROPE, MDEConfig(patch_levels=patch_levels_for(size)), spec,
                                  scene=box_scene(), seed=3)
    layer, f = mde.net.cnn.levels[0], mde.net.cnn.factors[0]
    sparse = training_first_layer(mde, data.states)
    crops = torch.from_numpy(mde.crops(data.states))
    dense = layer(crops.reshape(len(data), -1, f ** 3 * crops.shape[-1]))
    torch.testing.assert_close(sparse, dense, rtol=1e-5, atol=1e-5)
    g_sparse = torch.autograd.grad((sparse ** 2).sum(), (layer.weight, layer.bias))
    g_dense = torch.autograd.grad((dense ** 2).sum(), (layer.weight, layer.bias))
    for a, b in zip(g_sparse, g_dense):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)
