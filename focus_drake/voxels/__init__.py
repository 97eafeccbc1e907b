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

The package, one concept a module (import each name from its module; this file holds none):
``primitives`` (the shapes), ``grid`` (VoxelGrid, voxelize and its disk cache), ``crops``
(CropSpec, crop centres, the scene's padded grid, voxel indices), ``patches`` (crops in patch
order, local_crops). The compiled kernels are :mod:`focus_drake.voxel_kernels`.
"""
