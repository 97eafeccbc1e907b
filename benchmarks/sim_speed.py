"""Real-time factor of a rope scene while executing random actions.

    .venv/bin/python benchmarks/sim_speed.py [--scenario diagrams/source_rope.yaml] [--actions 60]

Prints `real_time_factor N` (simulated seconds per wall second over the executed actions,
settling included, resets excluded) and `seconds_per_1000_transitions N`.
"""

import argparse
import os
import sys
import time

import numpy as np

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="source_rope")
    p.add_argument("--actions", type=int, default=60)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    from focus_drake.domains.registry import make_environment

    try:
        env = make_environment(args.scenario)
    except Exception as exc:  # noqa: BLE001
        print(f"cannot build {args.scenario}: {exc}", file=sys.stderr)
        return 1
    rng = np.random.default_rng(args.seed)
    previous, executed, sim_time, wall = None, 0, 0.0, 0.0
    while executed < args.actions:
        action, disp = env.sample_random_action(rng, previous)
        t_sim, t_wall = env.context.get_time(), time.perf_counter()
        tr = env.step(action)
        wall += time.perf_counter() - t_wall
        sim_time += env.context.get_time() - t_sim
        previous = disp if tr.feasible else None
        executed += int(tr.feasible)
    print(f"scenario {args.scenario}: {executed} actions, {sim_time:.1f} s simulated in {wall:.2f} s")
    print(f"real_time_factor {sim_time / wall:.2f}")
    print(f"seconds_per_1000_transitions {1000 * wall / executed:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
