"""The compiled obstacle look-up equals VoxelGrid.occupied_at over the offset points."""

import numpy as np
import pytest

from focus_drake.voxel_kernels import any_occupied_near
from focus_drake.voxels.grid import VoxelGrid

OFFSETS = np.vstack([np.zeros(3), 0.02 * np.vstack([np.eye(3), -np.eye(3)])])


def reference(grid, points, offsets):
    pts = np.asarray(points, float).reshape(-1, 1, 3) + offsets[None]
    with np.errstate(invalid="ignore"):
        return grid.occupied_at(pts.reshape(-1, 3)).reshape(-1, len(offsets)).any(axis=1)


@pytest.mark.parametrize("fraction", [0.0, 0.01, 0.3])
def test_equals_the_numpy_lookup(fraction):
    rng = np.random.default_rng(int(fraction * 100))
    occupancy = rng.random((40, 30, 20)) < fraction
    grid = VoxelGrid(np.array([-0.2, -0.15, 0.05]), 0.01, occupancy, "test")
    points = rng.uniform(-0.3, 0.35, (5000, 3))
    # exactly on voxel faces, the grid's lower and upper corners, NaN, +-inf, huge values
    faces = grid.origin + rng.integers(-2, 42, (500, 3)) * grid.resolution
    special = np.array([grid.origin, grid.upper, [np.nan, 0, 0.1], [np.inf, 0, 0.1],
                        [-np.inf, 0, 0.1], [1e30, 0, 0.1], [-1e30, 0, 0.1]])
    points = np.vstack([points, faces, special])
    got = any_occupied_near(grid, points, OFFSETS)
    assert got.dtype == bool and got.shape == (len(points),)
    np.testing.assert_array_equal(got, reference(grid, points, OFFSETS))
    if fraction > 0:
        assert 0 < got.mean() < 1
    else:
        assert not got.any()


def test_single_offset_is_occupied_at():
    occupancy = np.zeros((4, 4, 4), dtype=bool)
    occupancy[1, 2, 3] = True
    grid = VoxelGrid(np.zeros(3), 0.125, occupancy, "one")  # exact in binary
    points = np.array([[0.1875, 0.3125, 0.4375], [0.1875, 0.3125, 0.3125],
                       [0.125, 0.25, 0.375], [0.12499, 0.25, 0.375]])
    np.testing.assert_array_equal(any_occupied_near(grid, points, np.zeros((1, 3))),
                                  [True, False, True, False])
