"""What a command pays before it does its work: the thread policy, the shipped scenarios' list, a
whole `collect` of one action; each figure in fresh processes is the median of --repeats.

    .venv/bin/python benchmarks/startup.py [--repeats 5]

* The thread policy no longer imports torch for one thread (focus_drake/threads.py). What it
  did before is the same call followed by `import torch` (the old policy set the variables,
  then imported torch): `thread_policy_seconds`, `thread_policy_importing_torch_seconds`, and
  their ratio. The saving is real only for a process that never needs torch (`collect` and its
  workers); `online` and `evaluate` import torch anyway, a little later.
* The shipped scenarios' list (focus_drake/paths.py shipped_scenarios, which parses every
  shipped YAML file; a command asks up to three times) is kept per process:
  `shipped_scenarios_first_ms` (parsed) and `shipped_scenarios_again_ms` (kept), in this process.
* `collect_one_action_seconds`: `focus-drake collect` of 1 trajectory of 1 action in a fresh
  process (start, the argument checks, the station, the settle, the file), as it is now: this
  script runs no older code, so this figure has no "before" of its own.
Run it on an idle machine, or say what else ran (a command's start is mostly one core's work).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")
FD = str(Path(sys.executable).parent / "focus-drake")


def fresh_seconds(argv_of, repeats: int) -> float:
    """The median wall time of ``argv_of(i)`` (a command line) for i < ``repeats``, each in a new
    process."""
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    times = []
    for i in range(repeats):
        argv = argv_of(i)
        t0 = time.perf_counter()
        out = subprocess.run(argv, capture_output=True, text=True, env=env)
        times.append(time.perf_counter() - t0)
        if out.returncode != 0:
            raise SystemExit(f"benchmarks/startup.py: {' '.join(argv[:3])} ... failed: {out.stderr.strip()[-500:]}")
    return statistics.median(times)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=5, help="fresh processes per figure (default 5)")
    args = p.parse_args()
    if args.repeats < 1:
        p.error(f"--repeats: must be at least 1, got {args.repeats}")
    import focus_drake.checks.fields  # noqa: F401  (its import, and PyYAML's, is not the parse timed below)
    import focus_drake.paths as paths

    policy = "from focus_drake.threads import use_thread_policy; use_thread_policy()"
    now = fresh_seconds(lambda i: [sys.executable, "-c", policy], args.repeats)
    before = fresh_seconds(lambda i: [sys.executable, "-c", policy + "; import torch"], args.repeats)

    texts = [path.read_text() for path in sorted(paths.scenarios_dir().glob("*.yaml"))]
    t0 = time.perf_counter()
    names = paths.shipped_scenarios()
    first_ms = 1000 * (time.perf_counter() - t0)
    again = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        assert paths.shipped_scenarios() == names
        again.append(1000 * (time.perf_counter() - t0))
    again_ms = statistics.median(again)

    with tempfile.TemporaryDirectory() as tmp:
        collect = fresh_seconds(lambda i: [FD, "collect", "--scenario", "source_rope", "--trajectories", "1",
                                           "--actions", "1", "--no-progress", "--out", str(Path(tmp) / f"d{i}")],
                                args.repeats)

    print(f"{len(texts)} shipped YAML files, {sum(map(len, texts))} characters ({len(names)} scenarios; the "
          f"others are blocks that scenarios reuse); the commands: median of {args.repeats} fresh processes each, "
          f"the list: once and then the median of {args.repeats} calls, in this process")
    print(f"thread_policy_seconds {now:.3f}")
    print(f"thread_policy_importing_torch_seconds {before:.3f}")
    print(f"thread_policy_speedup {before / now:.2f}")
    print(f"shipped_scenarios_first_ms {first_ms:.1f}")
    print(f"shipped_scenarios_again_ms {again_ms:.2f}")
    print(f"collect_one_action_seconds {collect:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
