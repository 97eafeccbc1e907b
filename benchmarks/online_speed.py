"""Wall time per iteration of the online loop, by phase (simulation, planning, fine-tuning).

    .venv/bin/python benchmarks/online_speed.py [--model runs/source_model.pt] [--iterations 2]
        [--episodes 10] [--method focus] [--async]

Runs a short online run in the target scene from a pre-trained model (exits non-zero if there
is none) and prints, per iteration averaged over the run: `iteration_seconds N`,
`sim_seconds N`, `planning_seconds N`, `finetune_seconds N`, and `full_run_minutes_estimate N`
(20 iterations x 10 episodes at the measured rates; fine-tuning grows with the data, so the
estimate scales the fine-tuning time linearly with the iteration).
"""

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")
REPO = Path(__file__).resolve().parent.parent


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default=str(REPO / "runs" / "source_model.pt"))
    p.add_argument("--scenario", default="target_rope")
    p.add_argument("--method", default="focus")
    p.add_argument("--iterations", type=int, default=2)
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--async", dest="async_finetune", action="store_true",
                   help="fine-tune in a background process while the next episodes run")
    args = p.parse_args()
    if not Path(args.model).exists():
        print(f"online_speed: no pre-trained model at {args.model} (focus-drake pretrain ...)",
              file=sys.stderr)
        return 2
    from focus_drake.online import OnlineConfig, OnlineRun

    cfg = OnlineConfig(method=args.method, scenario=args.scenario, pretrained=args.model,
                       iterations=args.iterations, episodes_per_iteration=args.episodes,
                       async_finetune=args.async_finetune)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run = OnlineRun(Path(tmp) / "run", cfg)
        run.run(progress=False)
        total = time.perf_counter() - t0
        rows = [json.loads(f.read_text()) for f in sorted((Path(tmp) / "run" / "episodes").glob("*.json"))]
        its = [json.loads(f.read_text()) for f in sorted((Path(tmp) / "run" / "iterations").glob("*.json"))]
    n = args.iterations
    sim = sum(r["sim_seconds"] for r in rows) / n
    planning = sum(r["planning_seconds"] for r in rows) / n
    finetune = sum(i["seconds"] for i in its) / n
    per_episode = (sum(r["episode_seconds"] for r in rows)) / len(rows)
    transitions = sum(r["transitions"] for r in rows)
    print(f"{n} iterations x {args.episodes} episodes ({args.method}, async {args.async_finetune}): "
          f"{total:.1f} s, {transitions} transitions, {per_episode:.1f} s per episode")
    for i in its:
        print(f"  fine-tuning after iteration {i['iteration']}: {i['seconds']:.1f} s on {i['transitions']} transitions")
    # 20 x 10: episodes at the measured rate; fine-tuning time ~ proportional to the data.
    ft_per_transition = sum(i["seconds"] / max(i["transitions"], 1) for i in its) / len(its)
    per_iteration_data = transitions / n * (10 / args.episodes)
    est = 20 * 10 * per_episode + sum(ft_per_transition * per_iteration_data * (k + 1) for k in range(20))
    print(f"iteration_seconds {total / n:.1f}")
    print(f"sim_seconds {sim:.1f}")
    print(f"planning_seconds {planning:.1f}")
    print(f"finetune_seconds {finetune:.1f}")
    print(f"full_run_minutes_estimate {est / 60:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
