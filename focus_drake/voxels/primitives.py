"""Scene shapes for voxelising: :class:`Primitive` (box, cylinder, sphere, capsule, half-space, mesh)
with a 4x4 world pose ``X_WG`` (metres), tested analytically at voxel centres (meshes with
trimesh's ``contains``).

Geometry conventions follow Drake: a box has full side lengths ``size`` (x, y, z) centred on
its frame; cylinders and capsules have their axis along the frame's z, ``length`` being the
cylinder length (for a capsule, the length of the axis segment between the hemisphere
centres); a half-space is the region ``z <= 0`` of its frame."""

from __future__ import annotations

from dataclasses import dataclass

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
