"""Compiled (numba) kernels of the MDE's inference inputs: no Drake, no Python objects inside.

Two kernels, each one pass over the batch with no temporary arrays per edge:

* :func:`first_layer_preactivation`: the first patch convolution's pre-activation of
  :class:`focus_drake.learning.mde.sparse_layer.SparseFirstLayer` (crop centre, environment-table gather,
  bias, then the rope's and grippers' weight columns added straight into the output);
* :func:`state_features`: :func:`focus_drake.learning.mde.features.mde_features` for a domain that
  uses the base :class:`focus_drake.domains.base.Domain`'s ``centred_state`` and
  ``action_delta`` (rope and water do), cast to float32.

Both reproduce the numpy reference's arithmetic operation for operation (the same float64
expressions in the same order, float32 sums in the same order: the rope's voxels are added
in ascending voxel order, as the reference's mask does), so their outputs are bit-identical
to it on ordinary inputs; the tests hold them to that within float32 round-off. The numpy
path stays the reference (``ModelDeviationEstimator.inference_backend = "numpy"``).

Compiled on first use and cached on disk (``cache=True``: numba's cache next to this file,
or its user-wide cache when that is read-only); a fresh process loads the cache.
"""

from __future__ import annotations

import math

import numpy as np

from focus_drake.numba_compile import compiled

_compiled = compiled(__name__)
_inline = compiled(__name__, inline="always")

# numpy's float -> int64 cast of NaN or of an out-of-range value gives this on x86; the
# kernels return it too rather than leaving the conversion undefined.
_INT64_MIN = np.int64(-9223372036854775808)


@_inline
def _floor_index(x):
    """``np.floor(x).astype(np.int64)`` for one float64."""
    y = np.floor(x)  # a float64 in numba (math.floor would already be an int64)
    if y >= -9.223372036854775808e18 and y < 9.223372036854775808e18:  # False for NaN, inf
        return np.int64(y)
    return _INT64_MIN


@_inline
def _clip(i, lo, hi):
    if i < lo:
        return lo
    if i > hi:
        return hi
    return i


@_inline
def _rope_centre(states, b, num_points, out):
    """:func:`focus_drake.voxels.crops.crop_centres` of edge b into ``out`` (3,): the mean of the
    rope points, summed in point order as numpy's ``mean(axis=1)`` does."""
    for d in range(3):
        s = 0.0
        for p in range(num_points):
            s += states[b, 3 * p + d]
        out[d] = s / num_points


@_inline
def _voxel_flat(px, py, pz, centre, resolution, half_size, n):
    """:func:`focus_drake.voxels.crops.crop_voxel_indices` for one point: the crop voxel's flat
    index (i n + j) n + k, or -1 outside the crop."""
    i = _floor_index((px - centre[0]) / resolution + half_size)
    j = _floor_index((py - centre[1]) / resolution + half_size)
    k = _floor_index((pz - centre[2]) / resolution + half_size)
    if i < 0 or i >= n or j < 0 or j >= n or k < 0 or k >= n:
        return -1
    return (i * n + j) * n + k


@_inline
def _mark(v, hit, voxels, count):
    """Record crop voxel v (flat index, -1: outside) once; ``voxels[:count]`` stays
    ascending, the order in which the reference adds them. Returns the new count."""
    if v < 0 or hit[v]:
        return count
    hit[v] = True
    q = count
    while q > 0 and voxels[q - 1] > v:
        voxels[q] = voxels[q - 1]
        q -= 1
    voxels[q] = v
    return count + 1


@_inline
def _add_column(out, b, v, voxel_cell, voxel_pos, weights, channel):
    """Add the channel's weight column of crop voxel v (flat index) to its cell of edge b."""
    cell = voxel_cell[v]
    pos = voxel_pos[v]
    for ch in range(out.shape[2]):
        out[b, cell, ch] += weights[channel, pos, ch]


@_compiled
def first_layer_preactivation(states, num_points, samples_per_segment, left_gripper,
                              right_gripper, n, resolution, f, tx, ty, tz, voxel_cell,
                              voxel_pos, weights, bias, table, table_shape, env_origin,
                              env_resolution, env_oversample, pad, out):
    """The first patch level's pre-activation, written into ``out`` (B, cells, c1) float32.

    Args:
        states: (B, S) float64 rope states (C order).
        num_points, samples_per_segment, left_gripper, right_gripper, n, resolution: the
            CropSpec's fields (n = size).
        f: the first level's patch factor; tx, ty, tz: (n / f,) int64 per-axis position tables
            of the cells (``flat_tables`` of the cell layout).
        voxel_cell, voxel_pos: (n^3,) int64: for crop voxel (i n + j) n + k, its cell's position
            and its place (a f + c) f + e in the cell's f^3 patch (tables instead of integer
            divisions, which would cost more than the rest of the kernel).
        weights: (4, f^3, c1) float32, the first level's weight per crop channel (the
            environment's, index 0, is not read: the table holds its share).
        bias: (c1,) float32.
        table: (R, c1) float32 environment share per padded environment-grid cell, flattened
            row-major over ``table_shape`` (3,) int64; R = 0: no scene (bias only).
        env_origin (3,) float64, env_resolution, env_oversample, pad: the environment grid's
            origin, cell size, oversampling q and the table's padding (f q cells).
    """
    b_count = states.shape[0]
    cells_per_axis = n // f
    c1 = out.shape[2]
    has_env = table.shape[0] > 0
    half_size = n / 2.0
    lower_offset = n / 2.0 * resolution
    half_q = env_oversample / 2.0
    step = f * env_oversample
    nx, ny, nz = table_shape[0], table_shape[1], table_shape[2]
    m = max(samples_per_segment, 1)
    last = 3 * (num_points - 1)
    hit = np.zeros(n * n * n, dtype=np.bool_)
    voxels = np.empty((num_points - 1) * m + 1, dtype=np.int64)
    centre = np.empty(3)
    base = np.empty(3, dtype=np.int64)
    for b in range(b_count):
        _rope_centre(states, b, num_points, centre)
        # Environment share and bias (the reference: table row, then += bias).
        if has_env:
            for d in range(3):
                base[d] = _floor_index((centre[d] - lower_offset - env_origin[d])
                                       / env_resolution + half_q)
            for cx in range(cells_per_axis):
                ax = _clip(base[0] + cx * step + pad, 0, nx - 1)
                for cy in range(cells_per_axis):
                    ay = _clip(base[1] + cy * step + pad, 0, ny - 1)
                    for cz in range(cells_per_axis):
                        az = _clip(base[2] + cz * step + pad, 0, nz - 1)
                        row = (ax * ny + ay) * nz + az
                        cell = tx[cx] + ty[cy] + tz[cz]
                        for ch in range(c1):
                            out[b, cell, ch] = table[row, ch] + bias[ch]
        else:
            for cell in range(cells_per_axis ** 3):
                for ch in range(c1):
                    out[b, cell, ch] = bias[ch]
        # Rope: the polyline's samples (rope_samples: m per segment, p0 + (k / m) (p1 - p0),
        # then the last point), each occupied voxel counted once.
        count = 0
        for seg in range(num_points - 1):
            i0 = 3 * seg
            x0, y0, z0 = states[b, i0], states[b, i0 + 1], states[b, i0 + 2]
            dx = states[b, i0 + 3] - x0
            dy = states[b, i0 + 4] - y0
            dz = states[b, i0 + 5] - z0
            for k in range(m):
                t = k / m
                v = _voxel_flat(x0 + t * dx, y0 + t * dy, z0 + t * dz, centre, resolution,
                                half_size, n)
                count = _mark(v, hit, voxels, count)
        v = _voxel_flat(states[b, last], states[b, last + 1], states[b, last + 2], centre,
                        resolution, half_size, n)
        count = _mark(v, hit, voxels, count)
        for q in range(count):
            hit[voxels[q]] = False
            _add_column(out, b, voxels[q], voxel_cell, voxel_pos, weights, 1)
        # Grippers: one voxel each.
        v = _voxel_flat(states[b, left_gripper], states[b, left_gripper + 1],
                        states[b, left_gripper + 2], centre, resolution, half_size, n)
        if v >= 0:
            _add_column(out, b, v, voxel_cell, voxel_pos, weights, 2)
        v = _voxel_flat(states[b, right_gripper], states[b, right_gripper + 1],
                        states[b, right_gripper + 2], centre, resolution, half_size, n)
        if v >= 0:
            _add_column(out, b, v, voxel_cell, voxel_pos, weights, 3)


@_compiled
def state_features(states, actions, predicted, ref_start, ref_stop, centred_slices,
                   action_reference, out):
    """:func:`focus_drake.learning.mde.features.mde_features` of the base Domain, into ``out``
    (B, 3 S + A) float32: [centred s, a - s[action_reference], centred s_hat', s_hat' - s].

    ``ref_start, ref_stop``: the domain's ``reference_slice`` (its points' mean is the
    reference point); ``centred_slices`` (K, 2) int64: ``centred_position_slices``, applied in
    order as ``Domain.centred_state`` does; ``action_reference`` (A,) int64.
    """
    b_count, s_dim = states.shape
    a_dim = actions.shape[1]
    ref_points = (ref_stop - ref_start) // 3
    work = np.empty(s_dim)
    ref = np.empty(3)
    for b in range(b_count):
        for which in range(2):
            src = states if which == 0 else predicted
            offset = 0 if which == 0 else s_dim + a_dim
            for d in range(3):
                s = 0.0
                for p in range(ref_points):
                    s += src[b, ref_start + 3 * p + d]
                ref[d] = s / ref_points
            for j in range(s_dim):
                work[j] = src[b, j]
            for k in range(centred_slices.shape[0]):
                for j in range(centred_slices[k, 0], centred_slices[k, 1]):
                    work[j] = work[j] - ref[(j - centred_slices[k, 0]) % 3]
            for j in range(s_dim):
                out[b, offset + j] = work[j]
        for j in range(a_dim):
            out[b, s_dim + j] = actions[b, j] - states[b, action_reference[j]]
        for j in range(s_dim):
            out[b, 2 * s_dim + a_dim + j] = predicted[b, j] - states[b, j]
