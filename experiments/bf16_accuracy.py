"""bf16 against fp32 inference: what the planner's decisions lose (issue 31, item 1).

    focus-drake collect --scenario target_rope_soft --trajectories 6 --seed 731 --out /tmp/heldout
    python experiments/bf16_accuracy.py --data /tmp/heldout --out docs/results/bf16/accuracy.json

Same weights, one torch thread, fp32 and bf16 layers (``inference_precision``; normalisation,
frames and outputs stay float32). For the shipped source model and both benchmark pairs
(models/benchmark) it measures, in the thresholds' unit (``domain.distance``, the L2 norm of the
rope points' difference, m):

* dynamics: the distance between the bf16 and the fp32 prediction on held-out target
  transitions (``--data``), its distribution, against gamma and d_max, and the FOCUS mask
  (error < gamma) decisions that flip;
* MDE: |d_hat bf16 - d_hat fp32| and the share of accept/reject decisions at d_max that flip,
  on the held-out transitions and on the candidate edges the planner actually scores (recorded
  from fp32 plans of the engine-bay tasks), with the MDE alone in bf16 and with both models;
* plans: the engine-bay tasks of ``target_rope_soft`` planned with the pair's settings, the time
  limit lifted so that the 1,600-extension budget (not the clock: emulated bf16 is slow) ends
  growth, same seeds: goals reached, final distance, and how many plans are identical.

bf16 is measured whether or not the CPU has native bf16: without it torch emulates the same
rounding (the numbers are those of native bf16 up to summation order), only slower. The JSON
records the CPU's bf16 flags.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

PAIRS = {"phi_const_it7": ("phi_const_it7_dynamics.pt", "phi_const_it7_mde.pt"),
         "focus_it7": ("focus_it7_dynamics.pt", "focus_it7_mde.pt")}
SCENARIO = "target_rope_soft"


def stats(x) -> dict:
    x = np.asarray(x, dtype=float)
    return {"n": int(x.size), "mean": float(x.mean()), "median": float(np.median(x)),
            "p90": float(np.quantile(x, 0.9)), "p99": float(np.quantile(x, 0.99)),
            "max": float(x.max())}


def flips(a, b, threshold) -> dict:
    a, b = np.asarray(a) < threshold, np.asarray(b) < threshold
    return {"share": float(np.mean(a != b)), "count": int(np.sum(a != b)), "n": int(a.size),
            "accept_to_reject": int(np.sum(a & ~b)), "reject_to_accept": int(np.sum(~a & b)),
            "accepted_fp32": float(np.mean(a))}


def with_precision(model, precision):
    model.inference_precision = precision
    return model


def dynamics_block(dyn, tr, domain, gamma, d_max) -> dict:
    p32 = with_precision(dyn, "fp32").predict(tr.states, tr.actions)
    p16 = with_precision(dyn, "bf16").predict(tr.states, tr.actions)
    with_precision(dyn, "fp32")
    diff = domain.distance(p16, p32)
    e32 = domain.distance(p32, tr.next_states)
    e16 = domain.distance(p16, tr.next_states)
    return {"bf16_vs_fp32_distance": stats(diff),
            "bf16_vs_fp32_distance_over_gamma": float(np.median(diff) / gamma),
            "share_above_0.1_d_max": float(np.mean(diff > 0.1 * d_max)),
            "fp32_model_error": stats(e32),
            "model_error_change": stats(np.abs(e16 - e32)),
            "focus_mask_flips_at_gamma": flips(e32, e16, gamma)}, p32, p16


def mde_block(mde, states, actions, p32, p16, d_max, previous=None) -> dict:
    kw = {} if previous is None else {"previous_errors": previous}
    d32 = with_precision(mde, "fp32").predict_error(states, actions, p32, **kw)
    d16_mde = with_precision(mde, "bf16").predict_error(states, actions, p32, **kw)
    out = {"mde_only_bf16": {"abs_change": stats(np.abs(d16_mde - d32)),
                             "flips_at_d_max": flips(d32, d16_mde, d_max)}}
    if p16 is not None:
        d16 = mde.predict_error(states, actions, p16, **kw)
        out["both_bf16"] = {"abs_change": stats(np.abs(d16 - d32)),
                            "flips_at_d_max": flips(d32, d16, d_max)}
    with_precision(mde, "fp32")
    out["fp32_d_hat"] = stats(d32)
    return out


class RecordingMDE:
    """Keeps a sample of the edges the planner scores (states, actions, predicted next)."""

    def __init__(self, inner, keep_per_call: int, rng):
        self.inner, self.keep, self.rng = inner, keep_per_call, rng
        self.rows = []
        self.uses_previous_error = inner.uses_previous_error

    def predict_error(self, states, actions, next_states, previous_errors=None):
        n = len(states)
        pick = self.rng.choice(n, size=min(n, self.keep), replace=False)
        prev = None if previous_errors is None else np.asarray(previous_errors)[pick]
        self.rows.append((np.asarray(states)[pick], np.asarray(actions)[pick],
                          np.asarray(next_states)[pick], prev))
        return self.inner.predict_error(states, actions, next_states, previous_errors)

    def edges(self):
        s, a, p, prev = (list(x) for x in zip(*self.rows))
        prev = None if any(x is None for x in prev) else np.concatenate(prev)
        return np.concatenate(s), np.concatenate(a), np.concatenate(p), prev


def plan_tasks(env, tasks, dyn, mde, config, seed, precision_dyn, precision_mde):
    from focus_drake.planning.rrt import plan

    with_precision(dyn, precision_dyn)
    if mde is not None and hasattr(mde, "inference_precision"):
        with_precision(mde, precision_mde)
    problem = env.planning_problem()
    out = []
    for g, task in enumerate(tasks):
        start = env.reset_to_task(task)
        t0 = time.perf_counter()
        p = plan(start, np.asarray(task.goal, float), dyn, mde, problem.feasible,
                 problem.sample_actions, env.domain, config, np.random.default_rng((seed, g)),
                 projection=problem.projection, sample_target=problem.sample_target,
                 action_norm=problem.action_norm)
        out.append({"reached": bool(p.reached_goal), "goal_distance": float(p.goal_distance),
                    "actions": p.actions, "seconds": time.perf_counter() - t0,
                    "extensions": int(p.stats.extensions)})
    with_precision(dyn, "fp32")
    if mde is not None and hasattr(mde, "inference_precision"):
        with_precision(mde, "fp32")
    return out


def plan_summary(runs, reference) -> dict:
    same = sum(r["actions"].shape == f["actions"].shape and np.array_equal(r["actions"], f["actions"])
               for r, f in zip(runs, reference))
    return {"reached": int(sum(r["reached"] for r in runs)), "tasks": len(runs),
            "goal_distance": [round(r["goal_distance"], 4) for r in runs],
            "median_goal_distance": float(np.median([r["goal_distance"] for r in runs])),
            "identical_plans": int(same), "seconds": round(sum(r["seconds"] for r in runs), 1)}


def model_speed(dyn, mde, tr, seconds=1.5) -> dict:
    """Transitions (edges) per second of the bare networks, fp32 and bf16 alternated, one
    thread, best of 3 (the held-out transitions repeated up to the batch)."""
    out = {}
    for batch in (1, 64, 1024):
        idx = np.arange(batch) % len(tr.states)
        s, a = tr.states[idx], tr.actions[idx]
        best = {"fp32": 0.0, "bf16": 0.0}
        for _ in range(3):
            for precision in ("fp32", "bf16"):
                with_precision(dyn, precision)
                dyn.predict(s, a)
                n, t0 = 0, time.perf_counter()
                while (elapsed := time.perf_counter() - t0) < seconds / 6:
                    dyn.predict(s, a)
                    n += batch
                best[precision] = max(best[precision], n / elapsed)
        out[f"dynamics_batch_{batch}"] = {k: round(v, 1) for k, v in best.items()}
    with_precision(dyn, "fp32")
    # The MDE on 1,024 edges of 16 start states (64 candidates each, as the planner calls it).
    idx = np.repeat(np.arange(16) % len(tr.states), 64)
    s, a = tr.states[idx], tr.actions[idx]
    p = dyn.predict(s, a)
    best = {"fp32": 0.0, "bf16": 0.0}
    for _ in range(3):
        for precision in ("fp32", "bf16"):
            with_precision(mde, precision)
            mde.predict_error(s, a, p)
            n, t0 = 0, time.perf_counter()
            while (elapsed := time.perf_counter() - t0) < seconds / 6:
                mde.predict_error(s, a, p)
                n += len(s)
            best[precision] = max(best[precision], n / elapsed)
    with_precision(mde, "fp32")
    out["mde_edges_batch_1024"] = {k: round(v, 1) for k, v in best.items()}
    # Dense matrix peak: (1024 x 512) @ (512 x 512), GFLOP/s.
    import torch

    best = {"fp32": 0.0, "bf16": 0.0}
    x, w = torch.randn(1024, 512), torch.randn(512, 512)
    for _ in range(3):
        for precision, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
            xd, wd = x.to(dtype), w.to(dtype)
            torch.mm(xd, wd)
            n, t0 = 0, time.perf_counter()
            while (elapsed := time.perf_counter() - t0) < seconds / 6:
                torch.mm(xd, wd)
                n += 1
            best[precision] = max(best[precision], n * 2 * 1024 * 512 * 512 / elapsed / 1e9)
    out["gemm_1024x512x512_gflops"] = {k: round(v, 2) for k, v in best.items()}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, required=True, help="held-out target_rope_soft dataset")
    p.add_argument("--out", type=Path, required=True, help="JSON to write")
    p.add_argument("--pairs", nargs="+", default=sorted(PAIRS), choices=sorted(PAIRS))
    p.add_argument("--tasks", type=int, default=12, help="engine-bay tasks planned (default 12)")
    p.add_argument("--plan-time-limit", type=float, default=600.0,
                   help="per plan (s): high, so that the extension budget ends growth")
    p.add_argument("--no-plans", action="store_true", help="skip the plans (quick run)")
    p.add_argument("--noise-seeds", type=int, nargs="*", default=None,
                   help="only the fp32 plans with these planner seeds, added to --out's JSON as "
                        "plans 'fp32_seed<k>' (the planner's own seed-to-seed spread)")
    p.add_argument("--speed-only", action="store_true",
                   help="only the bare networks' speed, fp32 against bf16 (name value lines)")
    args = p.parse_args(argv)

    from focus_drake.threads import use_thread_policy

    use_thread_policy(1)
    os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")
    from focus_drake.data import load_transitions
    from focus_drake.domains.base import get_domain
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.learning.mde.estimator import ModelDeviationEstimator
    from focus_drake.learning.precision import cpu_bf16_flags
    from focus_drake.learning.thresholds import checkpoint_thresholds
    from focus_drake.paths import models_dir, resolve_model_path
    from focus_drake.planning.rrt import PlannerConfig
    from focus_drake.domains.registry import make_environment

    domain = get_domain("rope")
    tr = load_transitions(args.data)
    load0 = os.getloadavg()
    result = {"data": str(args.data), "transitions": int(len(tr.states)),
              "contact_transitions": int(np.sum(tr.contact)),
              "cpu_bf16_flags": list(cpu_bf16_flags()), "torch_threads": 1,
              "load_average_start": [round(x, 2) for x in load0], "models": {}}
    source = load_dynamics(resolve_model_path("source_rope"), domain)
    th = checkpoint_thresholds(source)
    gamma, d_max = float(th["gamma"]), float(th["d_max"])
    result["gamma"], result["d_max"] = gamma, d_max
    block, _, _ = dynamics_block(source, tr, domain, gamma, d_max)
    result["models"]["source_rope"] = {"dynamics": block}
    env = make_environment(SCENARIO) if args.pairs else None
    tasks = env.tasks()[: args.tasks] if env is not None else []
    if args.noise_seeds:
        previous = json.loads(args.out.read_text())
        folder = Path(models_dir()) / "benchmark"
        for name in args.pairs:
            dyn = load_dynamics(folder / PAIRS[name][0], domain)
            mde = ModelDeviationEstimator.load(folder / PAIRS[name][1], domain)
            mde.set_scene(env.scene_voxels())
            config = PlannerConfig(time_limit_s=args.plan_time_limit, max_extensions=1600,
                                   d_max=d_max, random_accepts=True)
            ref = plan_tasks(env, tasks, dyn, mde, config, 0, "fp32", "fp32")
            plans = previous["models"][name]["plans"]
            for seed in args.noise_seeds:
                runs = plan_tasks(env, tasks, dyn, mde, config, seed, "fp32", "fp32")
                plans[f"fp32_seed{seed}"] = plan_summary(runs, ref)
        previous["load_average_noise_runs"] = [[round(x, 2) for x in load0],
                                               [round(x, 2) for x in os.getloadavg()]]
        args.out.write_text(json.dumps(previous, indent=1) + "\n")
        return 0
    if args.speed_only:
        folder = Path(models_dir()) / "benchmark"
        name = args.pairs[0]
        dyn = load_dynamics(folder / PAIRS[name][0], domain)
        mde = ModelDeviationEstimator.load(folder / PAIRS[name][1], domain)
        mde.set_scene(env.scene_voxels())
        speed = model_speed(dyn, mde, tr)
        result.update(pair=name, speed=speed,
                      load_average_end=[round(x, 2) for x in os.getloadavg()])
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")
        print(f"load average {result['load_average_start']} -> {result['load_average_end']} "
              f"(2 cores); CPU bf16 flags {result['cpu_bf16_flags'] or 'none'}")
        for key, v in speed.items():
            unit = "" if key.startswith("gemm") else "_per_s"
            print(f"{key}_fp32{unit} {v['fp32']}")
            print(f"{key}_bf16{unit} {v['bf16']}")
            print(f"{key}_bf16_vs_fp32_ratio {v['bf16'] / v['fp32']:.3f}")
        return 0
    for name in args.pairs:
        folder = Path(models_dir()) / "benchmark"
        dyn = load_dynamics(folder / PAIRS[name][0], domain)
        mde = ModelDeviationEstimator.load(folder / PAIRS[name][1], domain)
        mde.set_scene(env.scene_voxels())
        entry = {}
        entry["dynamics"], p32, p16 = dynamics_block(dyn, tr, domain, gamma, d_max)
        entry["mde_heldout"] = mde_block(mde, tr.states, tr.actions, p32, p16, d_max)
        config = PlannerConfig(time_limit_s=args.plan_time_limit, max_extensions=1600,
                               d_max=d_max, random_accepts=True)
        # The candidate edges the planner scores (fp32 plans), a sample of each MDE call.
        recorder = RecordingMDE(mde, 64, np.random.default_rng(0))
        fp32_runs = plan_tasks(env, tasks[:4], dyn, recorder, config, 0, "fp32", "fp32")
        s, a, pn, prev = recorder.edges()
        # One-step candidates (the problem's max_steps is 1): the bf16 model's prediction.
        p16_edges = with_precision(dyn, "bf16").predict(s, a)
        with_precision(dyn, "fp32")
        entry["mde_planner_edges"] = mde_block(mde, s, a, pn, p16_edges, d_max, prev)
        entry["mde_planner_edges"]["edges"] = int(len(s))
        entry["mde_planner_edges"]["dynamics_bf16_vs_fp32_distance"] = stats(
            domain.distance(p16_edges, pn))
        del fp32_runs
        if not args.no_plans:
            ref = plan_tasks(env, tasks, dyn, mde, config, 0, "fp32", "fp32")
            mde_only = plan_tasks(env, tasks, dyn, mde, config, 0, "fp32", "bf16")
            both = plan_tasks(env, tasks, dyn, mde, config, 0, "bf16", "bf16")
            entry["plans"] = {"fp32": plan_summary(ref, ref),
                              "mde_bf16": plan_summary(mde_only, ref),
                              "both_bf16": plan_summary(both, ref)}
        result["models"][name] = entry
        print(f"{name}: done ({time.strftime('%H:%M:%S')})", flush=True)
    result["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
