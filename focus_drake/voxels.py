"""Occupancy grids of a static scene and batched local crops around the rope (numpy only).

A scene is a list of :class:`Primitive` shapes, each with a 4x4 world pose ``X_WG`` (metres).
:func:`voxelize` turns it into a :class:`VoxelGrid` (a boolean occupancy array over an
axis-aligned bounding box, voxel centres sampled). Boxes, cylinders, spheres, capsules and
half-spaces are tested analytically (exact at the voxel centres and much faster than mesh
containment); meshes use trimesh's ``contains``. Grids are cached on disk keyed by a hash of
the shapes, the bounds and the resolution, so a scene is voxelised once.

:func:`local_crops` builds, for a batch of rope states, cubic crops centred on the rope
centroid with the channels environment, rope, left gripper and right gripper (see
:class:`CropSpec`). It is fully vectorised: separable index gathers for the environment and
one scatter for the rope and grippers; no Python loop over the batch.

Geometry conventions follow Drake: a box has full side lengths ``size`` (x, y, z) centred on
its frame; cylinders and capsules have their axis along the frame's z, ``length`` being the
cylinder length (for a capsule, the length of the axis segment between the hemisphere
centres); a half-space is the region ``z <= 0`` of its frame.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

PRIMITIVE_KINDS = ("box", "cylinder", "sphere", "capsule", "halfspace", "mesh")


@dataclass(frozen=True)
class Primitive:
    """One static shape of the scene.

    Attributes:
        kind: one of ``PRIMITIVE_KINDS``.
        pose: 4x4 homogeneous transform X_WG from the shape frame to the world (metres).
        size: box full side lengths (x, y, z).
        radius: cylinder/sphere/capsule radius.
        length: cylinder length, or capsule segment length, along the shape frame's z.
        vertices, faces: mesh geometry in the shape frame (kind "mesh" only); the mesh must be
            watertight for containment to be meaningful.
        name: a label for error messages and logs.
    """

    kind: str
    pose: tuple = tuple(map(tuple, np.eye(4)))
    size: tuple = (0.0, 0.0, 0.0)
    radius: float = 0.0
    length: float = 0.0
    vertices: tuple | None = None
    faces: tuple | None = None
    name: str = ""

    def __post_init__(self):
        if self.kind not in PRIMITIVE_KINDS:
            raise ValueError(f"Primitive '{self.name}': unknown kind '{self.kind}'; "
                             f"known: {PRIMITIVE_KINDS}")
        pose = np.asarray(self.pose, dtype=float)
        if pose.shape != (4, 4):
            raise ValueError(f"Primitive '{self.name}': pose must be 4x4, got {pose.shape}")
        # Frozen dataclass: store hashable tuples so a scene can be hashed and compared.
        object.__setattr__(self, "pose", tuple(map(tuple, pose.tolist())))
        object.__setattr__(self, "size", tuple(float(v) for v in self.size))
        if self.kind == "mesh":
            if self.vertices is None or self.faces is None:
                raise ValueError(f"Primitive '{self.name}': a mesh needs vertices and faces")
            object.__setattr__(self, "vertices", tuple(map(tuple, np.asarray(
                self.vertices, float).tolist())))
            object.__setattr__(self, "faces", tuple(map(tuple, np.asarray(
                self.faces, int).tolist())))

    # -- constructors -------------------------------------------------------------------
    @staticmethod
    def box(size, pose=None, name=""):
        return Primitive("box", _pose(pose), size=tuple(size), name=name)

    @staticmethod
    def cylinder(radius, length, pose=None, name=""):
        return Primitive("cylinder", _pose(pose), radius=float(radius), length=float(length),
                         name=name)

    @staticmethod
    def sphere(radius, pose=None, name=""):
        return Primitive("sphere", _pose(pose), radius=float(radius), name=name)

    @staticmethod
    def capsule(radius, length, pose=None, name=""):
        return Primitive("capsule", _pose(pose), radius=float(radius), length=float(length),
                         name=name)

    @staticmethod
    def halfspace(pose=None, name=""):
        return Primitive("halfspace", _pose(pose), name=name)

    @staticmethod
    def mesh(vertices, faces, pose=None, name=""):
        return Primitive("mesh", _pose(pose), vertices=vertices, faces=faces, name=name)

    # -- geometry -----------------------------------------------------------------------
    @property
    def X_WG(self) -> np.ndarray:
        return np.asarray(self.pose, dtype=float)

    def volume(self) -> float:
        """Analytic volume (m^3); infinite for a half-space."""
        r, h = self.radius, self.length
        if self.kind == "box":
            return float(np.prod(self.size))
        if self.kind == "cylinder":
            return float(np.pi * r * r * h)
        if self.kind == "sphere":
            return float(4.0 / 3.0 * np.pi * r ** 3)
        if self.kind == "capsule":
            return float(np.pi * r * r * h + 4.0 / 3.0 * np.pi * r ** 3)
        if self.kind == "halfspace":
            return float("inf")
        return float(abs(self._trimesh().volume))

    def contains(self, points_W: np.ndarray) -> np.ndarray:
        """Whether each world point (N, 3) lies inside (or on) the shape: (N,) bool."""
        X = self.X_WG
        # p_G = R^T (p_W - t), written row-wise for (N, 3) arrays.
        p = (np.asarray(points_W, float) - X[:3, 3]) @ X[:3, :3]
        if self.kind == "mesh":
            return self._trimesh().contains(p)
        return self.contains_local(p[:, 0], p[:, 1], p[:, 2])

    def contains_local(self, x, y, z) -> np.ndarray:
        """Containment of points given by shape-frame coordinates (broadcastable arrays)."""
        r2 = self.radius * self.radius
        if self.kind == "box":
            hx, hy, hz = np.asarray(self.size) / 2.0
            return (np.abs(x) <= hx) & (np.abs(y) <= hy) & (np.abs(z) <= hz)
        if self.kind == "cylinder":
            return (x * x + y * y <= r2) & (np.abs(z) <= self.length / 2.0)
        if self.kind == "sphere":
            return x * x + y * y + z * z <= r2
        if self.kind == "capsule":
            zc = np.clip(z, -self.length / 2.0, self.length / 2.0)
            return x * x + y * y + (z - zc) ** 2 <= r2
        if self.kind == "halfspace":
            return z <= 0.0
        raise ValueError(f"Primitive '{self.name}': contains_local needs an analytic shape, "
                         f"not '{self.kind}'")

    def world_bounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Axis-aligned world bounding box (lo, hi) of the shape, or None if unbounded."""
        if self.kind == "halfspace":
            return None
        if self.kind == "mesh":
            local = np.asarray(self.vertices, float)
        else:
            if self.kind == "box":
                half = np.asarray(self.size) / 2.0
            elif self.kind == "sphere":
                half = np.full(3, self.radius)
            elif self.kind == "cylinder":
                half = np.array([self.radius, self.radius, self.length / 2.0])
            else:
                half = np.array([self.radius, self.radius, self.length / 2.0 + self.radius])
            corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
            local = corners * half
        X = self.X_WG
        world = local @ X[:3, :3].T + X[:3, 3]
        return world.min(axis=0), world.max(axis=0)

    def _trimesh(self):
        import trimesh

        return trimesh.Trimesh(vertices=np.asarray(self.vertices, float),
                               faces=np.asarray(self.faces, int), process=True)


def _pose(pose) -> tuple:
    if pose is None:
        pose = np.eye(4)
    pose = np.asarray(pose, dtype=float)
    if pose.shape == (3,):  # a translation only
        T = np.eye(4)
        T[:3, 3] = pose
        pose = T
    return tuple(map(tuple, pose.tolist()))


def translation(xyz) -> np.ndarray:
    """A 4x4 pose with identity rotation at ``xyz``."""
    T = np.eye(4)
    T[:3, 3] = xyz
    return T


# ---------------------------------------------------------------------------------------
# Scene grid
# ---------------------------------------------------------------------------------------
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
        from focus_drake.data import atomic_save_npz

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


# ---------------------------------------------------------------------------------------
# Local crops
# ---------------------------------------------------------------------------------------
CROP_CHANNELS = ("environment", "rope", "left_gripper", "right_gripper")


@dataclass(frozen=True)
class CropSpec:
    """A cubic crop of ``size``^3 voxels of side ``resolution`` (metres) centred on the rope
    centroid.

    Defaults (16^3 at 0.05 m, a 0.8 m cube: the rope's full length) are chosen for CPU speed;
    the original used 44^3 at 0.02 m on a GPU, about 23x more voxels.

    Attributes:
        size: voxels per side.
        resolution: voxel side (m).
        num_points: rope points at the start of the state (the rope scenario's; 25 shipped;
            :meth:`for_state_dim` derives it and the gripper indices from the state size).
        left_gripper, right_gripper: state index of each gripper's x (its y, z follow).
        samples_per_segment: points rasterised per rope segment (between neighbouring rope
            points), so the rope channel is a connected line rather than isolated points.
        env_oversample: the environment is sampled from a grid of resolution
            ``resolution / env_oversample`` (see :func:`environment_grid`): obstacles are
            placed in the crop to within half of that.
    """

    size: int = 16
    resolution: float = 0.05
    num_points: int = 25
    left_gripper: int = 75
    right_gripper: int = 78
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
        N = (state_dim - 6) / 3; 81 gives the defaults 25, 75, 78)."""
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
