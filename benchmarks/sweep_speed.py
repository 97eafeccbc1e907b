"""Sweep throughput: jobs per hour with the local process pool and with Ray (1 and 2 worker
processes), measured in one run, and the scaling ratios.

    .venv/bin/python benchmarks/sweep_speed.py [--seeds 0-1] [--methods focus,all_data_no_mde]

A job is one tiny online run as a sweep runs it (source_rope scene, a small dynamics model
pre-trained here on 2 random source trajectories, 2 iterations x 2 episodes, extension-limited
planning with 40 extensions, fine-tuning of the dynamics and the MDE after each iteration,
then 1 evaluation episode of the last iteration), including its process start-up (imports,
scene build). Default: 2 methods x 2 seeds = 4 jobs per configuration. Each configuration
runs the same jobs in a fresh folder; the benchmark checks that every configuration produced
the same evaluation results (`results_identical 1`).

Ray runs as a private single-machine instance with N CPUs (one job per CPU, so N worker
processes), inside a private network namespace that holds only loopback: the script re-runs
itself under `unshare -n` (`unshare -r -n` when not root). Prints `local_1_jobs_per_hour`,
`local_2_jobs_per_hour`, `ray_1_jobs_per_hour`, `ray_2_jobs_per_hour`,
`ray_scaling_2_over_1`, `local_scaling_2_over_1`, `ray_2_over_local_2` and the machine's
load average at the start (`load_1min`). Two cores and other work on the machine bound the
scaling; a cluster of N machines scales by N at best.
"""

import argparse
import json
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")
os.environ.setdefault("OMP_NUM_THREADS", "1")
TIMING_KEYS = {"planning_seconds", "sim_seconds", "episode_seconds", "seconds"}


def in_private_netns() -> bool:
    lines = Path("/proc/self/net/dev").read_text().splitlines()[2:]
    return sorted(line.split(":")[0].strip() for line in lines) == ["lo"]


def strip(obj):
    if isinstance(obj, dict):
        return {k: strip(v) for k, v in obj.items() if k not in TIMING_KEYS}
    if isinstance(obj, list):
        return [strip(v) for v in obj]
    return obj


def make_model(root: Path) -> Path:
    import torch

    from focus_drake.runs.collect import collect_dataset
    from focus_drake.data import load_transitions
    from focus_drake.domains.base import get_domain
    from focus_drake.learning.checkpoint import save_dynamics
    from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
    from focus_drake.learning.trainer import pretrain, pretrain_config

    torch.set_num_threads(1)
    collect_dataset("source_rope", 2, root / "source", seed=0, actions_per_trajectory=8, progress=False)
    domain = get_domain("rope")
    model = DynamicsModel(domain, DynamicsConfig(hidden=(32, 32)))
    pretrain(model, load_transitions(root / "source"), domain, pretrain_config(epochs=3))
    return save_dynamics(model, root / "pretrained.pt")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", default="0-1")
    p.add_argument("--methods", default="focus,all_data_no_mde")
    args = p.parse_args()
    if not in_private_netns():
        unshare = ["unshare", "-n"] if os.geteuid() == 0 else ["unshare", "-r", "-n"]
        if shutil.which("unshare") is None:
            print("sweep_speed: needs util-linux `unshare` (Ray runs in a private network namespace)",
                  file=sys.stderr)
            return 2
        return subprocess.call([*unshare, sys.executable, *sys.argv])
    subprocess.run(["ip", "link", "set", "lo", "up"], check=True)

    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.sweep import parse_names, parse_seeds, sweep

    load = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix="sweep_speed_"))
    # Ray's token authentication with a token of this run (Ray would otherwise create ~/.ray/auth_token).
    (tmp / "auth_token").write_text(secrets.token_hex(32))
    os.environ.update(RAY_AUTH_MODE="token", RAY_AUTH_TOKEN_PATH=str(tmp / "auth_token"))
    try:
        model = make_model(tmp)
        base = OnlineConfig(scenario="source_rope", pretrained=str(model), iterations=2, episodes_per_iteration=2,
                            attempts_per_episode=2, max_actions_per_plan=4, planner_time_limit_s=3600.0,
                            episode_time_limit_s=36000.0, planner_max_extensions=40, planner_num_candidates=16,
                            planner_smoothing_tries=3, dynamics_epochs=1, mde_epochs_initial=2, mde_epochs=1)
        methods, seeds = parse_names(args.methods), parse_seeds(args.seeds)
        jobs = len(methods) * len(seeds)
        rate, results = {}, {}
        for executor in ("local", "ray"):
            for workers in (1, 2):
                name = f"{executor}_{workers}"
                t0 = time.perf_counter()
                rows = sweep(tmp / name, base, methods, seeds, workers=workers, executor=executor, eval_episodes=1,
                             plan_time_limit_s=3600.0, progress=False, eval_iterations=[1])
                seconds = time.perf_counter() - t0
                rate[name] = jobs / seconds * 3600.0
                results[name] = json.dumps(strip(rows), sort_keys=True)
                print(f"{name}: {jobs} jobs in {seconds:.1f} s", flush=True)
        identical = len(set(results.values())) == 1
        print(f"load_1min {load:.2f}")
        print(f"jobs_per_configuration {jobs}")
        for name, value in rate.items():
            print(f"{name}_jobs_per_hour {value:.1f}")
        print(f"ray_scaling_2_over_1 {rate['ray_2'] / rate['ray_1']:.3f}")
        print(f"local_scaling_2_over_1 {rate['local_2'] / rate['local_1']:.3f}")
        print(f"ray_2_over_local_2 {rate['ray_2'] / rate['local_2']:.3f}")
        print(f"results_identical {int(identical)}")
        return 0 if identical else 1
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
