"""Scene occupancy grids, local crops and the Drake scene-geometry adapter."""

import numpy as np
import pytest
import trimesh

from focus_drake.rope.domain import rope_domain
from focus_drake.voxels.crops import CROP_CHANNELS, crop_centres, crop_voxel_centres
from focus_drake.voxels.primitives import Primitive, translation
from focus_drake.voxels.grid import VoxelGrid, scene_key, voxelize
from focus_drake.voxels.patches import local_crops


def rotation_pose(xyz, axis, angle):
    """4x4 pose: rotation by ``angle`` about unit ``axis`` (Rodrigues), then translation."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    T[:3, 3] = xyz
    return T


POSE = rotation_pose([0.05, -0.03, 0.4], [1, 2, 3], 0.7)


@pytest.mark.parametrize("prim", [
    Primitive.box((0.3, 0.2, 0.15), POSE),
    Primitive.cylinder(0.08, 0.3, POSE),
    Primitive.sphere(0.12, POSE),
    Primitive.capsule(0.06, 0.2, POSE),
], ids=lambda p: p.kind)
def test_occupied_volume_matches_analytic_volume(prim):
    grid = voxelize([prim], [-0.4, -0.4, 0.0], [0.4, 0.4, 0.8], 0.005, cache_dir=False)
    assert grid.shape == (160, 160, 160)
    assert grid.occupied_volume() == pytest.approx(prim.volume(), rel=0.03)
    # The shape lies wholly inside the bounds, so the grid border must be empty.
    assert not grid.occupancy[0].any() and not grid.occupancy[-1].any()


def test_analytic_containment_agrees_with_trimesh():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.3, 0.3, (8000, 3)) + POSE[:3, 3]
    for prim, mesh in [
        (Primitive.box((0.3, 0.2, 0.15), POSE), trimesh.creation.box((0.3, 0.2, 0.15))),
        (Primitive.sphere(0.12, POSE), trimesh.creation.icosphere(4, 0.12)),
    ]:
        mesh.apply_transform(POSE)
        analytic = prim.contains(pts)
        by_mesh = mesh.contains(pts)
        # Only points within the faceting error of the sphere may disagree.
        assert np.mean(analytic != by_mesh) < 0.002
        assert analytic.sum() > 200
    as_mesh = Primitive.mesh(trimesh.creation.box((0.3, 0.2, 0.15)).vertices,
                             trimesh.creation.box((0.3, 0.2, 0.15)).faces, POSE)
    box = Primitive.box((0.3, 0.2, 0.15), POSE)
    assert np.mean(as_mesh.contains(pts) != box.contains(pts)) < 1e-3


def test_halfspace_and_union():
    ground = Primitive.halfspace(translation([0, 0, 0.1]))
    ball = Primitive.sphere(0.1, translation([0, 0, 0.5]))
    grid = voxelize([ground, ball], [-0.5, -0.5, 0], [0.5, 0.5, 1.0], 0.02, cache_dir=False)
    assert grid.occupancy[:, :, :5].all() and not grid.occupancy[:, :, 5:20].any()
    assert grid.occupied_at(np.array([[0, 0, 0.5], [0, 0, 0.7], [0, 0, 0.05]])).tolist() == [
        True, False, True]


def test_cache_roundtrip_and_key(tmp_path):
    prims = [Primitive.box((0.2, 0.2, 0.2), translation([0.1, 0, 0.2]))]
    grid = voxelize(prims, [-0.5, -0.5, 0], [0.5, 0.5, 0.5], 0.05, cache_dir=tmp_path)
    files = list(tmp_path.glob("scene_*.npz"))
    assert len(files) == 1 and grid.key in files[0].name
    # A second call must come from the file: spoil the file and see it reused.
    spoiled = VoxelGrid(grid.origin, grid.resolution, ~grid.occupancy, grid.key)
    spoiled.save(files[0])
    again = voxelize(prims, [-0.5, -0.5, 0], [0.5, 0.5, 0.5], 0.05, cache_dir=tmp_path)
    assert np.array_equal(again.occupancy, ~grid.occupancy)
    moved = [Primitive.box((0.2, 0.2, 0.2), translation([0.1, 0, 0.21]))]
    assert scene_key(moved, [-0.5, -0.5, 0], [0.5, 0.5, 0.5], 0.05) != grid.key
    assert scene_key(prims, [-0.5, -0.5, 0], [0.5, 0.5, 0.5], 0.04) != grid.key


def straight_ropes(centres, directions, length=0.8):
    t = np.linspace(-0.5, 0.5, 25) * length
    pts = centres[:, None, :] + t[None, :, None] * directions[:, None, :]
    grippers = np.concatenate([pts[:, 0], pts[:, -1]], axis=1)
    return np.concatenate([pts.reshape(len(centres), -1), grippers], axis=1)


def test_crop_is_centred_on_the_rope_centroid():
    spec = rope_domain().crop_spec(size=16, resolution=0.05)
    centre = np.array([0.01, -0.02, 0.4])  # crop voxel centres land on scene voxel centres
    states = straight_ropes(centre[None], np.array([[1.0, 0, 0]]), length=0.68)
    assert np.allclose(crop_centres(states, spec)[0], centre)
    # One occupied scene voxel (much smaller than a crop voxel) must not vanish: it appears,
    # as its volume fraction, in the crop voxel containing it and nowhere else.
    target = centre + np.array([0.125, -0.175, 0.075])
    scene = voxelize([Primitive.sphere(0.006, translation(target))], [-1, -1, 0], [1, 1, 1],
                     0.01, cache_dir=False)
    assert scene.occupancy.sum() == 1
    crops = local_crops(states, spec, scene)
    assert crops.shape == (1, len(CROP_CHANNELS), 16, 16, 16) and crops.dtype == np.float32
    env = np.argwhere(crops[0, 0])
    vc = crop_voxel_centres(centre, spec)
    assert len(env) == 1
    assert np.allclose(vc[tuple(env[0])], target)
    assert crops[0, 0][tuple(env[0])] == pytest.approx(1 / 125)
    # Crop voxel centres are symmetric about the centroid.
    assert np.allclose(vc.reshape(-1, 3).mean(axis=0), centre)
    # The rope along x through the centroid fills one row of voxels, symmetric about the
    # middle; the gripper voxels are its two ends.
    rope = np.argwhere(crops[0, 1])
    assert len(np.unique(rope[:, 1])) == 1 and len(np.unique(rope[:, 2])) == 1
    assert rope[:, 0].min() + rope[:, 0].max() == 15
    assert len(rope) == 14  # 0.68 m over 0.05 m voxels, ends inside voxels 1 and 14
    left, right = np.argwhere(crops[0, 2]), np.argwhere(crops[0, 3])
    assert len(left) == len(right) == 1
    assert left[0, 0] == rope[:, 0].min() and right[0, 0] == rope[:, 0].max()


def test_batched_crops_equal_single_crops_and_clip_outside_scene():
    rng = np.random.default_rng(3)
    spec = rope_domain().crop_spec(size=8, resolution=0.05)
    scene = voxelize([Primitive.box((0.4, 0.4, 0.4), translation([0.3, 0, 0.2]))],
                     [-0.5, -0.5, 0], [0.5, 0.5, 0.6], 0.05, cache_dir=False)
    dirs = rng.normal(size=(6, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    centres = rng.uniform([-0.8, -0.8, -0.2], [0.8, 0.8, 0.8], (6, 3))
    states = straight_ropes(centres, dirs)
    batched = local_crops(states, spec, scene)
    for i in range(6):
        single = local_crops(states[i:i + 1], spec, scene)
        assert np.array_equal(batched[i:i + 1], single)
        # Same resolution: the environment channel is the occupancy at the voxel centres.
        vc = crop_voxel_centres(centres[i], spec)
        assert np.array_equal(batched[i, 0].astype(bool), scene.occupied_at(vc))
    assert batched[:, 0].sum() > 0


def test_crop_environment_holds_the_occupied_volume():
    # A box inside the crop: the environment channel sums to its volume in crop voxels,
    # although the scene grid is 5x finer than the crop.
    spec = rope_domain().crop_spec(size=16, resolution=0.05)
    box = Primitive.box((0.2, 0.3, 0.1), rotation_pose([0.1, 0.0, 0.4], [0, 0, 1], 0.3))
    scene = voxelize([box], [-1, -1, 0], [1, 1, 1], 0.01, cache_dir=False)
    states = straight_ropes(np.array([[0.0, 0.05, 0.45]]), np.array([[1.0, 0, 0]]))
    crops = local_crops(states, spec, scene)
    assert crops[0, 0].max() == pytest.approx(1.0)
    assert crops[0, 0].sum() * spec.resolution ** 3 == pytest.approx(box.volume(), rel=0.05)


def test_patch_layout_orders_voxels_patch_by_patch():
    from focus_drake.voxels.patches import PatchLayout, patch_crops

    rng = np.random.default_rng(7)
    spec = rope_domain().crop_spec(size=16, resolution=0.05)
    scene = voxelize([Primitive.sphere(0.25, translation([0.1, 0.0, 0.4]))],
                     [-1, -1, 0], [1, 1, 1], 0.025, cache_dir=False)
    dirs = rng.normal(size=(3, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    states = straight_ropes(rng.uniform(0.0, 0.4, (3, 3)), dirs)
    plain = local_crops(states, spec, scene)
    layout = PatchLayout(16, (2, 4))
    patched = patch_crops(states, spec, scene, layout)
    assert patched.shape == (3, 4096, 4)
    # The first 64 voxels are the finest 4x4x4 patch at the corner, x slowest.
    first = patched[:, :64].reshape(3, 4, 4, 4, 4).transpose(0, 4, 1, 2, 3)
    assert np.array_equal(first, plain[:, :, :4, :4, :4])
    # The second patch is its neighbour along z, the ninth the next 4x4x4 cell along x
    # after the 2x2x2 block of the middle level.
    second = patched[:, 64:128].reshape(3, 4, 4, 4, 4).transpose(0, 4, 1, 2, 3)
    assert np.array_equal(second, plain[:, :, :4, :4, 4:8])
    ninth = patched[:, 8 * 64:9 * 64].reshape(3, 4, 4, 4, 4).transpose(0, 4, 1, 2, 3)
    assert np.array_equal(ninth, plain[:, :, :4, :4, 8:12])
    # Same multiset of values per channel: a permutation.
    assert np.array_equal(np.sort(patched, axis=1), np.sort(plain.reshape(3, 4, -1).transpose(
        0, 2, 1), axis=1))
    assert plain[:, 0].sum() > 0 and plain[:, 1].sum() > 0
    with pytest.raises(ValueError, match="divisible"):
        PatchLayout(12, (2, 4))
