"""The first patch convolution at inference without building crops (:class:`SparseFirstLayer`,
its numba and numpy backends) and the per-scene environment table it reads (a small cache)."""

import numpy as np
import torch
from torch import nn

from focus_drake.checks.fields import check_choice
from focus_drake.learning.mde.network import PatchEncoder
from focus_drake.numba_compile import kernel_array
from focus_drake.voxels.crops import (
    CROP_CHANNELS,
    CropSpec,
    crop_base_index,
    crop_centres,
    crop_voxel_indices,
    environment_grid,
    rope_samples,
)
from focus_drake.voxels.patches import PatchLayout, flat_tables
from focus_drake.voxels.grid import VoxelGrid

# Backends of the sparse inference path (ModelDeviationEstimator.inference_backend).
INFERENCE_BACKENDS = ("numba", "numpy")


class SparseFirstLayer:
    """The first patch convolution without building crops (inference only).

    The convolution is linear in its input channels, so its pre-activation is the sum of

    * the environment's share, which depends only on where the crop sits in the scene: a
      table over every cell of the environment grid (one dilated Conv3d of the first-level
      environment weights over the grid, computed once per scene and weights) from which each
      crop gathers (n / f)^3 rows;
    * the rope's and grippers' shares: those channels are sparse (a few dozen voxels), so
      each occupied voxel adds one column of the weights to its cell;
    * the bias.

    Equal (to float round-off) to ``encoder.levels[0]`` applied to :func:`patch_crops`.

    Two backends compute the same numbers: ``"numba"`` (default: one compiled pass per batch,
    :func:`focus_drake.learning.mde_kernels.first_layer_preactivation`) and ``"numpy"`` (the
    reference: vectorised numpy gathers and torch ``index_add_``).
    """

    def __init__(self, encoder: PatchEncoder, spec: CropSpec, scene: VoxelGrid | None):
        layer = encoder.levels[0]
        f = encoder.factors[0]
        self.f, self.spec = f, spec
        self.c1 = layer.out_features
        w = layer.weight.detach().reshape(self.c1, f, f, f, len(CROP_CHANNELS))
        self.weights = [w[..., c].permute(1, 2, 3, 0).contiguous() for c in range(w.shape[-1])]
        self.bias = layer.bias.detach().clone()
        self.cells = spec.size // f
        self.cell_layout = PatchLayout(self.cells, encoder.layout.factors[:-1])
        self.cell_tables = flat_tables(self.cell_layout)
        self.env = None
        if scene is not None:
            self.env = environment_grid(scene, spec)  # memoised by the scene's content
            self.pad = f * self.env.oversample
            self.table, self.table_shape = environment_table(
                self.env, w[..., 0].unsqueeze(1).contiguous(), self.pad)
        # The compiled backend's arguments, as plain arrays.
        self._weights_np = np.ascontiguousarray(np.stack(
            [wc.numpy().reshape(f ** 3, self.c1) for wc in self.weights]), dtype=np.float32)
        n = spec.size
        i, j, k = np.meshgrid(*[np.arange(n)] * 3, indexing="ij")  # flat (i n + j) n + k
        tx, ty, tz = self.cell_tables
        self._voxel_cell = np.ascontiguousarray(
            (tx[i // f] + ty[j // f] + tz[k // f]).reshape(-1), dtype=np.int64)
        self._voxel_pos = np.ascontiguousarray(
            (((i % f) * f + j % f) * f + k % f).reshape(-1), dtype=np.int64)
        self._bias_np = np.ascontiguousarray(self.bias.numpy(), dtype=np.float32)
        self._tables_np = tuple(np.ascontiguousarray(t, dtype=np.int64) for t in self.cell_tables)
        if self.env is not None:
            self._env_np = (np.ascontiguousarray(self.table, dtype=np.float32),
                            np.asarray(self.table_shape, dtype=np.int64),
                            kernel_array(self.env.grid.origin),
                            float(self.env.grid.resolution), int(self.env.oversample),
                            int(self.pad))
        else:
            self._env_np = (np.zeros((0, self.c1), np.float32), np.ones(3, np.int64),
                            np.zeros(3), 1.0, 1, 0)

    def __call__(self, states: np.ndarray, backend: str = "numba") -> torch.Tensor:
        """The pre-activation (B, cells, c1) float32 for rope states (B, S)."""
        check_choice("SparseFirstLayer backend", backend, INFERENCE_BACKENDS)
        return self.compiled(states) if backend == "numba" else self.reference(states)

    def compiled(self, states: np.ndarray) -> torch.Tensor:
        """The numba backend (see :mod:`focus_drake.learning.mde_kernels`)."""
        from focus_drake.learning.mde_kernels import first_layer_preactivation

        states = kernel_array(states)
        spec = self.spec
        needed = max(3 * spec.num_points, spec.left_gripper + 3, spec.right_gripper + 3)
        if states.ndim != 2 or states.shape[1] < needed or spec.num_points < 1:
            raise ValueError(f"SparseFirstLayer: states must be (B, >= {needed}), got "
                             f"{states.shape}")
        out = np.empty((states.shape[0], self.cells ** 3, self.c1), dtype=np.float32)
        table, shape, origin, g, q, pad = self._env_np
        tx, ty, tz = self._tables_np
        first_layer_preactivation(states, int(spec.num_points), int(spec.samples_per_segment),
                                  int(spec.left_gripper), int(spec.right_gripper),
                                  int(spec.size), float(spec.resolution), int(self.f), tx, ty,
                                  tz, self._voxel_cell, self._voxel_pos, self._weights_np,
                                  self._bias_np, table, shape, origin, g, q, pad, out)
        return torch.from_numpy(out)

    def reference(self, states: np.ndarray) -> torch.Tensor:
        """The numpy backend, the reference the compiled one is tested against."""
        spec, f, b = self.spec, self.f, states.shape[0]
        centres = crop_centres(states, spec)
        cells = self.cells ** 3
        if self.env is not None:
            base = crop_base_index(centres, spec, self.env)
            steps = np.arange(self.cells) * (f * self.env.oversample) + self.pad
            axes = [np.clip(base[:, d:d + 1] + steps, 0, self.table_shape[d] - 1).reshape(
                self.cell_layout.axis_shape(b, d)) for d in range(3)]
            _, ny, nz = self.table_shape
            rows = ((axes[0] * ny + axes[1]) * nz + axes[2]).reshape(-1)
            first = torch.from_numpy(self.table[rows]).reshape(b, cells, self.c1)
            first += self.bias
        else:
            first = self.bias.expand(b, cells, self.c1).clone()
        flat = first.view(b * cells, self.c1)
        n = spec.size
        lg, rg = spec.left_gripper, spec.right_gripper
        for channel, points, unique in ((1, rope_samples(states, spec), True),
                                        (2, states[:, None, lg:lg + 3], False),
                                        (3, states[:, None, rg:rg + 3], False)):
            ijk, ok = crop_voxel_indices(points, centres, spec)
            bi = np.broadcast_to(np.arange(b)[:, None], ok.shape)[ok]
            v = ijk[ok]
            if unique:  # occupancy is binary: a voxel hit by several samples counts once
                hit = np.zeros(b * n ** 3, dtype=bool)  # a mask beats np.unique's sort
                hit[(bi * n + v[:, 0]) * n ** 2 + v[:, 1] * n + v[:, 2]] = True
                bi, rest = np.divmod(np.flatnonzero(hit), n ** 3)
                v = np.stack([rest // n ** 2, (rest // n) % n, rest % n], axis=1)
            cell = v // f
            pos = v % f
            tx, ty, tz = self.cell_tables
            target = bi * cells + tx[cell[:, 0]] + ty[cell[:, 1]] + tz[cell[:, 2]]
            cols = self.weights[channel][pos[:, 0], pos[:, 1], pos[:, 2]]
            _index_add_single_thread(flat, torch.from_numpy(target), cols)
        return first


_TABLES: dict = {}
_TABLES_KEPT = 1  # 79 MB each for the target scene


def environment_table(env, kernel: torch.Tensor, pad: int) -> tuple[np.ndarray, tuple]:
    """The environment's share of the first patch convolution at every cell of ``env`` (an
    :class:`focus_drake.voxels.crops.EnvironmentGrid`): ``kernel`` (c1, 1, f, f, f), the first level's
    environment weights, as a Conv3d dilated by ``env.oversample`` over the grid padded by
    ``pad`` cells. Returns (table (R, c1) float32 C-ordered, a row per padded cell; its
    (nx, ny, nz)).

    It depends on the scene and on the weights, so a fine-tuned MDE needs a new one (0.2 s
    for the target scene: the Conv3d and the copy to rows). The last one is kept per process,
    keyed by the grid object (memoised by content, see
    :func:`focus_drake.voxels.crops.environment_grid`), the kernel's bytes and torch's thread count:
    the same weights loaded again (the MDE saved after fine-tuning is what the next
    iteration's episodes load) reuse it. The returned array is shared: never written.
    """
    kernel = kernel.detach().contiguous()
    q = int(env.oversample)
    key = (id(env), tuple(kernel.shape), str(kernel.dtype), kernel.numpy().tobytes(), q, int(pad),
           torch.get_num_threads())
    hit = _TABLES.get(key)
    if hit is not None and hit[0] is env:
        return hit[1], hit[2]
    while len(_TABLES) >= _TABLES_KEPT:  # evict before building: one table fewer alive meanwhile
        _TABLES.pop(next(iter(_TABLES)))
    grid = torch.from_numpy(np.pad(env.grid.occupancy, pad))[None, None]
    table = nn.functional.conv3d(grid, kernel, dilation=q)[0]
    shape = tuple(table.shape[1:])
    # numpy: its row gather is about twice as fast as torch indexing here.
    rows = table.permute(1, 2, 3, 0).reshape(-1, kernel.shape[0]).contiguous().numpy()
    _TABLES[key] = (env, rows, shape)
    return rows, shape


def _index_add_single_thread(out: torch.Tensor, index: torch.Tensor, rows: torch.Tensor):
    # torch's multi-threaded index_add_ on CPU is pathologically slow here (about 100 ms
    # for a few thousand rows with 2 threads, 0.05-3 ms with 1), so run it on one thread.
    threads = torch.get_num_threads()
    if threads == 1:
        out.index_add_(0, index, rows)
        return
    torch.set_num_threads(1)
    try:
        out.index_add_(0, index, rows)
    finally:
        torch.set_num_threads(threads)
