"""MDE throughput: batched edges/s, end to end (crop construction + features + forward pass).

An "edge" is one (state, action, predicted next state) triple, as the planner asks for per
candidate transition. The scene is an engine-bay-sized box world voxelised at 1 cm; the crops
use the rope domain's CropSpec. The default inference path (precomputed environment share of the
first layer, sparse rope and grippers) is compared with dense crops in the same run, and its
two backends with each other: ``numba`` (the default, compiled kernels) and ``numpy`` (the
reference), timed alternately so that both see the same load, for calls of ``--call-edges``
edges (480: about what the planner's lazy scoring asks per call) and of ``--edges`` edges.

Prints ``name value`` lines at the end: the load average (``load_average_1min`` at the start,
``load_average_1min_end``), ``mde_first_compiled_call_seconds`` (the first call of the numba
backend in this process: numba's import plus its on-disk cache, or the compilation when there
is none), for each call size ``mde_edges_per_s_{numba,numpy}_<edges>`` (end to end),
``mde_inputs_edges_per_s_{numba,numpy}_<edges>`` (the inputs alone: features and first-layer
pre-activation) and their ``..._numba_vs_numpy_ratio_<edges>``, then ``mde_edges_per_s N``
(median, default path, inference batch 1024, ``--edges`` edges) and ``mde_crop_voxels N``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import torch


def rope_states(rng, n, domain):
    """``n`` random straight-ish ropes of the rope ``domain``'s point count, as states."""
    k = domain.num_points
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    centres = rng.uniform([-0.3, -0.3, 0.2], [0.3, 0.3, 0.6], (n, 3))
    t = np.linspace(-0.35, 0.35, k)
    pts = centres[:, None] + t[None, :, None] * dirs[:, None] + rng.normal(0, 0.01, (n, k, 3))
    return np.concatenate([pts.reshape(n, 3 * k), pts[:, 0], pts[:, -1]], axis=1)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--edges", type=int, default=8192, help="edges per timed call")
    parser.add_argument("--call-edges", type=int, default=480,
                        help="edges per call of the backend comparison's small calls (480: the "
                             "planner's typical lazy-scoring call)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads (1: small batched ops on a shared 2-core machine "
                             "run several times faster than with 2)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    from focus_drake.domains.base import get_domain
    from focus_drake.learning.mde.config import MDEConfig
    from focus_drake.learning.mde.estimator import ModelDeviationEstimator
    from focus_drake.voxels.primitives import Primitive, translation
    from focus_drake.voxels.patches import local_crops
    from focus_drake.voxels.grid import voxelize

    rng = np.random.default_rng(0)
    scene_prims = [Primitive.box((0.6, 0.4, 0.3), translation([0.0, 0.0, 0.15])),
                   Primitive.cylinder(0.04, 0.8, translation([0.3, 0.2, 0.4])),
                   Primitive.sphere(0.1, translation([-0.3, -0.2, 0.5])),
                   Primitive.halfspace(translation([0.0, 0.0, 0.0]))]
    t0 = time.perf_counter()
    scene = voxelize(scene_prims, [-1.0, -1.0, -0.1], [1.0, 1.0, 1.2], 0.01, cache_dir=False)
    print(f"scene grid {scene.shape} at {scene.resolution} m voxelised in "
          f"{1e3 * (time.perf_counter() - t0):.1f} ms")

    load_start = os.getloadavg()
    domain = get_domain("rope")
    spec = domain.crop_spec()
    mde = ModelDeviationEstimator(domain, MDEConfig(), spec, scene)
    n = args.edges
    r = domain.rope_dim
    states = rope_states(rng, n, domain)
    actions = states[:, r:r + 6] + rng.uniform(-0.1, 0.1, (n, 6))
    predicted = states + rng.normal(0, 0.01, states.shape)
    mde.inference_backend = "numpy"
    mde.predict_error(states[:8], actions[:8], predicted[:8])  # builds the environment table
    mde.inference_backend = "numba"
    t0 = time.perf_counter()
    mde.predict_error(states[:8], actions[:8], predicted[:8])
    first_call = time.perf_counter() - t0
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
    lines = compare_backends(mde, states, actions, predicted, (args.call_edges, n),
                             max(args.repeats, 3))
    print(f"load_average_1min {load_start[0]:.2f}")
    print(f"load_average_1min_end {os.getloadavg()[0]:.2f}")
    print(f"mde_first_compiled_call_seconds {first_call:.3f}")
    for name, value in lines:
        print(f"{name} {value}")
    print(f"mde_edges_per_s {med:.0f}")
    print(f"mde_crop_voxels {spec.num_voxels}")
    return 0


def compare_backends(mde, states, actions, predicted, sizes, repeats):
    """The numba and the numpy backend alternately, per call size: end to end and the inputs
    alone. Returns (name, value) pairs; prints a readable line per size."""
    lines = []
    for size in sizes:
        size = min(int(size), len(states))
        # Calls of `size` edges over different states, as the planner makes them.
        starts = list(range(0, len(states) - size + 1, size)) or [0]
        calls = [(states[i:i + size], actions[i:i + size], predicted[i:i + size])
                 for i in starts][:8]
        rates = {}
        for what in ("end", "inputs"):
            times = {"numba": [], "numpy": []}
            for _ in range(repeats * 2):
                for backend in ("numba", "numpy"):
                    mde.inference_backend = backend
                    t = time.perf_counter()
                    for s, a, p in calls:
                        if what == "end":
                            mde.predict_error(s, a, p)
                        else:
                            mde._inputs(s, a, p, sparse=True)
                    times[backend].append(time.perf_counter() - t)
            edges = size * len(calls)
            for backend, ts in times.items():
                rates[what, backend] = edges / float(np.median(ts))
        mde.inference_backend = "numba"
        for what, prefix in (("end", "mde_edges_per_s"), ("inputs", "mde_inputs_edges_per_s")):
            ratio = rates[what, "numba"] / rates[what, "numpy"]
            lines += [(f"{prefix}_numba_{size}", f"{rates[what, 'numba']:.0f}"),
                      (f"{prefix}_numpy_{size}", f"{rates[what, 'numpy']:.0f}"),
                      (f"{prefix}_numba_vs_numpy_ratio_{size}", f"{ratio:.2f}")]
        print(f"backends, calls of {size} edges (medians): end to end numba "
              f"{rates['end', 'numba']:,.0f} vs numpy {rates['end', 'numpy']:,.0f} edges/s "
              f"({rates['end', 'numba'] / rates['end', 'numpy']:.2f}x); inputs alone numba "
              f"{rates['inputs', 'numba']:,.0f} vs numpy {rates['inputs', 'numpy']:,.0f} "
              f"({rates['inputs', 'numba'] / rates['inputs', 'numpy']:.2f}x)")
    return lines


if __name__ == "__main__":
    sys.exit(main())
