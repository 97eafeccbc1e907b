"""Compiled (numba) occupancy look-ups for the planner's obstacle test: no Drake inside.

:func:`any_occupied_near` answers, for many points at once, "is any of the points offset by
each of ``offsets`` in an occupied voxel?": the rope's planning problem tests every gripper
path sample and six offsets at the gripper radius (``rope.env.RopeEnv.planning_problem``).
It repeats :meth:`focus_drake.voxels.VoxelGrid.value_at`'s arithmetic per point and offset
(the float64 sum ``point + offset``, then ``floor((p - origin) / resolution)``), so it gives
the same answer as the numpy reference; it stops at the first occupied offset of a point and
never builds the (M x offsets x 3) arrays. Compiled on first use, cached on disk.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def _any_occupied_near(points, offsets, origin, resolution, occupancy):
    m, k = points.shape[0], offsets.shape[0]
    nx, ny, nz = occupancy.shape
    out = np.zeros(m, dtype=np.bool_)
    inv = resolution
    for i in range(m):
        for j in range(k):
            fx = math.floor(((points[i, 0] + offsets[j, 0]) - origin[0]) / inv)
            fy = math.floor(((points[i, 1] + offsets[j, 1]) - origin[1]) / inv)
            fz = math.floor(((points[i, 2] + offsets[j, 2]) - origin[2]) / inv)
            # not (f >= 0) is also True for NaN: outside, as numpy's mask makes it
            if not (fx >= 0.0 and fy >= 0.0 and fz >= 0.0):
                continue
            if fx >= nx or fy >= ny or fz >= nz:
                continue
            if occupancy[np.int64(fx), np.int64(fy), np.int64(fz)]:
                out[i] = True
                break
    return out


def any_occupied_near(grid, points, offsets) -> np.ndarray:
    """Bool (M,): some ``points[i] + offsets[j]`` lies in an occupied voxel of ``grid``
    (a :class:`focus_drake.voxels.VoxelGrid`; outside the grid counts as free)."""
    points = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    offsets = np.ascontiguousarray(np.asarray(offsets, dtype=np.float64).reshape(-1, 3))
    occupancy = np.ascontiguousarray(grid.occupancy)
    return _any_occupied_near(points, offsets, np.asarray(grid.origin, dtype=np.float64),
                              float(grid.resolution), occupancy)
