"""The occupancy grid of a static scene (:class:`VoxelGrid`: a boolean array over an axis-aligned
bounding box, voxel centres sampled) and :func:`voxelize`, with its disk cache keyed by a hash
of the shapes, the bounds and the resolution (a scene is voxelised once)."""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np


@dataclass
class VoxelGrid:
    """Boolean occupancy over a regular grid.

    Voxel (i, j, k) spans ``origin + [i, i+1) * resolution`` (and likewise in y, z); its
    centre is ``origin + (index + 0.5) * resolution``. ``occupancy`` has shape (nx, ny, nz).
    """

    origin: np.ndarray
    resolution: float
    occupancy: np.ndarray
    key: str = ""

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.occupancy.shape)

    @property
    def upper(self) -> np.ndarray:
        return self.origin + np.asarray(self.shape) * self.resolution

    def centres(self) -> np.ndarray:
        """All voxel centres, (nx, ny, nz, 3)."""
        axes = [self.origin[d] + (np.arange(n) + 0.5) * self.resolution
                for d, n in enumerate(self.shape)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)

    def occupied_volume(self) -> float:
        return float(self.occupancy.sum()) * self.resolution ** 3

    def value_at(self, points: np.ndarray) -> np.ndarray:
        """Grid value of the voxel containing each world point (..., 3); 0 outside."""
        points = np.asarray(points, float)
        idx = np.floor((points - self.origin) / self.resolution).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < np.asarray(self.shape)), axis=-1)
        out = np.zeros(points.shape[:-1], dtype=self.occupancy.dtype)
        i = idx[inside]
        out[inside] = self.occupancy[i[:, 0], i[:, 1], i[:, 2]]
        return out

    def occupied_at(self, points: np.ndarray) -> np.ndarray:
        """Occupancy at world points (..., 3) (False outside the grid)."""
        return self.value_at(points).astype(bool)

    def save(self, path: Path) -> None:
        from focus_drake.data import atomic_save_npz, outside_stage

        with outside_stage():  # a cache, not an output of the step that happens to build it
            atomic_save_npz(Path(path), origin=self.origin, resolution=np.float64(self.resolution),
                            occupancy=self.occupancy, key=np.array(self.key))

    @staticmethod
    def load(path: Path) -> "VoxelGrid":
        try:
            with np.load(path) as z:
                return VoxelGrid(z["origin"].astype(float), float(z["resolution"]),
                                 z["occupancy"].astype(bool), str(z["key"]))
        except (OSError, KeyError, ValueError) as exc:
            raise ValueError(f"cannot read voxel grid file {path}: {exc}") from exc


def scene_key(primitives: list[Primitive], lower, upper, resolution: float) -> str:
    """A hash of the shapes, bounds and resolution (the voxel cache key)."""
    payload = {
        "version": 1,
        "shapes": [asdict(p) for p in primitives],
        "lower": [round(float(v), 9) for v in np.asarray(lower)],
        "upper": [round(float(v), 9) for v in np.asarray(upper)],
        "resolution": round(float(resolution), 12),
    }
    blob = json.dumps(payload, sort_keys=True, default=float).encode()
    return hashlib.sha256(blob).hexdigest()[:24]


def default_cache_dir() -> Path:
    """``$FOCUS_DRAKE_CACHE/voxels``, or ``~/.cache/focus_drake/voxels``."""
    root = os.environ.get("FOCUS_DRAKE_CACHE")
    base = Path(root) if root else Path.home() / ".cache" / "focus_drake"
    return base / "voxels"


def voxelize(primitives: list[Primitive], lower, upper, resolution: float,
             cache_dir: Path | str | None | bool = None) -> VoxelGrid:
    """Occupancy of the union of ``primitives`` over the box [lower, upper] (metres).

    The grid has ``ceil((upper - lower) / resolution)`` voxels per axis starting at ``lower``.
    ``cache_dir``: folder of the on-disk cache (None: :func:`default_cache_dir`; False: no
    cache). A cached grid is reused when the shapes, bounds and resolution hash the same.
    """
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    if lower.shape != (3,) or upper.shape != (3,) or np.any(upper <= lower):
        raise ValueError(f"voxelize: need lower < upper as 3-vectors, got {lower}, {upper}")
    if not resolution > 0:
        raise ValueError(f"voxelize: resolution must be > 0, got {resolution}")
    key = scene_key(primitives, lower, upper, resolution)
    cache_path = None
    if cache_dir is not False:
        cache_path = Path(cache_dir or default_cache_dir()) / f"scene_{key}.npz"
        if cache_path.exists():
            try:
                grid = VoxelGrid.load(cache_path)
            except Exception as exc:  # noqa: BLE001 - truncated/corrupt (BadZipFile, EOFError, ...)
                from focus_drake.errors import warn

                warn(f"voxel cache {cache_path} is unreadable ({type(exc).__name__}); rebuilding it")
                grid = None
            if grid is not None and grid.key == key:
                return grid
    shape = np.ceil((upper - lower) / resolution - 1e-9).astype(int)
    occupancy = np.zeros(tuple(shape), dtype=bool)
    grid = VoxelGrid(lower, float(resolution), occupancy, key)
    for prim in primitives:
        _fill(grid, prim)
    if cache_path is not None:
        grid.save(cache_path)
    return grid


def _fill(grid: VoxelGrid, prim: Primitive) -> None:
    """OR one primitive into the grid, testing only the voxels inside its bounding box."""
    shape = np.asarray(grid.shape)
    bounds = prim.world_bounds()
    if bounds is None:
        lo_i, hi_i = np.zeros(3, int), shape
    else:
        lo, hi = bounds
        lo_i = np.clip(np.floor((lo - grid.origin) / grid.resolution).astype(int), 0, shape)
        hi_i = np.clip(np.ceil((hi - grid.origin) / grid.resolution).astype(int) + 1, 0, shape)
    if np.any(hi_i <= lo_i):
        return
    axes = [grid.origin[d] + (np.arange(lo_i[d], hi_i[d]) + 0.5) * grid.resolution
            for d in range(3)]
    if prim.kind == "mesh":
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
        inside = prim.contains(pts.reshape(-1, 3)).reshape(pts.shape[:3])
    else:
        # Shape-frame coordinates are affine in the world axes, so each is a broadcast sum of
        # three 1-D terms: no (N, 3) point array for the (possibly whole-grid) region.
        X = prim.X_WG
        R, t = X[:3, :3], X[:3, 3]
        shaped = [(axes[0] - t[0])[:, None, None], (axes[1] - t[1])[None, :, None],
                  (axes[2] - t[2])[None, None, :]]
        local = [sum(R[d, c] * shaped[d] for d in range(3) if R[d, c] != 0.0) for c in range(3)]
        inside = np.broadcast_to(prim.contains_local(*local), tuple(hi_i - lo_i))
    grid.occupancy[lo_i[0]:hi_i[0], lo_i[1]:hi_i[1], lo_i[2]:hi_i[2]] |= inside
