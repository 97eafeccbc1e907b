"""Report of an online-learning sweep (paper Fig. 4): evaluation table and figure, the online
(training) episodes, significance tests, MDE accuracy and per-phase timings.

    python experiments/online_report.py --root runs/sweep_rope --out docs/results/online_rope

Reads a ``focus-drake sweep`` folder (one run folder per method and seed, each with
``episodes/``, ``iterations/`` and ``evaluation/``) and writes into ``--out``:

- ``report.md``      tables: evaluation metrics per method and iteration with 95 % bootstrap CIs
                     over seeds; the online episodes' success per iteration; tests; timings
- ``results.json``   the same numbers, machine-readable
- ``fig4_evaluation.png``  success / plans reaching the goal / success given such a plan over
                     iterations (the frozen models of each iteration on the fixed tasks)
- ``fig4_vs_data.png``  the same panels against the target transitions the models were trained on
- ``online_episodes.png``  success of the online episodes and target data used, per iteration
- with ``--heldout DIR`` (a target dataset collected apart from the runs, e.g. random-action
  target trajectories): ``heldout_error.png`` and a table of every run's fine-tuned models'
  one-step error on its free-space (D_ST) and contact transitions, per iteration -- how well
  each method learns the dynamics it can trust, from the data its own planner gathered

Tests: per evaluated iteration (and pooled over them: "all"), FOCUS against each baseline on episode success, paired by
(seed, evaluation episode) -- the same task and the same random stream -- with an exact
two-sided sign-flip permutation test over the pairs that differ (McNemar's exact test), and a
one-sided Fisher exact test on the pooled counts. Nothing is re-run: the numbers are read from
the run folders.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from focus_drake.runs.stats import (bootstrap_ci, discordant_pairs, fisher_greater, fmt, line_with_band,
                                    mcnemar_exact, plot_online_results, summarize)

METHOD_ORDER = ("focus", "all_data", "all_data_no_mde")


def _order(method: str) -> int:
    """Sort key: FOCUS first, then the baselines, then anything else."""
    return METHOD_ORDER.index(method) if method in METHOD_ORDER else len(METHOD_ORDER)


def read_runs(root: Path) -> dict:
    runs = {}
    for cfg_path in sorted(root.glob("*/config.json")):
        run_dir = cfg_path.parent
        record = json.loads(cfg_path.read_text())
        cfg = record["config"]
        episodes = [json.loads(p.read_text()) for p in sorted((run_dir / "episodes").glob("episode_*.json"))]
        iterations = [json.loads(p.read_text()) for p in sorted((run_dir / "iterations").glob("iteration_*.json"))]
        evaluation = [json.loads(p.read_text()) for p in sorted((run_dir / "evaluation").glob("eval_*.json"))]
        runs[run_dir.name] = {"config": cfg, "thresholds": record.get("thresholds") or {},
                              "episodes": episodes, "iterations": iterations, "evaluation": evaluation}
    if not runs:
        raise SystemExit(f"online_report: no run folders (*/config.json) under {root}")
    return runs


def tests(runs: dict) -> list[dict]:
    by = defaultdict(dict)  # (method, iteration) -> {(seed, episode): success}
    for run in runs.values():
        for r in run["evaluation"]:
            by[(r["method"], r["iteration"])][(r["seed"], r["eval_episode"])] = bool(r["success"])
    # Pooled over every evaluated iteration as well (pairs keyed by iteration too).
    for (method, it), outcomes in list(by.items()):
        by.setdefault((method, "all"), {}).update({(it, *k): v for k, v in outcomes.items()})
    out = []
    for (method, it), focus in sorted(by.items(), key=lambda kv: (str(kv[0][1]) == "all", str(kv[0][1]).zfill(4))):
        if method != "focus":
            continue
        for other in METHOD_ORDER[1:]:
            base = by.get((other, it))
            if not base:
                continue
            keys = sorted(set(focus) & set(base))
            a, b = [focus[k] for k in keys], [base[k] for k in keys]
            focus_only, baseline_only = discordant_pairs(a, b)
            out.append({"iteration": it, "baseline": other, "pairs": len(keys),
                        "focus_success": float(np.mean(a)), "baseline_success": float(np.mean(b)),
                        "focus_only": focus_only, "baseline_only": baseline_only,
                        "mcnemar_p": mcnemar_exact(a, b), "fisher_focus_greater_p": fisher_greater(a, b)})
    return out


def online_episode_table(runs: dict) -> list[dict]:
    """Success of the online (training) episodes per method and iteration, CI over seeds."""
    groups = defaultdict(lambda: defaultdict(list))
    data = defaultdict(lambda: defaultdict(list))
    for run in runs.values():
        cfg = run["config"]
        for r in run["episodes"]:
            groups[(cfg["method"], r["iteration"])][cfg["seed"]].append(bool(r["success"]))
        total = 0
        for rec in run["iterations"]:
            total = rec["transitions"]
            data[(cfg["method"], rec["iteration"])][cfg["seed"]] = total
    table = []
    for key in sorted(groups, key=lambda k: (_order(k[0]), k[1])):
        per_seed = [np.mean(v) for v in groups[key].values()]
        m, lo, hi = bootstrap_ci(per_seed)
        d = list(data[key].values())
        table.append({"method": key[0], "iteration": key[1], "seeds": len(per_seed),
                      "episodes": sum(len(v) for v in groups[key].values()),
                      "success": m, "success_low": lo, "success_high": hi,
                      "transitions_after": float(np.mean(d)) if d else float("nan")})
    return table


def mde_table(runs: dict) -> list[dict]:
    rows = defaultdict(list)
    for run in runs.values():
        for rec in run["iterations"]:
            if "mde" in rec:
                rows[(run["config"]["method"], rec["iteration"])].append(rec["mde"]["accuracy_at_d_max"])
            rows[("below_gamma:" + run["config"]["method"], rec["iteration"])].append(rec.get("fraction_below_gamma"))
    out = []
    for (method, it), values in sorted(rows.items()):
        values = [v for v in values if v is not None]
        if values:
            out.append({"what": method, "iteration": it, "mean": float(np.mean(values)), "runs": len(values)})
    return out


def timings(runs: dict) -> list[dict]:
    per_method = defaultdict(list)
    for run in runs.values():
        cfg = run["config"]
        n_it = max(1, len(run["iterations"]))
        sim = sum(r["sim_seconds"] for r in run["episodes"])
        plan = sum(r["planning_seconds"] for r in run["episodes"])
        wall = sum(r["episode_seconds"] for r in run["episodes"])
        ft = sum(rec["seconds"] for rec in run["iterations"])
        per_method[cfg["method"]].append({"sim": sim / n_it, "planning": plan / n_it, "other": (wall - sim - plan) / n_it,
                                          "finetune": ft / n_it, "finetune_last": run["iterations"][-1]["seconds"]
                                          if run["iterations"] else float("nan"),
                                          "run_minutes": (wall + ft) / 60, "iterations": len(run["iterations"]),
                                          "episodes": len(run["episodes"])})
    out = []
    for method in sorted(per_method, key=_order):
        rows = per_method[method]
        out.append({"method": method, "runs": len(rows),
                    **{k: float(np.mean([r[k] for r in rows])) for k in rows[0]}})
    return out


def heldout_table(root: Path, runs: dict, heldout: Path) -> list[dict]:
    """Mean one-step error of each iteration's fine-tuned dynamics on the held-out transitions,
    split by contact; mean and CI over seeds."""
    import torch

    from focus_drake.data import load_transitions
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.learning.trainer import one_step_errors
    from focus_drake.paths import resolve_model_path

    torch.set_num_threads(1)
    data = load_transitions(heldout)
    contact = np.asarray(data.contact, dtype=bool)
    per = defaultdict(lambda: defaultdict(list))
    pretrained_done = set()
    for name, run in runs.items():
        cfg = run["config"]
        models = [(-1, resolve_model_path(cfg["pretrained"]))] + [
            (rec["iteration"], root / name / "models" / f"dynamics_{rec['iteration']:03d}.pt") for rec in run["iterations"]]
        for it, path in models:
            if it == -1 and cfg["pretrained"] in pretrained_done:
                continue
            e, _ = one_step_errors(load_dynamics(path), data)
            keys = [cfg["method"]] if it >= 0 else list(METHOD_ORDER)
            for m in keys:
                per[(m, it)]["free"].append(float(e[~contact].mean()))
                per[(m, it)]["contact"].append(float(e[contact].mean()) if contact.any() else float("nan"))
            if it == -1:
                pretrained_done.add(cfg["pretrained"])
    out = []
    for (method, it), d in sorted(per.items(), key=lambda kv: (_order(kv[0][0]), kv[0][1])):
        row = {"method": method, "iteration": it, "runs": len(d["free"]), "free_transitions": int((~contact).sum()),
               "contact_transitions": int(contact.sum())}
        for k in ("free", "contact"):
            row[k], row[f"{k}_low"], row[f"{k}_high"] = bootstrap_ci(d[k])
        out.append(row)
    return out


def plot_heldout(table: list[dict], path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for ax, key, label in ((axes[0], "free", "held-out free-space (D_ST) transitions"),
                           (axes[1], "contact", "held-out contact transitions")):
        for method, rows in _by_method(table):
            _line_with_band(ax, rows, key, method)
        ax.set_title(label, fontsize=10)
        ax.set_xlabel("iteration (-1: pre-trained)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mean one-step error")
    return _finish(fig, axes, path, title)


def _by_method(table):
    for method in [m for m in METHOD_ORDER if any(r["method"] == m for r in table)]:
        yield method, [r for r in table if r["method"] == method]


def _line_with_band(ax, rows, key, method):
    """One method's mean over iterations with its 95 % CI band; returns the line."""
    return line_with_band(ax, [r["iteration"] for r in rows], [r[key] for r in rows],
                          [r[f"{key}_low"] for r in rows], [r[f"{key}_high"] for r in rows], method)


def _finish(fig, axes, path, title):
    import matplotlib.pyplot as plt

    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def plot_online(table: list[dict], path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for method, rows in _by_method(table):
        line = _line_with_band(axes[0], rows, "success", method)
        axes[1].plot([r["iteration"] for r in rows], [r["transitions_after"] for r in rows], marker="o", ms=3,
                     color=line.get_color(), label=method)
    axes[0].set_title("success of the online episodes")
    axes[0].set_ylim(-0.03, 1.03)
    axes[1].set_title("target transitions collected (after the iteration)")
    for ax in axes:
        ax.set_xlabel("iteration")
        ax.grid(alpha=0.3)
    return _finish(fig, axes, path, title)


def _fmt(x, digits=2):
    return fmt(x, digits, missing="nan")


def _thresholds(runs) -> str:
    """gamma and d_max as the runs resolved them (config.json's "thresholds": a flag's value or the
    checkpoint's calibration, with its source), or the flags' values for runs that predate it."""
    parts = []
    for key in ("gamma", "d_max"):
        values = sorted({(r["thresholds"].get(key), r["thresholds"].get(key + "_source")) for r in runs.values()},
                        key=str)
        if all(v is not None for v, _ in values):
            parts.append(f"{key} " + " / ".join(f"{v:.4g} ({src})" if src else f"{v:.4g}" for v, src in values))
        else:
            flag = {r["config"][key] for r in runs.values()}
            parts.append(f"{key} " + " / ".join(str(v) if v is not None else "not recorded" for v in sorted(flag, key=str)))
    return ", ".join(parts)


def markdown(root, runs, eval_table, online_table, test_rows, mde_rows, timing_rows, heldout_rows=()) -> str:
    cfgs = [r["config"] for r in runs.values()]
    c0 = cfgs[0]
    seeds = sorted({c["seed"] for c in cfgs})
    methods = [m for m in METHOD_ORDER if any(c["method"] == m for c in cfgs)]
    lines = [f"# Online learning sweep `{Path(root).name}`", "",
             f"Scenario `{c0['scenario']}`, methods {', '.join(methods)}, seeds {seeds}, "
             f"{c0['iterations']} iterations x {c0['episodes_per_iteration']} episodes, "
             f"{_thresholds(runs)}, phi {c0['phi']}, "
             f"planner {c0['planner_time_limit_s']} s / {c0['planner_max_extensions']} extensions.", "",
             "## Evaluation (frozen models of each iteration, fixed tasks, no random accepts)", "",
             "Mean over seeds with 95 % bootstrap CI over seeds.", "",
             "| method | iteration | episodes | success | plans reaching goal | success given plan | model error | data used |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in sorted(eval_table, key=lambda r: (r["iteration"], _order(r["method"]))):
        lines.append(f"| {r['method']} | {r['iteration']} | {r['episodes']} | {_fmt(r['success'])} "
                     f"[{_fmt(r['success_low'])}, {_fmt(r['success_high'])}] | {_fmt(r['plan_reaches_goal'])} "
                     f"[{_fmt(r['plan_reaches_goal_low'])}, {_fmt(r['plan_reaches_goal_high'])}] | "
                     f"{_fmt(r['success_given_plan'])} | {_fmt(r['model_error'], 4)} | {_fmt(r['data_used'], 0)} |")
    lines += ["", "## Tests: FOCUS against each baseline on evaluation success", "",
              "Paired by (seed, evaluation episode). McNemar exact (two-sided) over the discordant pairs; "
              "Fisher exact one-sided (FOCUS higher) on the pooled counts.", "",
              "| iteration | baseline | pairs | FOCUS | baseline | only FOCUS | only baseline | McNemar p | Fisher p |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for t in test_rows:
        lines.append(f"| {t['iteration']} | {t['baseline']} | {t['pairs']} | {_fmt(t['focus_success'])} | "
                     f"{_fmt(t['baseline_success'])} | {t['focus_only']} | {t['baseline_only']} | "
                     f"{t['mcnemar_p']:.3g} | {t['fisher_focus_greater_p']:.3g} |")
    lines += ["", "## Online (training) episodes", "",
              "| method | iteration | episodes | success [95 % CI over seeds] | transitions after |",
              "| --- | --- | --- | --- | --- |"]
    for r in online_table:
        lines.append(f"| {r['method']} | {r['iteration']} | {r['episodes']} | {_fmt(r['success'])} "
                     f"[{_fmt(r['success_low'])}, {_fmt(r['success_high'])}] | {_fmt(r['transitions_after'], 0)} |")
    if heldout_rows:
        r0 = heldout_rows[0]
        lines += ["", f"## One-step error of the fine-tuned dynamics on held-out target data "
                  f"({r0['free_transitions']} free-space, {r0['contact_transitions']} contact transitions)", "",
                  "Iteration -1 is the pre-trained model. Mean over seeds [95 % CI].", "",
                  "| method | iteration | free space (D_ST) | contact |", "| --- | --- | --- | --- |"]
        for r in heldout_rows:
            lines.append(f"| {r['method']} | {r['iteration']} | {_fmt(r['free'], 4)} [{_fmt(r['free_low'], 4)}, "
                         f"{_fmt(r['free_high'], 4)}] | {_fmt(r['contact'], 4)} [{_fmt(r['contact_low'], 4)}, "
                         f"{_fmt(r['contact_high'], 4)}] |")
    lines += ["", "## MDE accuracy at d_max and training data below gamma (mean over runs)", "",
              "| what | iteration | mean | runs |", "| --- | --- | --- | --- |"]
    for r in mde_rows:
        lines.append(f"| {r['what']} | {r['iteration']} | {_fmt(r['mean'], 3)} | {r['runs']} |")
    lines += ["", "## Wall time per iteration by phase (seconds, mean over runs; 2 runs shared the 2 cores)", "",
              "| method | runs | sim | planning | other episode work | fine-tuning | last fine-tuning | run minutes (online part) |",
              "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in timing_rows:
        lines.append(f"| {r['method']} | {r['runs']} | {_fmt(r['sim'], 1)} | {_fmt(r['planning'], 1)} | "
                     f"{_fmt(r['other'], 1)} | {_fmt(r['finetune'], 1)} | {_fmt(r['finetune_last'], 1)} | "
                     f"{_fmt(r['run_minutes'], 1)} |")
    lines += ["", "Figures: `fig4_evaluation.png`, `fig4_vs_data.png`, `online_episodes.png`"
              + (", `heldout_error.png`" if heldout_rows else "") + ".", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--root", required=True, help="a focus-drake sweep folder")
    p.add_argument("--out", required=True, help="output folder for report.md, results.json and figures")
    p.add_argument("--title", default=None)
    p.add_argument("--heldout", default=None, help="a target dataset folder for the held-out error analysis")
    args = p.parse_args(argv)
    root, out = Path(args.root), Path(args.out)
    if not root.is_dir():
        print(f"online_report: {root} is not a folder", file=sys.stderr)
        return 2
    runs = read_runs(root)
    out.mkdir(parents=True, exist_ok=True)
    eval_rows = [r for run in runs.values() for r in run["evaluation"]]
    eval_table = summarize(eval_rows) if eval_rows else []
    online_table = online_episode_table(runs)
    test_rows = tests(runs)
    mde_rows = mde_table(runs)
    timing_rows = timings(runs)
    title = args.title or f"online learning ({root.name})"
    if eval_table:
        plot_online_results(eval_table, out / "fig4_evaluation.png", title=title)
        plot_online_results(eval_table, out / "fig4_vs_data.png", title=title + ": against target data used",
                            x="data_used")
    plot_online(online_table, out / "online_episodes.png", title)
    heldout_rows = []
    if args.heldout:
        heldout_rows = heldout_table(root, runs, Path(args.heldout))
        plot_heldout(heldout_rows, out / "heldout_error.png", title)
    text = markdown(root, runs, eval_table, online_table, test_rows, mde_rows, timing_rows, heldout_rows)
    from focus_drake.data import atomic_write_bytes

    atomic_write_bytes(out / "report.md", text.encode())
    atomic_write_bytes(out / "results.json", json.dumps(
        {"evaluation": eval_table, "tests": test_rows, "online_episodes": online_table, "mde": mde_rows,
         "timings": timing_rows, "heldout": heldout_rows}, indent=1, default=float).encode())
    print(text)
    print(f"written: {out}/report.md, results.json, fig4_evaluation.png, online_episodes.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
