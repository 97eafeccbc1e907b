"""Wall time to collect 1000 random-action source transitions (10 trajectories x 100 actions).

    .venv/bin/python benchmarks/collect_speed.py [--workers 2] [--scenario source_rope]

Prints `collect_1000_transitions_seconds N` (target: < 120 on this 2-core machine).
"""

import argparse
import os
import sys
import tempfile
import time

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="source_rope")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args()
    from focus_drake.runs.collect import collect_dataset

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        m = collect_dataset(args.scenario, 10, tmp, seed=0, actions_per_trajectory=100,
                            progress=False, workers=args.workers)
        seconds = time.perf_counter() - t0
    if m["transitions"] == 0:
        print("no transitions collected", file=sys.stderr)
        return 1
    print(f"{m['transitions']} transitions with {args.workers} workers in {seconds:.1f} s")
    print(f"collect_1000_transitions_seconds {1000 * seconds / m['transitions']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
