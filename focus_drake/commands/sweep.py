"""focus-drake sweep: methods x seeds of the online loop, evaluated, in one table and figure."""

from __future__ import annotations

import sys


def add_arguments(p):
    from focus_drake.commands.online import add_config_arguments

    p.add_argument("--root", required=True, help="sweep folder: one run folder per method and seed "
                   "(with --executor ray: on storage every node mounts at the same path)")
    p.add_argument("--methods", default="focus,all_data,all_data_no_mde",
                   help="comma-separated online methods to run, each with every seed (focus, "
                        "all_data, all_data_no_mde; default all three)")
    p.add_argument("--seeds", default="0-2", help="run seeds, e.g. 0-9 or 0,3,5 (default 0-2)")
    p.add_argument("--workers", type=int, default=2,
                   help="local processes (default 2); with --executor ray and no --address: the CPUs "
                        "of the private single-machine Ray instance, in runs")
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="local process pool, or one Ray task per run (docs/distributed.md; "
                        "default local)")
    p.add_argument("--address", default=None,
                   help="Ray cluster: auto (the cluster this machine has joined) or HOST:PORT of the head "
                        "(default: a private Ray instance on this machine)")
    p.add_argument("--num-cpus", type=float, default=1.0, help="Ray CPUs reserved per run (default 1)")
    p.add_argument("--max-retries", type=int, default=3,
                   help="Ray retries of a run whose worker or node died (default 3); a retry resumes the run")
    p.add_argument("--eval-episodes", type=int, default=10,
                   help="evaluation episodes per fine-tuned iteration of each run, with the frozen "
                        "models (default 10)")
    p.add_argument("--eval-plan-time-limit", type=float, default=None,
                   help="time cap of an evaluation episode's plans, s (default: the runs' "
                        "--planner-time-limit-s, 300 with the defaults)")
    p.add_argument("--eval-iterations", default=None,
                   help="evaluate only these iterations, e.g. 0,4,9 (default: every fine-tuned one)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bars (default: a bar over the runs)")
    add_config_arguments(p, leave_out=("method", "seed"))  # each run's: --methods x --seeds


def run(args) -> int:
    from focus_drake.commands.online import config_from_args
    from focus_drake.runs.online.config import RunError
    from focus_drake.runs.sweep import parse_iterations, parse_names, parse_seeds, sweep, write_results

    if args.address is not None and args.executor != "ray":
        print("focus-drake sweep: --address needs --executor ray", file=sys.stderr)
        return 2
    try:
        base = config_from_args(args)
        if not base.pretrained:  # the shipped model of the scenario's domain, as online
            from dataclasses import replace

            from focus_drake.runs.online.config import default_pretrained_for

            base = replace(base, pretrained=default_pretrained_for(base.scenario))
        rows = sweep(args.root, base, parse_names(args.methods), parse_seeds(args.seeds), args.workers,
                     args.executor, args.eval_episodes, args.eval_plan_time_limit,
                     progress=not args.no_progress, eval_iterations=parse_iterations(args.eval_iterations),
                     address=args.address, num_cpus=args.num_cpus, max_retries=args.max_retries)
    except (ValueError, RuntimeError, RunError) as exc:
        print(f"focus-drake sweep: {exc}", file=sys.stderr)
        return 2
    outputs = write_results(args.root, rows)
    for name, path in outputs.items():
        print(f"{name}: {path}")
    return 0


def resume_hint(args) -> str:
    """Each run of the sweep resumes from its folder."""
    return f"the same command resumes from {args.root}"
