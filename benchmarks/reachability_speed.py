"""Batched reachability check of the dual-arm robot, compiled kernel vs numpy reference.

``RobotKinematics.reachable`` answers "can both tools reach these positions with their held
orientations within the joint limits" by a damped-least-squares IK. Two backends run the same
algorithm (``IkSettings.backend``): ``numba``, the compiled per-item kernel (the default), and
``numpy``, the batch-vectorised reference. Both are timed in the same run on the same queries,
calls alternating between them so that a change of machine load hits both alike.

- Planner-sized calls (``--batches``, default 16, 64, 1024): the planner asks once or twice per
  round about the closest candidates of its 16 extensions; per batch size the median seconds per
  call over ``--calls`` calls (each with fresh queries) and the queries/s that makes.
- Large calls (``--queries`` per call, median of ``--repeats``), two query distributions:
  planner, a reachable tool pair (the nominal one) displaced by up to 0.10 m per coordinate per
  gripper, as one RRT extension proposes (the headline figure); workspace, both tools uniform
  over the engine-bay workspace, about half unreachable, which costs more iterations per query.

The flags of the two backends are compared on every timed call (``flag_disagreements``).
Prints the load average (``uptime``) at the start and the end, then ``name value`` lines.

Usage: .venv/bin/python benchmarks/reachability_speed.py [--batches 16,64,1024] [--calls 200]
       [--queries 20000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np

BACKENDS = ("numba", "numpy")


def _queries(kind: str, n: int, nominal: np.ndarray, rng) -> np.ndarray:
    if kind == "planner":
        return nominal + rng.uniform(-0.10, 0.10, (n, 6))
    left = np.column_stack([rng.uniform(0.45, 1.05, n), rng.uniform(-0.05, 0.45, n),
                            rng.uniform(0.45, 1.05, n)])
    right = left + np.column_stack([rng.uniform(-0.1, 0.1, n), -rng.uniform(0.2, 0.5, n),
                                    rng.uniform(-0.1, 0.1, n)])
    return np.concatenate([left, right], axis=1)


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f} {five:.2f} {fifteen:.2f} ({os.cpu_count()} cores)"


def _time_alternating(solvers, batches, disagreements):
    """Median seconds per call of each solver over the same query batches, alternating."""
    seconds = {name: [] for name in solvers}
    for i, targets in enumerate(batches):
        order = list(solvers) if i % 2 == 0 else list(reversed(solvers))
        flags = {}
        for name in order:
            start = time.perf_counter()
            flags[name] = solvers[name](targets[:, :3], targets[:, 3:])
            seconds[name].append(time.perf_counter() - start)
        disagreements[0] += int((flags["numba"] != flags["numpy"]).sum())
    return {name: float(np.median(s)) for name, s in seconds.items()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batches", default="16,64,1024",
                        help="comma-separated planner-sized batch sizes (default 16,64,1024)")
    parser.add_argument("--calls", type=int, default=200,
                        help="timed calls per batch size and backend (fewer for batches > 256)")
    parser.add_argument("--queries", type=int, default=20000, help="queries per large call")
    parser.add_argument("--repeats", type=int, default=3, help="large calls per distribution")
    args = parser.parse_args(argv)
    try:
        batch_sizes = [int(b) for b in args.batches.split(",")]
        if min(batch_sizes) < 1:
            raise ValueError
    except ValueError:
        print(f"reachability_speed: --batches {args.batches!r} must be positive integers "
              "separated by commas", file=sys.stderr)
        return 2
    try:
        from focus_drake.rope.kinematics import IkSettings, RobotKinematics

        kinematics = {b: RobotKinematics(settings=IkSettings(backend=b)) for b in BACKENDS}
    except Exception as error:  # noqa: BLE001 - report why the benchmark cannot run
        print(f"reachability_speed: cannot load the robot kinematics: {error}", file=sys.stderr)
        return 1
    print(f"load average at the start {_load()}  [{_uptime()}]")
    solvers = {b: kinematics[b].reachable for b in BACKENDS}
    some = kinematics["numba"]
    nominal = np.concatenate([some.nominal_poses[f][:3, 3] for f in ("left_tool", "right_tool")])
    start = time.perf_counter()
    solvers["numba"](nominal[None, :3], nominal[None, 3:])  # compile, or load numba's cache
    first_call = time.perf_counter() - start
    solvers["numpy"](nominal[None, :3], nominal[None, 3:])
    print(f"numba first call (compile or cache load) {first_call:.2f} s")

    rng = np.random.default_rng(0)
    disagreements = [0]
    lines = [f"numba_first_call_seconds {first_call:.3f}"]
    for batch in batch_sizes:
        calls = args.calls if batch <= 256 else max(5, args.calls // 10)
        queries = [_queries("planner", batch, nominal, rng) for _ in range(calls)]
        median = _time_alternating(solvers, queries, disagreements)
        for b in BACKENDS:
            print(f"batch {batch}, {b}: {1e3 * median[b]:.3f} ms per call, "
                  f"{batch / median[b]:.0f} queries/s (median of {calls} calls)")
            lines.append(f"ms_per_call_b{batch}_{b} {1e3 * median[b]:.4f}")
            lines.append(f"queries_per_s_b{batch}_{b} {batch / median[b]:.0f}")
        lines.append(f"numba_over_numpy_b{batch} {median['numpy'] / median['numba']:.2f}")

    large = {}
    for kind in ("planner", "workspace"):
        queries = [_queries(kind, args.queries, nominal, rng) for _ in range(args.repeats)]
        median = _time_alternating(solvers, queries, disagreements)
        fraction = float(np.mean([solvers["numba"](q[:, :3], q[:, 3:]).mean() for q in queries]))
        for b in BACKENDS:
            large[kind, b] = args.queries / median[b]
            print(f"{kind}, {b}: {large[kind, b]:.0f} queries/s, {100 * fraction:.1f} % reachable "
                  f"({args.repeats} x {args.queries} queries)")
    print(f"load average at the end {_load()}")
    print("\n".join(lines))
    for kind, suffix in (("planner", ""), ("workspace", "_workspace")):
        for b in BACKENDS:
            print(f"reachability_queries_per_s{suffix}_{b} {large[kind, b]:.0f}")
        print(f"numba_over_numpy{suffix or '_planner'}_b{args.queries} "
              f"{large[kind, 'numba'] / large[kind, 'numpy']:.2f}")
    # The headline figures of earlier runs, now with the default (compiled) backend.
    print(f"reachability_queries_per_s {large['planner', 'numba']:.0f}")
    print(f"reachability_queries_per_s_workspace {large['workspace', 'numba']:.0f}")
    print(f"flag_disagreements {disagreements[0]}")
    return 0 if disagreements[0] == 0 else 4


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "uptime unavailable"


if __name__ == "__main__":
    sys.exit(main())
