"""focus-drake sweep: methods x seeds of the online loop, evaluated, in one table and figure."""

from __future__ import annotations

import sys


def add_arguments(p):
    from focus_drake.commands.online import add_config_arguments

    p.add_argument("--root", required=True, help="sweep folder: one run folder per method and seed")
    p.add_argument("--methods", default="focus,all_data,all_data_no_mde")
    p.add_argument("--seeds", default="0-2", help="e.g. 0-9 or 0,3,5")
    p.add_argument("--workers", type=int, default=2, help="local processes (default 2)")
    p.add_argument("--executor", choices=("local", "ray"), default="local")
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--eval-plan-time-limit", type=float, default=15.0)
    p.add_argument("--eval-iterations", default=None,
                   help="evaluate only these iterations, e.g. 0,4,9 (default: every fine-tuned one)")
    p.add_argument("--no-progress", action="store_true")
    add_config_arguments(p)


def run(args) -> int:
    from focus_drake.commands.online import config_from_args
    from focus_drake.sweep import parse_iterations, parse_seeds, sweep, write_results

    try:
        base = config_from_args(args)
        rows = sweep(args.root, base, args.methods.split(","), parse_seeds(args.seeds), args.workers,
                     args.executor, args.eval_episodes, args.eval_plan_time_limit,
                     progress=not args.no_progress, eval_iterations=parse_iterations(args.eval_iterations))
    except (ValueError, RuntimeError) as exc:
        print(f"focus-drake sweep: {exc}", file=sys.stderr)
        return 2
    outputs = write_results(args.root, rows)
    for name, path in outputs.items():
        print(f"{name}: {path}")
    return 0
