"""focus-drake evaluate: episodes with each iteration's frozen models (no random accepts)."""

from __future__ import annotations


def add_arguments(p):
    p.add_argument("--run", required=True, nargs="+",
                   help="online run folder(s) of one scenario, each once (pooled: one row per "
                        "method and iteration)")
    p.add_argument("--episodes", type=int, default=10, help="evaluation episodes per iteration (default 10)")
    p.add_argument("--plan-time-limit", type=float, default=None,
                   help="time cap of each plan, s (default: the run's planner_time_limit_s, 300 with the "
                        "defaults; plans stop by the planner's own rule well before it)")
    p.add_argument("--iterations", default=None, help="iterations to evaluate, e.g. 0,4,9 (default: every fine-tuned one)")
    p.add_argument("--figure", default=None, help="write the Fig. 4-like figure here (default: evaluation.png in the first --run)")
    p.add_argument("--workers", type=int, default=1,
                   help="episodes run in this many worker processes, one torch thread each "
                   "(same results for any number; default 1)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bars (default: a bar per run's evaluation episodes)")


def run(args) -> int:
    from pathlib import Path

    from focus_drake.runs.stats import plot_online_results, summarize, write_csv
    from focus_drake.runs.online.evaluate import evaluate_run

    from focus_drake.runs.sweep import parse_iterations

    its = parse_iterations(args.iterations)  # checked at parse time (commands.arguments)
    rows = []
    for run_dir in args.run:
        rows += evaluate_run(run_dir, args.episodes, its, args.plan_time_limit,
                             progress=not args.no_progress, workers=args.workers)
    table = summarize(rows)
    out = Path(args.run[0])
    write_csv(table, out / "evaluation_summary.csv")
    figure = args.figure or str(out / "evaluation.png")
    plot_online_results(table, figure, title="evaluation")
    for r in table:
        print(f"{r['method']:16s} it {r['iteration']:2d}  success {r['success']:.2f} "
              f"[{r['success_low']:.2f}, {r['success_high']:.2f}]  plans->goal {r['plan_reaches_goal']:.2f}  "
              f"model error {_value(r['model_error'])}  data {r['data_used']:.0f}")
    print(f"figure: {figure}")
    return 0


def _value(x) -> str:
    """A table value: "-" where there is none (no episode executed a transition)."""
    return "-" if x is None or x != x else f"{x:.4f}"


def resume_hint(args) -> str:
    """Each evaluation episode is kept as it finishes (evaluation/ of each run)."""
    return f"the same command resumes from {' '.join(args.run)}"
