"""Compiled (numba) occupancy look-ups for the planner's obstacle test: no Drake inside.

:func:`any_occupied_near` answers, for many points at once, "is any of the points offset by
each of ``offsets`` in an occupied voxel?": the rope's planning problem tests every gripper
path sample and six offsets at the gripper radius (``rope.env.RopeEnv.planning_problem``).
It repeats :meth:`focus_drake.voxels.grid.VoxelGrid.value_at`'s arithmetic per point and offset
(the float64 sum ``point + offset``, then ``floor((p - origin) / resolution)``), so it gives
the same answer as the numpy reference; it stops at the first occupied offset of a point and
never builds the (M x offsets x 3) arrays. Compiled on first use, cached on disk.
"""

from __future__ import annotations


import numpy as np

from focus_drake.numba_compile import compiled, kernel_array


@compiled(__name__)
def _any_occupied_near(points, offsets, origin, resolution, occupancy):
    m, k = points.shape[0], offsets.shape[0]
    nx, ny, nz = occupancy.shape
    out = np.zeros(m, dtype=np.bool_)
    for i in range(m):
        for j in range(k):
            x = ((points[i, 0] + offsets[j, 0]) - origin[0]) / resolution
            y = ((points[i, 1] + offsets[j, 1]) - origin[1]) / resolution
            z = ((points[i, 2] + offsets[j, 2]) - origin[2]) / resolution
            # Inside the grid iff 0 <= floor(v) < n, i.e. 0 <= v < n (False for NaN): tested
            # on the floats, so the int conversion below is of a value in range (truncation
            # equals floor for v >= 0).
            if not (0.0 <= x < nx and 0.0 <= y < ny and 0.0 <= z < nz):
                continue
            if occupancy[np.int64(x), np.int64(y), np.int64(z)]:
                out[i] = True
                break
    return out


def any_occupied_near(grid, points, offsets) -> np.ndarray:
    """Bool (M,): some ``points[i] + offsets[j]`` lies in an occupied voxel of ``grid``
    (a :class:`focus_drake.voxels.grid.VoxelGrid`; outside the grid counts as free)."""
    points = kernel_array(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    offsets = kernel_array(np.asarray(offsets, dtype=np.float64).reshape(-1, 3))
    occupancy = kernel_array(grid.occupancy, dtype=None)
    return _any_occupied_near(points, offsets, kernel_array(grid.origin),
                              float(grid.resolution), occupancy)


def warm_compiled() -> None:
    """Compile (or load from the cache) the kernel by a tiny call of :func:`any_occupied_near`
    (see :func:`focus_drake.numba_compile.warm_kernels`)."""
    from focus_drake.voxels.grid import VoxelGrid

    any_occupied_near(VoxelGrid(np.zeros(3), 0.1, np.zeros((2, 2, 2), dtype=bool)),
                      np.zeros((1, 3)), np.zeros((1, 3)))
