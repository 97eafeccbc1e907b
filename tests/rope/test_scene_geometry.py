"""The Drake scene-geometry adapter: a plant's static collision geometry as voxel primitives."""

import numpy as np
import pytest
import trimesh


def test_scene_geometry_from_a_drake_plant(tmp_path):
    from pydrake.geometry import Box, Cylinder, SceneGraph, Sphere
    from pydrake.math import RigidTransform, RollPitchYaw
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.multibody.tree import SpatialInertia
    from pydrake.systems.framework import DiagramBuilder

    from focus_drake.scene_geometry import static_scene_primitives, voxelize_plant

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.01)
    assert isinstance(scene_graph, SceneGraph)
    table = plant.AddModelInstance("table")
    inertia = SpatialInertia.SolidBoxWithMass(1.0, 0.1, 0.1, 0.1)
    top = plant.AddRigidBody("top", table, inertia)
    plant.RegisterCollisionGeometry(top, RigidTransform(), Box(0.4, 0.3, 0.1), "top_box",
                                    _friction())
    # A tilted post offset from its body frame: pose composition must be right.
    X_BG = RigidTransform(RollPitchYaw(0.3, 0.0, 0.5), [0.0, 0.0, -0.2])
    plant.RegisterCollisionGeometry(top, X_BG, Cylinder(0.05, 0.3), "post", _friction())
    # A mesh obstacle (a closed box written as .obj), scaled by 2 in Drake.
    from pydrake.geometry import Mesh

    obj = tmp_path / "block.obj"
    trimesh.creation.box((0.05, 0.05, 0.05)).export(obj)
    plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform([0.6, 0.5, 0.3]),
                                    Mesh(str(obj), 2.0), "block", _friction())
    X_WT = RigidTransform(RollPitchYaw(0, 0, 0.4), [0.2, 0.1, 0.5])
    plant.WeldFrames(plant.world_frame(), top.body_frame(), X_WT)
    # A free body that is not part of the static scene.
    loose = plant.AddModelInstance("loose")
    ball = plant.AddRigidBody("ball", loose, inertia)
    plant.RegisterCollisionGeometry(ball, RigidTransform(), Sphere(0.1), "ball", _friction())
    plant.Finalize()
    builder.Build()

    prims = static_scene_primitives(plant, scene_graph)
    assert sorted(p.kind for p in prims) == ["box", "cylinder", "mesh"]
    block = next(p for p in prims if p.kind == "mesh")
    assert block.volume() == pytest.approx(0.1 ** 3)
    assert block.contains(np.array([[0.6, 0.5, 0.3], [0.6, 0.5, 0.36]])).tolist() == [True, False]
    prims = [p for p in prims if p.kind != "mesh"]
    box = next(p for p in prims if p.kind == "box")
    assert box.size == pytest.approx((0.4, 0.3, 0.1))
    assert np.allclose(box.X_WG, X_WT.GetAsMatrix4())
    cyl = next(p for p in prims if p.kind == "cylinder")
    assert np.allclose(cyl.X_WG, (X_WT @ X_BG).GetAsMatrix4())
    assert (cyl.radius, cyl.length) == pytest.approx((0.05, 0.3))

    # By model instance: the free ball alone (at its default pose, the origin).
    only_ball = static_scene_primitives(plant, scene_graph, model_instances=loose)
    assert [p.kind for p in only_ball] == ["sphere"]

    grid = voxelize_plant(plant, scene_graph, [-0.5, -0.5, 0], [0.9, 0.7, 1.0], 0.01,
                          cache_dir=False)
    # The post pokes out of the table top: union volume is between the larger and the sum.
    total = box.volume() + cyl.volume() + 0.1 ** 3
    assert box.volume() < grid.occupied_volume() < total * 1.03
    assert grid.occupied_at(X_WT.translation()[None])[0]


def _friction():
    from pydrake.multibody.plant import CoulombFriction

    return CoulombFriction(0.5, 0.5)
