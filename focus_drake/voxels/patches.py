"""Crops in patch order for the MDE's patch-hierarchical encoder (:class:`PatchLayout`), built for
a batch of states fully vectorised (separable index gathers for the environment, one scatter for
the rope and grippers; no Python loop over the batch), and :func:`local_crops`, the dense crops."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from focus_drake.voxels.crops import (
    CROP_CHANNELS,
    _rope_samples,
    crop_base_index,
    crop_centres,
    crop_voxel_indices,
    environment_grid,
)


@dataclass(frozen=True)
class PatchLayout:
    """Voxel order of a crop for a patch-hierarchical encoder.

    ``factors`` (coarse to fine, e.g. (2, 4)) split each crop axis of ``size`` voxels into
    digits ``[size / prod(factors), factors...]``. Voxels are ordered with the coarsest cell
    first and each finest ``f^3`` patch contiguous, so that a non-overlapping Conv3d with
    kernel = stride = f becomes a reshape plus one matrix product (no permutes, no im2col).
    ``factors = ()`` is plain row-major (i, j, k) order.
    """

    size: int
    factors: tuple = ()

    def __post_init__(self):
        object.__setattr__(self, "factors", tuple(int(f) for f in self.factors))
        if self.size % int(np.prod(self.factors, dtype=int)):
            raise ValueError(f"crop size {self.size} is not divisible by the patch factors "
                             f"{self.factors} (product {int(np.prod(self.factors))})")

    @property
    def digits(self) -> tuple:
        return (self.size // int(np.prod(self.factors, dtype=int)),) + self.factors

    def axis_shape(self, batch: int, axis: int) -> tuple:
        """Shape to which a (batch, size) per-axis index array is reshaped so that the three
        axes broadcast to the layout (batch, *(digit_x, digit_y, digit_z) per level)."""
        shape = [batch]
        for digit in self.digits:
            block = [1, 1, 1]
            block[axis] = digit
            shape += block
        return tuple(shape)

    def flat_tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-axis tables (size,) whose sum at (i, j, k) is the voxel's position in the order."""
        tables = []
        for axis in range(3):
            digits = np.arange(self.size).reshape(self.digits)  # i -> its digits
            pos = np.arange(self.size ** 3).reshape(
                [d for digit in self.digits for d in (digit,) * 3])
            # Position of voxel (i, 0, 0) etc.: read the order array at the digits of i along
            # this axis and at 0 along the others.
            index = [0] * (3 * len(self.digits))
            table = np.empty(self.size, dtype=np.int64)
            for i in range(self.size):
                ds = np.argwhere(digits == i)[0]
                for level, d in enumerate(ds):
                    index[3 * level + axis] = d
                table[i] = pos[tuple(index)]
            tables.append(table)
        return tables[0], tables[1], tables[2]


def patch_crops(states: np.ndarray, spec: CropSpec, scene: VoxelGrid | None,
                layout: PatchLayout | None = None, centres: np.ndarray | None = None
                ) -> np.ndarray:
    """Batched crops, channels last, voxels in ``layout`` order: (B, n^3, 4) float32.

    ``states``: (B, S) rope states (rope points, then the grippers at ``spec.left_gripper`` /
    ``spec.right_gripper``). Voxel (i, j, k) of a crop has its centre at
    ``centre + ((i, j, k) - (n - 1) / 2) * resolution``, the centre being the rope centroid.
    Channels (``CROP_CHANNELS``): the occupied fraction of each crop voxel (from
    :func:`environment_grid`: the cell holding the voxel centre; empty outside the scene grid
    or when ``scene`` is None); the rope polyline (``samples_per_segment`` points per segment);
    the left and the right gripper (one voxel each).
    """
    states = np.asarray(states, dtype=float)
    if states.ndim != 2:
        raise ValueError(f"crops: states must be (B, S), got {states.shape}")
    b, n = states.shape[0], spec.size
    layout = layout or PatchLayout(n)
    if layout.size != n:
        raise ValueError(f"crops: layout size {layout.size} differs from CropSpec.size {n}")
    if centres is None:
        centres = crop_centres(states, spec)
    out = np.zeros((b, n ** 3, len(CROP_CHANNELS)), dtype=np.float32)
    if b == 0:
        return out
    if scene is not None:
        out[:, :, 0] = environment_patches(states, spec, scene, layout, centres)
    for channel, (bi, flat) in enumerate(occupied_voxels(states, spec, layout, centres), start=1):
        out[bi, flat, channel] = 1.0
    return out


def environment_patches(states: np.ndarray, spec: CropSpec, scene: VoxelGrid,
                        layout: PatchLayout, centres: np.ndarray) -> np.ndarray:
    """The environment channel of :func:`patch_crops` alone: (B, n^3) float32 in ``layout``
    order.

    Each crop is a strided block of the environment grid (voxel v samples cell base + q v):
    one slice per crop of a copy of the grid padded by n q empty cells (so that a crop reaching
    past the scene reads zeros, as the clipped gather onto the empty ring does), scattered into
    the layout order. About 30x faster than the separable fancy-index gather at 32^3."""
    b, n = states.shape[0], spec.size
    env = environment_grid(scene, spec)
    base = crop_base_index(centres, spec, env)
    q = int(env.oversample)
    big, pad = _padded_for_slices(env, n * q)
    span = (n - 1) * q + 1
    # +1: the padded grid's empty ring; a crop wholly outside reads only the zero padding.
    start = np.clip(base + 1 + pad, 0, np.asarray(big.shape) - span)
    order = _layout_positions(layout)
    out = np.empty((b, n ** 3), dtype=np.float32)
    for i in range(b):
        x, y, z = start[i]
        out[i, order] = big[x:x + span:q, y:y + span:q, z:z + span:q].reshape(-1)
    return out


_SLICE_GRIDS: dict = {}


def _padded_for_slices(env: EnvironmentGrid, pad: int):
    """``env.padded`` padded by ``pad`` more empty cells per side (float32; the last two kept
    per process, keyed by the grid object, which environment_grid memoises)."""
    key = (id(env), int(pad))
    hit = _SLICE_GRIDS.get(key)
    if hit is not None and hit[0] is env:
        return hit[1], pad
    while len(_SLICE_GRIDS) >= 2:
        _SLICE_GRIDS.pop(next(iter(_SLICE_GRIDS)))
    big = np.pad(np.asarray(env.padded, dtype=np.float32), pad)
    _SLICE_GRIDS[key] = (env, big)
    return big, pad


def _layout_positions(layout: PatchLayout) -> np.ndarray:
    """(n^3,) the ``layout`` position of each voxel in row-major (i, j, k) order."""
    tx, ty, tz = flat_tables(layout)
    return (tx[:, None, None] + ty[None, :, None] + tz[None, None, :]).reshape(-1)


def occupied_voxels(states: np.ndarray, spec: CropSpec, layout: PatchLayout,
                    centres: np.ndarray) -> list:
    """The rope's, left gripper's and right gripper's voxels of :func:`patch_crops`: per
    channel (batch index (H,), position in ``layout`` order (H,)), each voxel once."""
    b, n = states.shape[0], spec.size
    tx, ty, tz = flat_tables(layout)
    out = []
    lg, rg = spec.left_gripper, spec.right_gripper
    for points in (_rope_samples(states, spec), states[:, None, lg:lg + 3],
                   states[:, None, rg:rg + 3]):
        ijk, ok = crop_voxel_indices(points, centres, spec)
        bi = np.broadcast_to(np.arange(b)[:, None], ok.shape)[ok]
        v = ijk[ok]
        key = np.unique(bi * n ** 3 + tx[v[:, 0]] + ty[v[:, 1]] + tz[v[:, 2]])
        out.append((key // n ** 3, key % n ** 3))
    return out


_TABLES: dict = {}


def flat_tables(layout: PatchLayout):
    """Memoised :meth:`PatchLayout.flat_tables`."""
    if layout not in _TABLES:
        _TABLES[layout] = layout.flat_tables()
    return _TABLES[layout]


def local_crops(states: np.ndarray, spec: CropSpec, scene: VoxelGrid | None,
                centres: np.ndarray | None = None) -> np.ndarray:
    """Batched crops (B, 4, n, n, n) float32, channels ``CROP_CHANNELS``, voxel (i, j, k) in
    row-major order (see :func:`patch_crops` for the content; this is its plain layout)."""
    flat = patch_crops(states, spec, scene, PatchLayout(spec.size), centres)
    n = spec.size
    return np.ascontiguousarray(flat.reshape(len(flat), n, n, n, -1).transpose(0, 4, 1, 2, 3))
