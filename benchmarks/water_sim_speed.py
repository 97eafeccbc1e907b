"""Real-time factor of the source and target watering scenes executing random actions.

Runs each scene for ``--actions`` random actions (the collection policy: repeat probability
and workspace from the scenario) on one core and prints, last,

    source_real_time_factor N       (simulated s per wall s)
    target_real_time_factor N
    source_cpu_real_time_factor N   (simulated s per CPU s: robust on a shared machine)
    target_cpu_real_time_factor N
    real_time_factor N              (the lower wall figure; target >= 50)

Run it pinned to one core: ``taskset -c 0 .venv/bin/python benchmarks/water_sim_speed.py``.

Exits non-zero if a scene cannot be built or produces a non-finite state.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def measure(scenario: str, actions: int, seed: int) -> tuple[float, float]:
    """(simulated s per wall s, simulated s per CPU s of this process)."""
    from focus_drake.water.env import WaterEnvironment

    env = WaterEnvironment(scenario)
    rng = np.random.default_rng(seed)
    env.reset(state_seed=seed)
    previous, simulated, wall, cpu = None, 0.0, 0.0, 0.0
    for i in range(actions):
        if i and i % 25 == 0:  # new trajectory: the container is refilled
            env.reset(state_seed=seed + i)
            previous = None
        action, token = env.sample_random_action(rng, previous)
        t0, c0 = time.perf_counter(), time.process_time()
        tr = env.step(action)
        wall += time.perf_counter() - t0
        cpu += time.process_time() - c0
        if not np.all(np.isfinite(tr.next_state)):
            raise RuntimeError(f"{scenario}: non-finite state after action {i}: {tr.next_state}")
        if tr.feasible:
            simulated += env.scenario.control.ticks_per_action * env.scenario.control.tick_period
        previous = token
    return simulated / wall, simulated / cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--actions", type=int, default=100, help="random actions per scene")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    try:
        rtf = {name: measure(f"{name}_watering", args.actions, args.seed) for name in ("source", "target")}
    except Exception as e:  # noqa: BLE001 - report and fail, never print a figure not measured
        print(f"water_sim_speed: cannot run: {e}", file=sys.stderr)
        return 1
    print(f"source_real_time_factor {rtf['source'][0]:.1f}")
    print(f"target_real_time_factor {rtf['target'][0]:.1f}")
    print(f"source_cpu_real_time_factor {rtf['source'][1]:.1f}")
    print(f"target_cpu_real_time_factor {rtf['target'][1]:.1f}")
    print(f"real_time_factor {min(v[0] for v in rtf.values()):.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
