"""Wall time per iteration of the online loop, by phase, with 1 and with 2 episode workers.

    .venv/bin/python benchmarks/online_speed.py [--model source_rope] [--iterations 3]
        [--episodes 10] [--method focus] [--workers 1,2] [--async] [--keep DIR]

Runs the same short online run (target scene, from a pre-trained model; exits non-zero with one
line if there is none) once per worker count, each from scratch in a temporary folder, and
prints per worker count N: ``iteration_seconds_wN`` (wall time per iteration: episodes plus
fine-tuning), ``episodes_per_s_wN``, ``sim_seconds_wN``, ``planning_seconds_wN`` (summed over
the iteration's episodes, whichever process ran them), ``finetune_seconds_wN`` and
``full_run_minutes_estimate_wN`` (20 iterations x 10 episodes: the episodes at the measured
wall-clock rate, fine-tuning scaled linearly with the data, as it trains on all data so far),
``run_minutes_wN`` (this run's wall time) and ``run_cpu_minutes_wN`` (the CPU time of this
process and its episode workers: on a shared machine the figure closest to one free core),
then ``workers_speedup`` (episodes/s of the largest worker count over the first's). The runs
are the same runs (same data for any number of workers), so only the wall time differs.
Before those lines it prints, per iteration k, ``finetune_seconds_it<k>_wN`` (that iteration's
whole fine-tune: dynamics and MDE) and ``dynamics_finetune_seconds_it<k>_wN``.

``--keep DIR`` runs in ``DIR/run_wN`` (DIR must not exist yet; it is created and kept, so the
run's episode and iteration records can be read afterwards) instead of a temporary folder that
is deleted at the end.

The default shape is the study's per iteration (10 episodes; 3 iterations). For N > 1 it also
prints ``worker_startup_seconds_wN`` (a pool of N workers started and every worker's scene
built, measured separately before the run) and, for information, ``workers_speedup_steady``
(the same ratio with that start-up taken off the multi-worker episode time: a full run pays it
once, this short one over-weights it). ``workers_speedup`` (start-up included) is the figure
the issue's target is judged on (docs/online.md).
"""

import argparse
import contextlib
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")


def _wait(seconds: float) -> int:
    time.sleep(seconds)
    return os.getpid()


def pool_startup_seconds(workers: int, scenario: str) -> float:
    """Wall time until a pool of ``workers`` has built its scenes (a job per worker that
    sleeps 0.5 s, taken off the result; each worker's first job waits for its initialiser)."""
    from focus_drake.runs.online.workers import EpisodePool

    t0 = time.perf_counter()
    pool = EpisodePool(workers, scenario)
    try:
        pids = set(pool._pool.map(_wait, [0.5] * workers, chunksize=1))
    finally:
        pool.close()
    elapsed = time.perf_counter() - t0 - 0.5
    if len(pids) < workers:  # one worker took two jobs: its sleep counted twice
        elapsed -= 0.5 * (workers - len(pids))
    return max(elapsed, 0.0)


def _cpu_seconds() -> float:
    """CPU seconds of this process and of its finished children (the episode workers)."""
    own = time.process_time()
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own + children.ru_utime + children.ru_stime


def measure(args, workers: int, tmp: Path) -> dict:
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.loop import OnlineRun

    cfg = OnlineConfig(method=args.method, scenario=args.scenario, pretrained=args.model,
                       iterations=args.iterations, episodes_per_iteration=args.episodes,
                       async_finetune=args.async_finetune, seed=args.seed)
    run_dir = tmp / f"run_w{workers}"
    t0, c0 = time.perf_counter(), _cpu_seconds()
    OnlineRun(run_dir, cfg).run(progress=False, workers=workers)
    total, cpu = time.perf_counter() - t0, _cpu_seconds() - c0
    rows = [json.loads(f.read_text()) for f in sorted((run_dir / "episodes").glob("*.json"))]
    its = [json.loads(f.read_text()) for f in sorted((run_dir / "iterations").glob("*.json"))]
    its.sort(key=lambda i: i["iteration"])
    finetune = sum(i["seconds"] for i in its)
    episode_wall = max(total - finetune, 1e-9)  # fine-tuning runs in this process, in between
    n = args.iterations
    transitions = sum(r["transitions"] for r in rows)
    # 20 x 10: episodes at the measured wall-clock rate; fine-tuning ~ proportional to the data.
    ft_per_transition = sum(i["seconds"] / max(i["transitions"], 1) for i in its) / len(its)
    per_iteration_data = transitions / n * (10 / args.episodes)
    per_episode_wall = episode_wall / len(rows)
    est = 20 * 10 * per_episode_wall + sum(ft_per_transition * per_iteration_data * (k + 1)
                                           for k in range(20))
    return {
        "workers": workers, "total": total, "cpu": cpu, "episodes": len(rows), "transitions": transitions,
        "iteration_seconds": total / n, "episodes_per_s": len(rows) / episode_wall,
        "sim_seconds": sum(r["sim_seconds"] for r in rows) / n,
        "planning_seconds": sum(r["planning_seconds"] for r in rows) / n,
        "finetune_seconds": finetune / n, "full_run_minutes_estimate": est / 60,
        "success": sum(r["success"] for r in rows) / len(rows),
        "per_iteration": [(i["iteration"], i["seconds"], i.get("dynamics_budget", {}).get("seconds", 0.0))
                          for i in its],
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default="source_rope",
                   help="pre-trained dynamics checkpoint or shipped name (default source_rope)")
    p.add_argument("--scenario", default="target_rope_bay2")
    p.add_argument("--method", default="focus")
    p.add_argument("--iterations", type=int, default=3)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--workers", default="1,2", help="worker counts to compare (default 1,2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--async", dest="async_finetune", action="store_true",
                   help="fine-tune in a background process while the next episodes run")
    p.add_argument("--keep", default=None, metavar="DIR",
                   help="run in DIR/run_wN and keep it (DIR must not exist); default a temporary folder")
    args = p.parse_args()
    from focus_drake.paths import resolve_model_path
    from focus_drake.threads import use_thread_policy

    try:
        args.model = str(resolve_model_path(args.model))
        counts = [int(w) for w in args.workers.split(",") if w.strip()]
        if not counts or min(counts) < 1:
            raise ValueError(f"--workers: need counts >= 1, got '{args.workers}'")
        if args.keep and Path(args.keep).exists():
            raise ValueError(f"--keep: {args.keep} exists; give a new folder (nothing is overwritten)")
    except (FileNotFoundError, ValueError) as err:
        print(f"online_speed: cannot run: {err}", file=sys.stderr)
        return 2
    use_thread_policy(1)
    load = os.getloadavg()
    print(f"{args.iterations} iterations x {args.episodes} episodes ({args.method}, "
          f"{args.scenario}, async {args.async_finetune}), model {args.model}; load average "
          f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (2 cores)")
    results = []
    startup = {w: pool_startup_seconds(w, args.scenario) for w in counts if w > 1}
    for w, sec in startup.items():
        print(f"  pool of {w} workers started (scenes built) in {sec:.1f} s", flush=True)
    with contextlib.ExitStack() as stack:
        if args.keep:
            tmp = Path(args.keep)
            tmp.mkdir(parents=True)
        else:
            tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="online_speed_")))
        for w in counts:
            r = measure(args, w, tmp)
            results.append(r)
            print(f"  {w} worker(s): {r['total']:.1f} s, {r['episodes']} episodes, "
                  f"{r['transitions']} transitions, success {r['success']:.2f}, load average "
                  f"{os.getloadavg()[0]:.2f}", flush=True)
    if args.keep:
        print(f"  run folders kept in {args.keep}")
    for r in results:
        w = r["workers"]
        for k, seconds, dynamics in r["per_iteration"]:
            print(f"finetune_seconds_it{k}_w{w} {seconds:.1f}")
            print(f"dynamics_finetune_seconds_it{k}_w{w} {dynamics:.1f}")
    for r in results:
        w = r["workers"]
        for key in ("iteration_seconds", "episodes_per_s", "sim_seconds", "planning_seconds",
                    "finetune_seconds", "full_run_minutes_estimate"):
            print(f"{key}_w{w} {r[key]:.{3 if key == 'episodes_per_s' else 1}f}")
        print(f"run_minutes_w{w} {r['total'] / 60:.1f}")
        print(f"run_cpu_minutes_w{w} {r['cpu'] / 60:.1f}")
    for w, sec in startup.items():
        print(f"worker_startup_seconds_w{w} {sec:.1f}")
    if len(results) > 1:
        first, last = results[0], results[-1]
        print(f"workers_speedup {last['episodes_per_s'] / first['episodes_per_s']:.2f}")
        if last["workers"] in startup:
            steady = last["episodes"] / max(last["episodes"] / last["episodes_per_s"]
                                            - startup[last["workers"]], 1e-9)
            print(f"workers_speedup_steady {steady / first['episodes_per_s']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
