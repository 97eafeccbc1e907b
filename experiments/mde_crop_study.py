"""The MDE's crop and output layer: cost per edge and error near surfaces (issue 25, item 3).

    focus-drake collect --scenario target_rope --trajectories 16 --actions 50 --seed 7 --out runs/tgt
    python experiments/mde_crop_study.py --data runs/tgt

For each crop (``--crops``, ``SIZExRESOLUTION``) an MDE is trained from scratch on open-loop
labels (:func:`focus_drake.learning.mde.dataset.open_loop_dataset`) of the source model along the
first trajectories of ``--data`` and tested on the last ``--test-trajectories``; its error is
reported by the clearance of the observed rope (the smallest distance of a rope point to an
occupied voxel of the scene grid, a Euclidean distance transform): below 3 cm, 3-10 cm and
from 10 cm. Then its cost: ``predict_error`` edges/s on one thread, for calls as the planner
makes them (480 edges from 16 distinct start states: 16 extensions' lazily checked
candidates) and for 480 edges with 480 distinct starts (one candidate per extension).
Finally the output layers (``--outputs``) are compared on the first crop of ``--compare-crop``.

Prints ``name value`` lines at the end (``crop_<size>_<mm>mm_...``, ``output_<name>_...``),
after the load average at the start and end.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def clearance(scene, states, num_points: int) -> np.ndarray:
    """Smallest distance (m) of each state's rope points to an occupied scene voxel."""
    from scipy.ndimage import distance_transform_edt

    field = distance_transform_edt(~scene.occupancy) * scene.resolution
    pts = states[:, : 3 * num_points].reshape(-1, 3)
    idx = np.floor((pts - scene.origin) / scene.resolution).astype(int)
    idx = np.clip(idx, 0, np.asarray(scene.shape) - 1)
    return field[idx[:, 0], idx[:, 1], idx[:, 2]].reshape(len(states), num_points).min(axis=1)


BINS = ((0.0, 0.03, "below_3cm"), (0.03, 0.10, "3_to_10cm"), (0.10, np.inf, "from_10cm"))


def errors_by_clearance(pred, labels, gap, d_max) -> dict:
    out = {}
    for lo, hi, name in BINS:
        sel = (gap >= lo) & (gap < hi)
        if not sel.any():
            continue
        acc = None
        if np.any(labels[sel] < d_max):
            acc = float(np.mean((pred[sel] < d_max) == (labels[sel] < d_max)))
        out[name] = {"edges": int(sel.sum()), "mae": float(np.mean(np.abs(pred[sel] - labels[sel]))),
                     "mean_predicted": float(pred[sel].mean()), "mean_label": float(labels[sel].mean()),
                     "accuracy_at_d_max": acc,
                     "predicted_below_d_max": float(np.mean(pred[sel] < d_max)),
                     "labels_below_d_max": float(np.mean(labels[sel] < d_max))}
    return out


def synthetic_problem(scene, fine, domain, rng, n: int, d_max: float):
    """Straight 0.6 m ropes placed in the scene, a third each with clearance below 3 cm,
    3-10 cm and from 10 cm (none penetrating), whose label depends on the clearance alone:
    0.005 + 0.1 exp(-c / 0.0286), which crosses ``d_max`` = 0.04 at c = 3 cm. Clearance ``c``
    from ``fine`` (a finer grid of the same scene than the MDE's ``scene``)."""
    from scipy.ndimage import distance_transform_edt

    from focus_drake.learning.mde.dataset import MDEDataset

    field = distance_transform_edt(~fine.occupancy) * fine.resolution
    lo, hi = scene.origin + 0.3, scene.upper - 0.3
    want = {name: n // 3 for _, _, name in BINS}
    rows, gaps = [], []
    n_points, r = domain.num_points, domain.rope_dim
    t = np.linspace(-0.3, 0.3, n_points)
    while any(v > 0 for v in want.values()):
        m = 4096
        dirs = rng.normal(size=(m, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        centres = rng.uniform(lo, hi, (m, 3))
        pts = centres[:, None] + t[None, :, None] * dirs[:, None]
        idx = np.clip(np.floor((pts - fine.origin) / fine.resolution).astype(int), 0,
                      np.asarray(fine.shape) - 1)
        c = field[idx[..., 0], idx[..., 1], idx[..., 2]].min(axis=1)
        for k in np.flatnonzero(c > 0.01):  # the rope's radius: no penetration
            for a, b, name in BINS:
                if a <= c[k] < b and want[name] > 0:
                    want[name] -= 1
                    rows.append(np.concatenate([pts[k].reshape(r), pts[k, 0], pts[k, -1]]))
                    gaps.append(c[k])
    states = np.array(rows)
    gaps = np.array(gaps)
    actions = states[:, r:r + 6] + rng.uniform(-0.05, 0.05, (len(states), 6))
    delta = actions - states[:, r:r + 6]
    pred = states.copy()
    pred[:, :r] += np.tile((delta[:, :3] + delta[:, 3:]) / 2, n_points)
    pred[:, r:r + 6] = actions
    labels = 0.005 + 0.1 * np.exp(-gaps / 0.0286)
    order = rng.permutation(len(states))
    ds = MDEDataset(states, actions, pred, pred, labels, domain)
    return ds.subset(order), gaps[order]


def planner_calls(ds, rng, starts: int, edges: int):
    """(states, actions, predicted, previous) of ``edges`` edges from ``starts`` distinct start
    states, each start's edges consecutive (as the planner's candidates of one extension)."""
    pick = rng.choice(len(ds), size=starts, replace=len(ds) < starts)
    rows = np.repeat(pick, edges // starts)
    other = rng.choice(len(ds), size=rows.size)
    return (ds.states[rows], ds.actions[other], ds.predicted_next[other], ds.previous_errors[other])


def time_calls(mde, batch, repeats: int) -> float:
    mde.predict_error(*batch[:3], previous_errors=batch[3])  # warm: tables, kernels
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        mde.predict_error(*batch[:3], previous_errors=batch[3])
        times.append(time.perf_counter() - t0)
    return len(batch[0]) / float(np.median(times))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", help="target dataset folder (focus-drake collect)")
    p.add_argument("--model", default="source_rope", help="dynamics checkpoint or shipped name")
    p.add_argument("--scenario", default="target_rope", help="scene whose voxels the MDE sees")
    p.add_argument("--crops", default="16x0.05,32x0.025,40x0.02")
    p.add_argument("--outputs", default="softplus,linear")
    p.add_argument("--compare-crop", default="32x0.025", help="crop of the output comparison")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--test-trajectories", type=int, default=4)
    p.add_argument("--max-error", type=float, default=0.15,
                   help="an open-loop rollout restarts where its error exceeds this (m)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--synthetic", type=int, default=0,
                   help="instead of --data: this many synthetic edges whose error depends on the "
                        "clearance alone (a quarter held out; see synthetic_problem)")
    args = p.parse_args(argv)

    import torch

    from focus_drake.domains.registry import make_environment
    from focus_drake.data import list_trajectories, load_trajectory, trajectories_to_transitions
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.learning.mde.config import MDEConfig, patch_levels_for
    from focus_drake.learning.mde.estimator import ModelDeviationEstimator
    from focus_drake.learning.mde.dataset import open_loop_dataset
    from focus_drake.learning.thresholds import model_d_max
    from focus_drake.paths import resolve_model_path
    from focus_drake.threads import use_thread_policy
    from focus_drake.voxels.crops import CropSpec

    use_thread_policy(1)
    torch.set_num_threads(1)
    load_start = os.getloadavg()[0]
    model = load_dynamics(resolve_model_path(args.model), None)
    domain = model.domain
    d_max = model_d_max(model, domain)
    env = make_environment(args.scenario)
    scene = env.scene_voxels()
    spec0 = CropSpec.for_state_dim(domain.state_dim)
    if args.synthetic:
        from focus_drake.scene_geometry import voxelize_plant

        st = env.station
        fine = voxelize_plant(st.plant, st.scene_graph, scene.origin, scene.upper, 0.01,
                              include_halfspaces=False)
        d_max = 0.04
        ds, gaps = synthetic_problem(scene, fine, domain, np.random.default_rng(1), args.synthetic,
                                     d_max)
        cut = len(ds) * 3 // 4
        train_ds, test_ds, gap = ds.subset(np.arange(cut)), ds.subset(np.arange(cut, len(ds))), gaps[cut:]
    else:
        if not args.data:
            p.error("give --data or --synthetic")
        # The trajectory files as they are (a collection still running is read too).
        tr = trajectories_to_transitions([load_trajectory(q) for q in list_trajectories(args.data)])
        trajs = np.unique(tr.trajectory)
        test_mask = np.isin(tr.trajectory, trajs[-args.test_trajectories:])
        train_ds, _ = open_loop_dataset(tr.subset(~test_mask), domain, model.predict, args.max_error)
        test_tr = tr.subset(test_mask)
        test_ds, info = open_loop_dataset(test_tr, domain, model.predict, args.max_error)
        gap = clearance(scene, test_tr.next_states[info["rows"]], spec0.num_points)
    print(f"train edges {len(train_ds)}, test edges {len(test_ds)}, d_max {d_max:.3f}, test label "
          f"median {np.median(test_ds.labels):.3f}, below d_max {np.mean(test_ds.labels < d_max):.2f}, "
          f"test clearance below 3 cm {np.mean(gap < 0.03):.2f}")
    rng = np.random.default_rng(0)
    calls = {"16_starts": planner_calls(test_ds, rng, 16, 480),
             "480_starts": planner_calls(test_ds, rng, 480, 480)}
    figures = []

    def build(crop: str, output: str):
        size, res = crop.split("x")
        size, res = int(size), float(res)
        spec = CropSpec.for_state_dim(domain.state_dim, size=size, resolution=res,
                                      env_oversample=CropSpec.oversample_for(res))
        cfg = MDEConfig(previous_error_input=True, output=output, patch_levels=patch_levels_for(size))
        return ModelDeviationEstimator(domain, cfg, spec, scene=scene, seed=0), size, res

    def evaluate(mde, tag):
        t0 = time.perf_counter()
        mde.train(train_ds, epochs=args.epochs, seed=0, from_scratch=True)
        train_s = time.perf_counter() - t0
        pred = mde.predict_on(test_ds)
        by = errors_by_clearance(pred, test_ds.labels, gap, d_max)
        print(tag, f"train {train_s:.0f} s", {k: {kk: (round(vv, 4) if isinstance(vv, float) else vv)
                                                   for kk, vv in v.items()} for k, v in by.items()})
        figures.append((f"{tag}_train_seconds", train_s))
        figures.append((f"{tag}_mae_all", float(np.mean(np.abs(pred - test_ds.labels)))))
        figures.append((f"{tag}_ratio_of_means", float(pred.mean() / test_ds.labels.mean())))
        for name, v in by.items():
            figures.append((f"{tag}_mae_{name}", v["mae"]))
            figures.append((f"{tag}_mean_predicted_{name}", v["mean_predicted"]))
            figures.append((f"{tag}_mean_label_{name}", v["mean_label"]))
            figures.append((f"{tag}_predicted_below_d_max_{name}", v["predicted_below_d_max"]))
            figures.append((f"{tag}_labels_below_d_max_{name}", v["labels_below_d_max"]))
            if v["accuracy_at_d_max"] is not None:
                figures.append((f"{tag}_accuracy_at_d_max_{name}", v["accuracy_at_d_max"]))
        return pred

    for crop in args.crops.split(","):
        mde, size, res = build(crop, "softplus")
        tag = f"crop_{size}_{round(res * 1000)}mm"
        for call, batch in calls.items():
            figures.append((f"{tag}_edges_per_s_{call}", time_calls(mde, batch, args.repeats)))
        evaluate(mde, tag)
    for output in args.outputs.split(","):
        if output == "softplus" and args.compare_crop in args.crops.split(","):
            continue  # trained above (same seed, same data): its figures are the crop's
        mde, _, _ = build(args.compare_crop, output)
        evaluate(mde, f"output_{output}")
    figures.append(("load_average_1min", load_start))
    figures.append(("load_average_1min_end", os.getloadavg()[0]))
    for name, value in figures:
        print(name, f"{value:.6g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
