"""Local crops around the rope: the crop's settings (:class:`CropSpec`: channels environment, rope,
left gripper, right gripper), where a state's crop is centred, the scene's padded environment
grid and the voxel indices of points in a crop."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from focus_drake.voxels.grid import VoxelGrid

CROP_CHANNELS = ("environment", "rope", "left_gripper", "right_gripper")


@dataclass(frozen=True)
class CropSpec:
    """A cubic crop of ``size``^3 voxels of side ``resolution`` (metres) centred on the rope
    centroid.

    Defaults (16^3 at 0.05 m, a 0.8 m cube: the rope's full length) are chosen for CPU speed;
    the original used 44^3 at 0.02 m on a GPU, about 23x more voxels.

    Attributes:
        num_points: rope points at the start of the state (the domain's: the rope domain's
            ``crop_spec`` gives its layout; :meth:`for_state_dim` derives it and the gripper
            indices from the state size).
        left_gripper, right_gripper: state index of each gripper's x (its y, z follow).
        size: voxels per side.
        resolution: voxel side (m).
        samples_per_segment: points rasterised per rope segment (between neighbouring rope
            points), so the rope channel is a connected line rather than isolated points.
        env_oversample: the environment is sampled from a grid of resolution
            ``resolution / env_oversample`` (see :func:`environment_grid`): obstacles are
            placed in the crop to within half of that.
    """

    num_points: int
    left_gripper: int
    right_gripper: int
    size: int = 16
    resolution: float = 0.05
    samples_per_segment: int = 3
    env_oversample: int = 2
    channels: tuple = field(default=CROP_CHANNELS)

    def __post_init__(self):
        if self.size < 1 or not self.resolution > 0:
            raise ValueError(f"CropSpec: need size >= 1 and resolution > 0, got {self}")
        if int(self.env_oversample) < 1:
            raise ValueError(f"CropSpec.env_oversample must be >= 1, got {self.env_oversample}")
        if tuple(self.channels) != CROP_CHANNELS:
            raise ValueError(f"CropSpec.channels must be {CROP_CHANNELS}, got {self.channels}")
        object.__setattr__(self, "channels", tuple(self.channels))

    @staticmethod
    def for_state_dim(state_dim: int, **settings) -> "CropSpec":
        """The spec for rope states of ``state_dim`` entries (N points then the two grippers:
        N = (state_dim - 6) / 3)."""
        n = (int(state_dim) - 6) // 3
        return CropSpec(num_points=n, left_gripper=3 * n, right_gripper=3 * n + 3, **settings)

    @staticmethod
    def oversample_for(resolution: float, finest: float = 0.025) -> int:
        """The ``env_oversample`` that puts the environment grid's cells near ``finest`` m but
        never finer than the crop (5 cm -> 2, the default; 2.5 cm and 2 cm -> 1). The first
        layer's precomputed table has a row per cell of that grid (79 MB for the target scene
        at 2.5 cm), so a finer crop does not make it larger."""
        return max(1, int(round(float(resolution) / finest)))

    @property
    def num_voxels(self) -> int:
        return self.size ** 3

    @property
    def side(self) -> float:
        """Side of the crop cube (m)."""
        return self.size * self.resolution

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "CropSpec":
        d = dict(d)
        d["channels"] = tuple(d.get("channels", CROP_CHANNELS))
        return CropSpec(**d)


def crop_centres(states: np.ndarray, spec: CropSpec) -> np.ndarray:
    """The centre of each crop (B, 3): the rope centroid."""
    pts = np.asarray(states, float)[:, : 3 * spec.num_points].reshape(len(states), -1, 3)
    return pts.mean(axis=1)


def crop_voxel_centres(centre: np.ndarray, spec: CropSpec) -> np.ndarray:
    """World centres of one crop's voxels, (n, n, n, 3), for a crop centred at ``centre``."""
    offs = (np.arange(spec.size) - (spec.size - 1) / 2.0) * spec.resolution
    axes = [centre[d] + offs for d in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)


def _rope_samples(states: np.ndarray, spec: CropSpec) -> np.ndarray:
    """Points along the rope polyline, (B, P, 3), including every rope point."""
    pts = states[:, : 3 * spec.num_points].reshape(len(states), spec.num_points, 3)
    m = max(int(spec.samples_per_segment), 1)
    t = (np.arange(m) / m)[None, None, :, None]
    seg = pts[:, :-1, None, :] + t * (pts[:, 1:, None, :] - pts[:, :-1, None, :])
    seg = seg.reshape(len(states), -1, 3)
    return np.concatenate([seg, pts[:, -1:, :]], axis=1)


@dataclass
class EnvironmentGrid:
    """The environment channel's source: occupied fractions on a grid of resolution
    ``crop resolution / env_oversample`` (see :func:`environment_grid`).

    ``padded`` has a ring of one empty voxel around ``grid.occupancy`` (index 0 and
    shape + 1 stand for "outside the scene").
    """

    grid: VoxelGrid
    padded: np.ndarray
    oversample: int


_ENV_CACHE: dict = {}


def environment_grid(scene: VoxelGrid, spec: CropSpec) -> EnvironmentGrid:
    """The scene's occupied fraction of a crop-sized voxel, on a grid made for cropping.

    Sampling the raw occupancy at the (coarser) crop voxel centres would lose obstacles
    thinner than a crop voxel; a box mean filter of the crop voxel's size makes each value the
    fraction of a crop voxel that is occupied. The result is resampled (nearest) onto a grid of
    resolution ``g = spec.resolution / spec.env_oversample`` starting at the scene's origin:
    small enough to stay in the CPU cache while crops gather from it, and with crop voxels an
    integer number of grid cells apart, so that a crop's voxels are ``base + q * index`` in
    this grid (exactly; see :func:`crop_base_index`).

    Memoised per (scene, crop resolution, oversampling), by the scene's content: a scene grid
    read again from a checkpoint (every MDE the online loop loads holds one) gets the same
    object back without recomputing it (0.36 s for the target scene). The same occupancy array
    is the fast check; another array must be equal to the memoised one, element for element.
    """
    from scipy.ndimage import uniform_filter

    q = int(spec.env_oversample)
    memo_key = (scene.key or id(scene.occupancy), scene.occupancy.shape, float(scene.resolution),
                tuple(float(x) for x in scene.origin), float(spec.resolution), q)
    hit = _ENV_CACHE.get(memo_key)
    if hit is not None and hit[0] is scene.occupancy:
        return hit[1]
    if hit is not None and np.array_equal(hit[0], scene.occupancy):
        _ENV_CACHE[memo_key] = (scene.occupancy, hit[1])  # the next call: the fast check
        return hit[1]
    width = max(int(round(spec.resolution / scene.resolution)), 1)
    occ = scene.occupancy.astype(np.float32)
    frac = occ if width == 1 else uniform_filter(occ, size=width, mode="constant", cval=0.0)
    frac = np.clip(frac, 0.0, 1.0)  # float round-off of the running mean
    frac[frac < 1e-6] = 0.0
    g = spec.resolution / q
    extent = np.asarray(scene.shape) * scene.resolution
    shape = np.maximum(np.ceil(extent / g - 1e-9).astype(int), 1)
    # Nearest scene voxel of each new cell centre, per axis (the resampling is separable).
    picks = [np.clip(np.floor((np.arange(shape[d]) + 0.5) * g / scene.resolution).astype(int),
                     0, scene.shape[d] - 1) for d in range(3)]
    values = np.ascontiguousarray(frac[np.ix_(*picks)])
    env = EnvironmentGrid(VoxelGrid(np.asarray(scene.origin, float), g, values, scene.key),
                          np.pad(values, 1), q)
    if len(_ENV_CACHE) >= 8:
        _ENV_CACHE.pop(next(iter(_ENV_CACHE)))
    _ENV_CACHE[memo_key] = (scene.occupancy, env)
    return env


def crop_base_index(centres: np.ndarray, spec: CropSpec, env: EnvironmentGrid) -> np.ndarray:
    """(B, 3) int: the environment-grid cell of each crop's voxel 0; voxel v of a crop samples
    cell ``base + env.oversample * v`` (the cell holding the voxel's centre)."""
    g, q = env.grid.resolution, env.oversample
    lower = centres - spec.size / 2.0 * spec.resolution
    # floor((lower - o) / g + (v + 1/2) q) = floor((lower - o) / g + q / 2) + q v exactly.
    return np.floor((lower - env.grid.origin) / g + q / 2.0).astype(np.int64)


def crop_voxel_indices(points: np.ndarray, centres: np.ndarray, spec: CropSpec):
    """Crop voxel (i, j, k) of points (B, P, 3) of crops centred at ``centres`` (B, 3), and
    whether it lies inside the crop: (B, P, 3) int64, (B, P) bool."""
    ijk = np.floor((points - centres[:, None, :]) / spec.resolution + spec.size / 2.0).astype(
        np.int64)
    return ijk, np.all((ijk >= 0) & (ijk < spec.size), axis=-1)


def rope_samples(states: np.ndarray, spec: CropSpec) -> np.ndarray:
    """Points along the rope polyline, (B, P, 3), including every rope point."""
    return _rope_samples(states, spec)
