"""Target-scene transitions per second before and after issue 31 item 3, in one run.

    .venv/bin/python benchmarks/target_scene_speed.py [--scenario target_rope_bay2]
        [--actions 12] [--seed 0]

Two environments of the same scenario execute the same actions (random actions as in data
collection, sampled in the first), one action at a time each, the order alternating from
action to action so that both see the same machine load:

* ``before``: the code at the start of the change, kept selectable: the station's
  ``reference`` Python (``RopeEnvironment(..., implementation="reference")``);
* ``after``: the streamlined Python (the default).

Both simulate the same plant at the same time step; their transitions are the same bit for bit
(tests/rope/test_target_scene_speed.py; printed here as ``next_state_max_abs_difference``).

Prints ``name value`` lines: ``transitions_per_s_{before,after}``,
``real_time_factor_{before,after}`` (simulated seconds per wall second, the settle included),
``speedup`` (after's transitions per second over before's), ``next_state_max_abs_difference``
(m, over all transitions) and the load average at the start and the end.
"""

import argparse
import os
import sys
import time

import numpy as np

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")
os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="target_rope_bay2")
    p.add_argument("--actions", type=int, default=12)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    load_start = os.getloadavg()[0]
    from focus_drake.rope.env import RopeEnvironment
    from focus_drake.rope.scenario import load_scenario

    envs = {}
    try:
        for name, implementation in (("before", "reference"), ("after", "streamlined")):
            scenario = load_scenario(args.scenario)
            if scenario.robot is None:
                print(f"{args.scenario}: not a target scene (no robot)", file=sys.stderr)
                return 1
            envs[name] = RopeEnvironment(scenario, implementation=implementation)
    except Exception as exc:  # noqa: BLE001
        print(f"cannot build {args.scenario}: {exc}", file=sys.stderr)
        return 1
    names = list(envs)
    wall = dict.fromkeys(names, 0.0)
    sim = dict.fromkeys(names, 0.0)
    done = dict.fromkeys(names, 0)
    rng = np.random.default_rng(args.seed)
    previous, executed, attempts, worst = None, 0, 0, 0.0
    while executed < args.actions and attempts < 20 * args.actions:
        attempts += 1
        action, disp = envs["before"].sample_random_action(rng, previous)
        if not envs["before"].check_action(action)[0]:
            previous = None
            continue
        transitions = {}
        k = executed % len(names)
        for name in names[k:] + names[:k]:
            env = envs[name]
            t_sim, t_wall = env.context.get_time(), time.perf_counter()
            transitions[name] = env.step(action)
            wall[name] += time.perf_counter() - t_wall
            sim[name] += env.context.get_time() - t_sim
            done[name] += int(transitions[name].feasible)
        previous = disp
        executed += 1
        worst = max(worst, float(np.abs(transitions["after"].next_state
                                        - transitions["before"].next_state).max()))
    if executed < args.actions:
        print(f"only {executed} of {args.actions} actions were feasible", file=sys.stderr)
        return 1
    for name in names:
        dt = envs[name].scenario.plant_config.time_step
        print(f"{name}: implementation {envs[name].station.controller.supervisor.implementation}, "
              f"time step {dt} s: {done[name]} transitions, {sim[name]:.1f} s simulated in "
              f"{wall[name]:.2f} s")
    per_s = {name: done[name] / wall[name] for name in names}
    for name in names:
        print(f"transitions_per_s_{name} {per_s[name]:.3f}")
    for name in names:
        print(f"real_time_factor_{name} {sim[name] / wall[name]:.2f}")
    print(f"speedup {per_s['after'] / per_s['before']:.3f}")
    print(f"next_state_max_abs_difference {worst:.3g}")
    print(f"load_average_1min_start {load_start:.2f}")
    print(f"load_average_1min_end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
