"""MDE throughput: batched edges/s, end to end (crop construction + features + forward pass).

An "edge" is one (state, action, predicted next state) triple, as the planner asks for per
candidate transition. The scene is an engine-bay-sized box world voxelised at 1 cm; the crops
use the default CropSpec. The default inference path (precomputed environment share of the
first layer, sparse rope and grippers) is compared with dense crops in the same run. Prints,
last, ``mde_edges_per_s N`` (median, default path, inference batch 1024) and
``mde_crop_voxels N``.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch


def rope_states(rng, n):
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    centres = rng.uniform([-0.3, -0.3, 0.2], [0.3, 0.3, 0.6], (n, 3))
    t = np.linspace(-0.35, 0.35, 25)
    pts = centres[:, None] + t[None, :, None] * dirs[:, None] + rng.normal(0, 0.01, (n, 25, 3))
    return np.concatenate([pts.reshape(n, 75), pts[:, 0], pts[:, -1]], axis=1)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--edges", type=int, default=8192, help="edges per timed call")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads (1: small batched ops on a shared 2-core machine "
                             "run several times faster than with 2)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    from focus_drake.domains import get_domain
    from focus_drake.learning.mde import MDEConfig, ModelDeviationEstimator
    from focus_drake.voxels import CropSpec, Primitive, local_crops, translation, voxelize

    rng = np.random.default_rng(0)
    scene_prims = [Primitive.box((0.6, 0.4, 0.3), translation([0.0, 0.0, 0.15])),
                   Primitive.cylinder(0.04, 0.8, translation([0.3, 0.2, 0.4])),
                   Primitive.sphere(0.1, translation([-0.3, -0.2, 0.5])),
                   Primitive.halfspace(translation([0.0, 0.0, 0.0]))]
    t0 = time.perf_counter()
    scene = voxelize(scene_prims, [-1.0, -1.0, -0.1], [1.0, 1.0, 1.2], 0.01, cache_dir=False)
    print(f"scene grid {scene.shape} at {scene.resolution} m voxelised in "
          f"{1e3 * (time.perf_counter() - t0):.1f} ms")

    spec = CropSpec()
    mde = ModelDeviationEstimator(get_domain("rope"), MDEConfig(), spec, scene)
    n = args.edges
    states = rope_states(rng, n)
    actions = states[:, 75:81] + rng.uniform(-0.1, 0.1, (n, 6))
    predicted = states + rng.normal(0, 0.01, states.shape)
    out = mde.predict_error(states[:256], actions[:256], predicted[:256])  # warm up
    if not np.all(np.isfinite(out)):
        print("MDE produced non-finite outputs", file=sys.stderr)
        return 1

    def best_rate(fn, count):
        fn()
        times = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        # Shared machine: the fastest repeat is the least disturbed one; report the median too.
        return count / min(times), count / float(np.median(times))

    crop_rate, _ = best_rate(lambda: local_crops(states[:1024], spec, scene), 1024)
    print(f"dense crop construction alone: {crop_rate:,.0f} crops/s (batch 1024)")
    for batch in (1, 32, 256, 1024):
        mde.inference_batch_size = batch
        count = min(n, 32 * batch)
        rate, med = best_rate(lambda: mde.predict_error(states[:count], actions[:count],
                                                        predicted[:count]), count)
        print(f"inference batch {batch:5d}: {rate:,.0f} edges/s best, {med:,.0f} median")
    mde.inference_batch_size = 1024
    # The machine is shared: time the sparse (default) and the dense path alternately, so
    # both see the same load, and report medians.
    sparse_t, dense_t = [], []
    for _ in range(max(args.repeats, 3) * 2):
        for flag, times in ((True, sparse_t), (False, dense_t)):
            mde.sparse_inference = flag
            t = time.perf_counter()
            mde.predict_error(states, actions, predicted)
            times.append(time.perf_counter() - t)
    mde.sparse_inference = True
    med, dense_med = n / float(np.median(sparse_t)), n / float(np.median(dense_t))
    print(f"dense crops + full network: {n / min(dense_t):,.0f} edges/s best, "
          f"{dense_med:,.0f} median")
    print(f"default ({spec.size}^3 crop at {spec.resolution} m, sparse first layer, batch "
          f"1024, {n} edges): {n / min(sparse_t):,.0f} edges/s best, {med:,.0f} median "
          f"({med / dense_med:.1f}x the dense path)")
    print(f"mde_edges_per_s {med:.0f}")
    print(f"mde_crop_voxels {spec.num_voxels}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
