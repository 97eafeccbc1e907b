"""Drake adapter: the static collision shapes of a plant as :class:`~focus_drake.voxels.primitives.Primitive`.

The voxel core (:mod:`focus_drake.voxels`) knows nothing about Drake; this module reads the
collision geometries of a finalised MultibodyPlant registered with a SceneGraph and returns them
as primitives with their world poses, ready for :func:`focus_drake.voxels.grid.voxelize`.

Which bodies count as the static scene: the bodies of the given model instances, or by default
every body welded to the world (including geometry registered directly on the world body).
World poses come from ``plant_context`` (the default context if none is given), so bodies with
a free or actuated joint can be included at a chosen configuration.
"""

from __future__ import annotations

import numpy as np

from focus_drake.voxels.primitives import Primitive
from focus_drake.voxels.grid import VoxelGrid, voxelize


def _mesh_primitive(shape, X_WG: np.ndarray, name: str, convex: bool) -> Primitive:
    import trimesh

    source = shape.source()
    if not source.is_path():
        raise ValueError(f"scene geometry '{name}': in-memory meshes are not supported; give "
                         "the mesh as a file")
    mesh = trimesh.load(str(source.path()), force="mesh")
    mesh.apply_scale(np.asarray(shape.scale3(), float))
    if convex:
        mesh = mesh.convex_hull
    if not mesh.is_watertight:
        raise ValueError(f"scene geometry '{name}': mesh {source.path()} is not watertight, so "
                         "its inside is undefined; use a closed mesh or a Convex shape")
    return Primitive.mesh(mesh.vertices, mesh.faces, X_WG, name=name)


def shape_to_primitive(shape, X_WG: np.ndarray, name: str = "") -> Primitive | None:
    """One pydrake Shape at world pose X_WG (4x4) -> Primitive (None for unsupported shapes,
    which are reported by :func:`static_scene_primitives`)."""
    from pydrake.geometry import Box, Capsule, Convex, Cylinder, Ellipsoid, HalfSpace, Mesh, Sphere

    if isinstance(shape, Box):
        return Primitive.box((shape.width(), shape.depth(), shape.height()), X_WG, name=name)
    if isinstance(shape, Cylinder):
        return Primitive.cylinder(shape.radius(), shape.length(), X_WG, name=name)
    if isinstance(shape, Sphere):
        return Primitive.sphere(shape.radius(), X_WG, name=name)
    if isinstance(shape, Capsule):
        return Primitive.capsule(shape.radius(), shape.length(), X_WG, name=name)
    if isinstance(shape, HalfSpace):
        return Primitive.halfspace(X_WG, name=name)
    if isinstance(shape, Ellipsoid):
        import trimesh

        sphere = trimesh.creation.icosphere(subdivisions=3)
        sphere.apply_scale([shape.a(), shape.b(), shape.c()])
        return Primitive.mesh(sphere.vertices, sphere.faces, X_WG, name=name)
    if isinstance(shape, Convex):
        return _mesh_primitive(shape, X_WG, name, convex=True)
    if isinstance(shape, Mesh):
        return _mesh_primitive(shape, X_WG, name, convex=False)
    return None


def static_scene_primitives(plant, scene_graph, plant_context=None, model_instances=None,
                            include_halfspaces: bool = True, strict: bool = True
                            ) -> list[Primitive]:
    """Collision geometries of a finalised plant as world-posed primitives.

    Args:
        plant: a finalised MultibodyPlant registered with ``scene_graph``.
        scene_graph: its SceneGraph (the model inspector gives shapes and poses in the body).
        plant_context: the plant's context for the body poses (default: a fresh default one).
        model_instances: ModelInstanceIndex or list of them whose bodies make up the scene;
            None: every body welded to the world.
        include_halfspaces: keep infinite half-spaces (ground planes).
        strict: raise on a shape that cannot be converted (otherwise skip it).
    """
    if not plant.is_finalized():
        raise ValueError("static_scene_primitives: the plant must be finalised")
    if plant_context is None:
        plant_context = plant.CreateDefaultContext()
    inspector = scene_graph.model_inspector()
    if model_instances is None:
        bodies = plant.GetBodiesWeldedTo(plant.world_body())
    else:
        if not isinstance(model_instances, (list, tuple)):
            model_instances = [model_instances]
        bodies = [plant.get_body(i) for m in model_instances for i in plant.GetBodyIndices(m)]
    out = []
    for body in bodies:
        X_WB = plant.EvalBodyPoseInWorld(plant_context, body).GetAsMatrix4()
        for gid in plant.GetCollisionGeometriesForBody(body):
            X_BG = inspector.GetPoseInFrame(gid).GetAsMatrix4()
            shape = inspector.GetShape(gid)
            name = inspector.GetName(gid)
            prim = shape_to_primitive(shape, X_WB @ X_BG, name=name)
            if prim is None:
                if strict:
                    raise ValueError(f"scene geometry '{name}' on body '{body.name()}': "
                                     f"unsupported shape {type(shape).__name__}")
                continue
            if prim.kind == "halfspace" and not include_halfspaces:
                continue
            out.append(prim)
    return out


def voxelize_plant(plant, scene_graph, lower, upper, resolution: float, plant_context=None,
                   model_instances=None, cache_dir=None, **kwargs) -> VoxelGrid:
    """:func:`static_scene_primitives` then :func:`focus_drake.voxels.grid.voxelize` (cached)."""
    prims = static_scene_primitives(plant, scene_graph, plant_context, model_instances, **kwargs)
    return voxelize(prims, lower, upper, resolution, cache_dir=cache_dir)
