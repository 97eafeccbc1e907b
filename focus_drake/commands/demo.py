"""focus-drake demo: the pipeline in miniature, printing where its outputs are."""

from __future__ import annotations

import time
from pathlib import Path


def add_arguments(p):
    p.add_argument("--out", default="demo_output", help="output folder (default demo_output/)")
    p.add_argument("--trajectories", type=int, default=6, help="source trajectories to collect")
    p.add_argument("--actions", type=int, default=25, help="actions per source trajectory")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fresh", action="store_true", help="delete --out first")


def run(args) -> int:
    import shutil

    from focus_drake.collect import collect_dataset

    out = Path(args.out)
    if args.fresh and out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    outputs = {}
    print("[1] collecting random-action source data (floating grippers, free space)", flush=True)
    data = out / "source_data"
    manifest = collect_dataset("source_rope", args.trajectories, data, seed=args.seed,
                               actions_per_trajectory=args.actions, resume=True,
                               record=str(out / "source_replay.html"), record_actions=10)
    outputs["source data"] = f"{data} ({manifest['transitions']} transitions)"
    if (out / "source_replay.html").exists():
        outputs["source replay (open in a browser)"] = out / "source_replay.html"
    print(f"\ndemo finished in {time.time() - t0:.0f} s; outputs:")
    for name, path in outputs.items():
        print(f"  {name}: {path}")
    return 0
