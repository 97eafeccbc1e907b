"""The rope as a chain of rigid capsule links in a MultibodyPlant, built from its parameters.

``num_points`` points (25) are joined by ``num_points - 1`` capsule links of equal length. Each
link's body frame sits at the link's centre with its z axis along the link, so rope point i is
the link's "-z" end (point i of link i) and the last point is the last link's "+z" end.

Bending joints: consecutive links are joined by two revolute joints (about the link's x, then
y axis) through a massless "knot" body: kinematically a universal joint, but with one DOF per
joint so that bending stiffness can be modelled as a PD-controlled actuator with zero desired
angle (treated implicitly by SAP, stable where an explicit spring force element is not; see
architecture notes). Joint damping is the joints' own (also implicit). Link 0 is a free
body (quaternion floating joint, no gimbal singularity); the ends are held by ball constraints
added by the scene builder (``attach_rope_end``).

Collision filtering: links up to ``collision_filter_neighbours`` apart never collide (touching
capsules of neighbours would otherwise make SAP fail), and the first/last two links never
collide with the body holding that end.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Capsule, CollisionFilterDeclaration, GeometrySet, ProximityProperties
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import (
    CoulombFriction,
    MultibodyPlant,
)
from pydrake.multibody.tree import (
    ModelInstanceIndex,
    PdControllerGains,
    RevoluteJoint,
    RigidBody,
    SpatialInertia,
    UniversalJoint,
)

from focus_drake.rope.scenario import RopeConfig

ROPE_COLOR = np.array([0.85, 0.45, 0.1, 1.0])


@dataclass
class Rope:
    """Handles to a rope built in a plant (before or after Finalize)."""

    config: RopeConfig
    model_instance: ModelInstanceIndex
    links: list[RigidBody]
    joints: list  # UniversalJoint per bend (no stiffness) or RevoluteJoint pairs (x, y)
    collision_geometries: list  # GeometryId per link
    scene_graph: object = None  # the SceneGraph the plant is registered with (for filters)

    @property
    def num_points(self) -> int:
        return self.config.num_points

    @property
    def link_length(self) -> float:
        return self.config.length / (self.config.num_points - 1)

    @property
    def first_point_in_first_link(self) -> np.ndarray:
        return np.array([0.0, 0.0, -0.5 * self.link_length])

    @property
    def last_point_in_last_link(self) -> np.ndarray:
        return np.array([0.0, 0.0, 0.5 * self.link_length])

    def body_indices(self) -> set:
        return {b.index() for b in self.links}

    # --- state <-> points --------------------------------------------------------------
    def points_from_poses(self, link_poses: list[RigidTransform]) -> np.ndarray:
        """Rope points (num_points, 3) from the world poses of the links."""
        half = 0.5 * self.link_length
        pts = np.empty((self.num_points, 3))
        for i, X in enumerate(link_poses):
            R = X.rotation().matrix()
            pts[i] = X.translation() - half * R[:, 2]
        X = link_poses[-1]
        pts[-1] = X.translation() + half * X.rotation().matrix()[:, 2]
        return pts

    def points(self, plant: MultibodyPlant, plant_context) -> np.ndarray:
        return self.points_from_poses(
            [plant.EvalBodyPoseInWorld(plant_context, b) for b in self.links])

    def set_points(self, plant: MultibodyPlant, plant_context, points: np.ndarray,
                   bend_normal_hint=None) -> None:
        """Put the rope through ``points`` (num_points, 3), zero velocity.

        The points must be evenly spaced by the link length (for example from
        :func:`arc_points`); each link is aligned with its segment and the joint angles are
        solved from the relative rotations of consecutive links.
        """
        points = np.asarray(points, dtype=float)
        seg = np.diff(points, axis=0)
        n = len(seg)
        rotations = []
        x_prev = None if bend_normal_hint is None else np.asarray(bend_normal_hint, float)
        for i in range(n):
            z = seg[i] / np.linalg.norm(seg[i])
            # Keep link x axes as close as possible to the previous link's so the joint angles
            # stay small (parallel transport of the frame along the rope).
            cand = x_prev if x_prev is not None else np.array([1.0, 0.0, 0.0])
            x = cand - z * (cand @ z)
            if np.linalg.norm(x) < 1e-6:
                x = np.cross(z, [0.0, 1.0, 0.0] if abs(z[1]) < 0.9 else [1.0, 0.0, 0.0])
            x /= np.linalg.norm(x)
            y = np.cross(z, x)
            rotations.append(np.column_stack([x, y, z]))
            x_prev = x
        half = 0.5 * self.link_length
        X0 = RigidTransform(RotationMatrix(rotations[0]), points[0] + half * rotations[0][:, 2])
        plant.SetFreeBodyPose(plant_context, self.links[0], X0)
        plant.SetFreeBodySpatialVelocity(plant_context, self.links[0], _zero_spatial_velocity())
        for i in range(n - 1):
            R_rel = rotations[i].T @ rotations[i + 1]
            # R_rel = Rx(a) @ Ry(b): R_rel[:, 2] = (sin b, -sin a cos b, cos a cos b).
            b = np.arcsin(np.clip(R_rel[0, 2], -1.0, 1.0))
            a = np.arctan2(-R_rel[1, 2], R_rel[2, 2])
            if len(self.joints) == n - 1:  # UniversalJoint per bend
                self.joints[i].set_angles(plant_context, [a, b])
                self.joints[i].set_angular_rates(plant_context, [0.0, 0.0])
            else:  # a revolute pair per bend
                jx, jy = self.joints[2 * i], self.joints[2 * i + 1]
                jx.set_angle(plant_context, a)
                jy.set_angle(plant_context, b)
                jx.set_angular_rate(plant_context, 0.0)
                jy.set_angular_rate(plant_context, 0.0)


def _zero_spatial_velocity():
    from pydrake.multibody.math import SpatialVelocity

    return SpatialVelocity(np.zeros(3), np.zeros(3))


def add_rope(plant: MultibodyPlant, config: RopeConfig, name: str = "rope",
             scene_graph=None) -> Rope:
    """Add the rope to ``plant`` (not finalized). Returns handles; see the module docstring.

    ``scene_graph``: the SceneGraph ``plant`` is registered with (``AddMultibodyPlant``
    returns both); it is needed to filter collisions between neighbouring links, so it is
    required when the plant has geometry (a plant without a SceneGraph gets a rope without
    collision geometry)::

        plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.01), builder)
        rope = add_rope(plant, RopeConfig(), scene_graph=scene_graph)
    """
    if plant.is_finalized():
        raise RuntimeError("add_rope needs a plant that is not finalized yet")
    if plant.geometry_source_is_registered():
        if scene_graph is None:
            scene_graph = _SCENE_GRAPHS.get(id(plant))
        if scene_graph is None:
            raise ValueError("add_rope: pass scene_graph= (the SceneGraph the plant is registered "
                             "with; AddMultibodyPlant returns it): the rope's neighbouring links "
                             "must be filtered from collision")
    n_links = config.num_points - 1
    length = config.length / n_links
    instance = plant.AddModelInstance(name)
    link_mass = config.mass / n_links
    # Inertia of the capsule about its centre, axis along z.
    inertia = SpatialInertia.SolidCapsuleWithMass(link_mass, config.radius, length, [0, 0, 1])
    friction = CoulombFriction(config.friction, config.friction)
    links, geoms = [], []
    for i in range(n_links):
        body = plant.AddRigidBody(f"link_{i:02d}", instance, inertia)
        links.append(body)
        if plant.geometry_source_is_registered():
            # The capsule's cylinder spans the link; its caps overlap the neighbours' (filtered).
            shape = Capsule(config.radius, length)
            props = ProximityProperties()
            from pydrake.geometry import AddContactMaterial

            AddContactMaterial(friction=friction, properties=props)
            geoms.append(plant.RegisterCollisionGeometry(
                body, RigidTransform(), shape, f"link_{i:02d}_collision", props))
            plant.RegisterVisualGeometry(
                body, RigidTransform(), shape, f"link_{i:02d}_visual", ROPE_COLOR)
    joints = []
    zero_inertia = SpatialInertia.Zero()
    use_universal = config.bending_stiffness == 0.0
    for i in range(n_links - 1):
        if use_universal:
            # Without stiffness no actuator is needed: one UniversalJoint (the same kinematics
            # and, the knot being massless, the same dynamics) saves a body per joint.
            parent_frame = plant.AddFrame(_fixed_frame(f"link_{i:02d}_end", links[i], [0, 0, 0.5 * length]))
            child_frame = plant.AddFrame(_fixed_frame(f"link_{i + 1:02d}_start", links[i + 1], [0, 0, -0.5 * length]))
            joints.append(plant.AddJoint(UniversalJoint(
                f"bend_{i:02d}", parent_frame, child_frame, config.joint_damping)))
            continue
        knot = plant.AddRigidBody(f"knot_{i:02d}", instance, zero_inertia)
        parent_frame = plant.AddFrame(_fixed_frame(f"link_{i:02d}_end", links[i], [0, 0, 0.5 * length]))
        child_frame = plant.AddFrame(_fixed_frame(f"link_{i + 1:02d}_start", links[i + 1], [0, 0, -0.5 * length]))
        jx = plant.AddJoint(RevoluteJoint(
            f"bend_{i:02d}_x", parent_frame, knot.body_frame(), [1, 0, 0], config.joint_damping))
        jy = plant.AddJoint(RevoluteJoint(
            f"bend_{i:02d}_y", knot.body_frame(), child_frame, [0, 1, 0], config.joint_damping))
        joints += [jx, jy]
    if config.bending_stiffness > 0:
        for joint in joints:
            actuator = plant.AddJointActuator(f"{joint.name()}_stiffness", joint)
            actuator.set_controller_gains(PdControllerGains(p=config.bending_stiffness, d=0.0))
    rope = Rope(config, instance, links, joints, geoms, scene_graph)
    if plant.geometry_source_is_registered():
        _filter_rope_neighbours(rope)
    return rope


def _fixed_frame(name, body, xyz):
    from pydrake.multibody.tree import FixedOffsetFrame

    return FixedOffsetFrame(name, body.body_frame(), RigidTransform(np.asarray(xyz, float)))


def _filter_rope_neighbours(rope: Rope) -> None:
    manager = rope.scene_graph.collision_filter_manager()
    g = rope.collision_geometries
    k = rope.config.collision_filter_neighbours
    decl = CollisionFilterDeclaration()
    for i in range(len(g)):
        for j in range(i + 1, min(len(g), i + k + 1)):
            decl.ExcludeBetween(GeometrySet(g[i]), GeometrySet(g[j]))
    manager.Apply(decl)


_SCENE_GRAPHS = {}


def register_scene_graph(plant, scene_graph) -> None:
    """Optional (older API): remember ``plant``'s SceneGraph for ``add_rope`` calls that do not
    pass ``scene_graph=``."""
    _SCENE_GRAPHS[id(plant)] = scene_graph


def attach_rope_end(plant: MultibodyPlant, rope: Rope, end: str, holder: RigidBody,
                    p_holder=(0.0, 0.0, 0.0), holder_geometries=()) -> None:
    """Hold one rope end (``"first"`` or ``"last"``) at point ``p_holder`` of ``holder`` with a
    ball constraint (SAP), and keep the end's two links from colliding with the holder."""
    if end == "first":
        link, p_link, near = rope.links[0], rope.first_point_in_first_link, rope.collision_geometries[:2]
    elif end == "last":
        link, p_link, near = rope.links[-1], rope.last_point_in_last_link, rope.collision_geometries[-2:]
    else:
        raise ValueError(f"end must be 'first' or 'last', got {end!r}")
    plant.AddBallConstraint(holder, np.asarray(p_holder, float), link, p_link)
    if holder_geometries and near:
        rope.scene_graph.collision_filter_manager().Apply(
            CollisionFilterDeclaration().ExcludeBetween(GeometrySet(list(near)), GeometrySet(list(holder_geometries))))


def arc_points(left, right, length: float, num_points: int) -> np.ndarray:
    """Evenly spaced points (num_points, 3) along a circular arc of the given length from
    ``left`` to ``right`` in the vertical plane through both, sagging downwards: a valid,
    low-bending start configuration of a rope whose ends are held at ``left`` and ``right``."""
    left, right = np.asarray(left, float), np.asarray(right, float)
    chord = right - left
    D = np.linalg.norm(chord)
    if D >= length:
        raise ValueError(f"the ends are {D:.3f} m apart: more than the rope length {length} m")
    u = chord / D if D > 1e-9 else np.array([0.0, 1.0, 0.0])
    # "Down" within the plane spanned by the chord and gravity, perpendicular to the chord.
    down = np.array([0.0, 0.0, -1.0]) - u * (-u[2])
    if np.linalg.norm(down) < 1e-6:  # vertical chord: sag sideways
        down = np.cross(u, [1.0, 0.0, 0.0])
    down /= np.linalg.norm(down)
    # n equal chords of length c = L / n on a circle of radius R, each subtending theta:
    # c = 2 R sin(theta / 2) and D = 2 R sin(n theta / 2). Solve the ratio for theta.
    n = num_points - 1
    ratio = D / length
    lo, hi = 1e-12, 2 * np.pi / n - 1e-12
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if np.sin(n * mid / 2) / (n * np.sin(mid / 2)) > ratio:
            lo = mid
        else:
            hi = mid
    theta = 0.5 * (lo + hi)
    radius = (length / n) / (2 * np.sin(theta / 2))
    half_angle = n * theta / 2
    # Centre of the arc: on the far side of the chord from the sag.
    mid_pt = 0.5 * (left + right)
    centre = mid_pt - down * radius * np.cos(half_angle)
    e1 = (left - centre) / radius
    e2 = down - e1 * (e1 @ down)
    e2 /= np.linalg.norm(e2)
    angles = theta * np.arange(num_points)
    pts = centre + radius * (np.cos(angles)[:, None] * e1 + np.sin(angles)[:, None] * e2)
    return pts
