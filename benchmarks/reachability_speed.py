"""Batched reachability check of the dual-arm robot: gripper-pair queries per second.

``RobotKinematics.reachable`` answers "can both tools reach these positions with their held
orientations within the joint limits" by a damped-least-squares IK vectorised over the batch
(numpy, one process, no lookup table). Two query distributions, each timed over the same
number of queries (median of ``--repeats`` runs):

- planner: the planner's use, a reachable tool pair (the nominal one) displaced by up to
  0.10 m per coordinate per gripper, as one RRT extension proposes (headline figure);
- workspace: both tools uniformly over the engine-bay workspace, about half unreachable,
  which costs more iterations per query.

Usage: .venv/bin/python benchmarks/reachability_speed.py [--queries 20000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np


def _queries(kind: str, n: int, nominal: np.ndarray, rng) -> np.ndarray:
    if kind == "planner":
        return nominal + rng.uniform(-0.10, 0.10, (n, 6))
    left = np.column_stack([rng.uniform(0.45, 1.05, n), rng.uniform(-0.05, 0.45, n),
                            rng.uniform(0.45, 1.05, n)])
    right = left + np.column_stack([rng.uniform(-0.1, 0.1, n), -rng.uniform(0.2, 0.5, n),
                                    rng.uniform(-0.1, 0.1, n)])
    return np.concatenate([left, right], axis=1)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--queries", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    try:
        from focus_drake.kinematics import RobotKinematics

        kinematics = RobotKinematics()
    except Exception as error:  # noqa: BLE001 - report why the benchmark cannot run
        print(f"reachability_speed: cannot load the robot kinematics: {error}", file=sys.stderr)
        return 1
    nominal = np.concatenate(
        [kinematics.nominal_poses[f][:3, 3] for f in ("left_tool", "right_tool")]
    )
    rng = np.random.default_rng(0)
    kinematics.reachable(nominal[None, :3], nominal[None, 3:])  # warm-up
    figures = {}
    for kind in ("planner", "workspace"):
        rates, fractions = [], []
        for _ in range(args.repeats):
            targets = _queries(kind, args.queries, nominal, rng)
            start = time.perf_counter()
            ok = kinematics.reachable(targets[:, :3], targets[:, 3:])
            rates.append(args.queries / (time.perf_counter() - start))
            fractions.append(float(ok.mean()))
        figures[kind] = (float(np.median(rates)), float(np.mean(fractions)))
        print(f"{kind}: {figures[kind][0]:.0f} queries/s, {100 * figures[kind][1]:.1f} % reachable "
              f"({args.repeats} x {args.queries} queries)")
    print(f"reachability_queries_per_s {figures['planner'][0]:.0f}")
    print(f"reachability_queries_per_s_workspace {figures['workspace'][0]:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
