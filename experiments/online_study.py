"""The pre-registered online study of issue 13 (docs/online.md, "Pre-registered: the decisive
online study"): run its tiers in order, resumably, and report its tests.

    python experiments/online_study.py run --root /work/data/lead_online_study --iterations 8
    python experiments/online_study.py run --root ... --iterations 8 --tiers water
    python experiments/online_study.py report --root /work/data/lead_online_study \\
        --out docs/results/online_rope_v2 --heldout /work/data/physics_target_rope_soft_seed2

``run`` executes the study's runs two at a time (``--parallel``), in the pre-registered order
(tier by tier, seed-major within a tier), each followed by its evaluation. It is resumable:
a finished run is read from disk, an unfinished one resumes from its files (kill -9 included;
a run folder is locked by its writer, and a worker process dies with this one). ``report``
reads the run folders and writes ``README``-ready tables (``study.md``), ``study.json`` and the
Fig. 4 panels; it never runs anything.

Folders: ``ROOT/<tier>/<method>_seed<s>`` with tiers ``primary``, ``phi_global``,
``phi_const``, ``closed_loop`` (rope, ``target_rope_soft``) and ``water``
(``target_watering``). Every setting is in :func:`study_jobs`; the numbers that decide are the
ones in docs/online.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections import defaultdict
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from focus_drake.runs.stats import (EPISODE_METRICS, METHOD_COLORS, discordant_pairs, episode_metrics, fmt, fmt_p,
                                    holm, mcnemar_exact, two_level_bootstrap_ci)

SEEDS = (0, 1, 2, 3, 4)
EVAL_EPISODES = 20
EVAL_PLAN_LIMIT_S = 5.0
ROPE_SCENARIO = "target_rope_soft"
WATER_SCENARIO = "target_watering"
GAMMA_ROPE = 0.0511  # the shipped source_rope checkpoint's calibrated gamma (checked at run time)
PHI_CONST_C = round(math.log(9.0) / GAMMA_ROPE, 1)  # 43.0: weights 0.9 / 0.1 at e = 0 / 2 gamma at j = 0
TIERS = ("primary", "phi_global", "phi_const", "closed_loop", "water", "dmax_gamma")
# Exploratory, chosen after the primary tier (docs/online.md): fresh seeds, d_max = gamma.
EXPLORATORY = ("dmax_gamma",)
TIER_SEEDS = {"dmax_gamma": (100, 101, 102, 103, 104)}
METHODS = ("focus", "all_data", "all_data_no_mde")


def eval_iterations(iterations: int) -> list[int]:
    """The evaluated iterations: 0, the middle one and the last."""
    return sorted({0, (iterations - 1) // 2, iterations - 1})


def study_jobs(root: Path, iterations: int, tiers=TIERS) -> list[tuple]:
    """(run_dir, OnlineConfig dict, eval episodes, eval plan limit, eval iterations, tier) of
    every run, in the pre-registered order."""
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.config import V2_ONLINE_PHASE

    # the online phase the study ran (before issue 25 changed the defaults)
    rope = OnlineConfig(scenario=ROPE_SCENARIO, pretrained="source_rope", iterations=iterations,
                        episodes_per_iteration=10, **V2_ONLINE_PHASE)
    water = OnlineConfig(scenario=WATER_SCENARIO, pretrained="source_watering", iterations=iterations,
                         episodes_per_iteration=27, phi="5j+3", **V2_ONLINE_PHASE)
    plan = {
        "primary": [(m, rope, {}) for m in METHODS],
        "phi_global": [("focus", rope, {"phi_counter": "global"})],
        "phi_const": [("focus", rope, {"phi": f"0.5j+{PHI_CONST_C}"})],
        "closed_loop": [(m, rope, {"execution": "closed_loop", "closed_loop_every": 5}) for m in METHODS],
        "water": [(m, water, {}) for m in METHODS],
        "dmax_gamma": [(m, rope, {"d_max": GAMMA_ROPE}) for m in METHODS],
    }
    its = eval_iterations(iterations)
    jobs = []
    for tier in TIERS:
        if tier not in tiers:
            continue
        for seed in TIER_SEEDS.get(tier, SEEDS):
            for method, base, overrides in plan[tier]:
                cfg = replace(base, method=method, seed=seed, **overrides).validate()
                jobs.append((str(root / tier / f"{method}_seed{seed}"), asdict(cfg), EVAL_EPISODES,
                             EVAL_PLAN_LIMIT_S, its, tier))
    return jobs


def _init_worker(parent_pid: int) -> None:
    from focus_drake.locks import exit_with_parent
    from focus_drake.threads import use_thread_policy

    exit_with_parent(parent_pid)  # kill -9 of the study kills its runs too (they resume later)
    use_thread_policy(1)


def _job(job):
    from focus_drake.runs.sweep import run_one

    t0 = time.time()
    run_one(*job[:5])
    return job[0], time.time() - t0


def check_gamma() -> None:
    """The study's c was computed from the shipped checkpoint's gamma: refuse a different one."""
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.learning.thresholds import model_gamma
    from focus_drake.paths import resolve_model_path

    model = load_dynamics(resolve_model_path("source_rope"))
    gamma = float(model_gamma(model, model.domain))
    if abs(gamma - GAMMA_ROPE) > 5e-5:
        raise SystemExit(f"online_study: the shipped source_rope's gamma is {gamma:.4f}, the study was "
                         f"pre-registered with {GAMMA_ROPE} (phi constant c = ln 9 / gamma)")


def run(args) -> int:
    import multiprocessing as mp

    from tqdm import tqdm

    from focus_drake.runs.sweep import finished_rows

    check_gamma()
    root = Path(args.root)
    tiers = (args.tiers.split(",") if args.tiers
             else [t for t in TIERS if t != "water" and t not in EXPLORATORY])
    unknown = sorted(set(tiers) - set(TIERS))
    if unknown:
        print(f"online_study: --tiers: unknown {unknown}; known: {list(TIERS)}", file=sys.stderr)
        return 2
    jobs = study_jobs(root, args.iterations, tiers)
    todo = [j for j in jobs if finished_rows(j[0], j[1], j[2], j[4]) is None]
    log = root / "study_log.jsonl"
    root.mkdir(parents=True, exist_ok=True)
    print(f"online_study: {len(jobs)} runs, {len(jobs) - len(todo)} finished, {len(todo)} to do "
          f"(iterations {args.iterations}, evaluated {eval_iterations(args.iterations)})", flush=True)
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="online study", unit="run")
    from focus_drake.interrupts import children_ignore_ctrl_c

    ctx = mp.get_context("spawn")
    try:
        with children_ignore_ctrl_c():  # the runs' start-up (and each replacement's) ignores Ctrl-C too
            pool = ctx.Pool(max(1, min(args.parallel, len(todo) or 1)), initializer=_init_worker,
                            initargs=(os.getpid(),), maxtasksperchild=1)
        with pool:
            for run_dir, seconds in pool.imap(_job, todo, chunksize=1):
                with open(log, "a") as f:  # append-only log of finished runs (timings)
                    f.write(json.dumps({"run": run_dir, "seconds": round(seconds, 1), "finished": time.time()}) + "\n")
                bar.update(1)
                bar.set_postfix(last=f"{Path(run_dir).parent.name}/{Path(run_dir).name} {seconds / 60:.1f} min")
    finally:
        bar.close()  # before an interruption's line, not after it at exit
    return 0


# ------------------------------------------------------------------------------------------
# report
# ------------------------------------------------------------------------------------------
def read_eval(run_dir: Path) -> dict:
    """{(iteration, eval episode): row} of one run."""
    out = {}
    for p in sorted((run_dir / "evaluation").glob("eval_*.json")):
        r = json.loads(p.read_text())
        out[int(r["iteration"]), int(r["eval_episode"])] = r
    return out


def compare(a: dict, b: dict, iterations) -> dict:
    """Paired comparison of two arms ({seed: {(it, e): row}}) on success over the (seed, it, e)
    keys both have, at ``iterations``."""
    keys = sorted(k for s in a if s in b for k in ((s,) + ie for ie in a[s] if ie in b[s] and ie[0] in iterations))
    sa = [bool(a[k[0]][k[1:]]["success"]) for k in keys]
    sb = [bool(b[k[0]][k[1:]]["success"]) for k in keys]
    diff = defaultdict(list)
    for k, x, y in zip(keys, sa, sb):
        diff[k[0]].append(float(x) - float(y))
    d, lo, hi = two_level_bootstrap_ci(diff)
    a_only, b_only = discordant_pairs(sa, sb)
    return {"pairs": len(keys), "a": float(np.mean(sa)) if keys else float("nan"),
            "b": float(np.mean(sb)) if keys else float("nan"), "difference": d, "diff_low": lo, "diff_high": hi,
            "a_only": a_only, "b_only": b_only,
            "p_mcnemar": mcnemar_exact(sa, sb) if keys else float("nan"),
            "seeds": sorted({k[0] for k in keys})}


def arm_table(arms: dict, its) -> list[dict]:
    """Per arm and evaluated iteration: every metric of :func:`focus_drake.runs.stats.episode_metrics`
    (mean over the episodes of the finished seeds, 95 % two-level bootstrap CI: seeds, then
    episodes)."""
    rows = []
    for name, arm in arms.items():
        for it in its:
            per = {m: defaultdict(list) for m in EPISODE_METRICS}
            n, plan_total, actions_total = 0, 0.0, 0
            for s, ev in arm.items():
                for (i, e), r in ev.items():
                    if i != it:
                        continue
                    n += 1
                    for key, value in episode_metrics(r).items():
                        per[key][s].append(value)
                    plan_total += float(r.get("planning_seconds", 0.0))
                    actions_total += int(r.get("transitions", 0))
            if not n:
                continue
            # Planning cost per executed action (the closed-loop tier's cost): a ratio of sums.
            row = {"arm": name, "iteration": it, "episodes": n, "seeds": len(arm),
                   "planning_seconds_per_action": plan_total / actions_total if actions_total else float("nan")}
            for key, vals in per.items():
                m, lo, hi = two_level_bootstrap_ci(vals, samples=2000)
                row[key], row[key + "_low"], row[key + "_high"] = m, lo, hi
            rows.append(row)
    return rows


def tier_figure_arms(arms: dict, tier: str, base: str) -> tuple[dict, list[int]]:
    """The arms of one tier's figure: the tier's own arms, and the base tier's arms restricted to
    the seeds the tier has finished, so that a partial tier is drawn beside the same seeds (a tier
    on seeds of its own, like the exploratory ``dmax_gamma``, is drawn alone)."""
    own = {a: v for a, v in arms.items() if a.startswith(tier + "/")}
    seeds = sorted({s for v in own.values() for s in v})
    out = dict(own)
    for a, v in arms.items():
        if a.startswith(base + "/"):
            same = {s: ev for s, ev in v.items() if s in seeds}
            if same:
                out[a] = same
    return out, seeds


TIER_LINESTYLES = {"primary": "-", "water": "-", "closed_loop": "--", "phi_global": ":", "phi_const": "-.",
                   "dmax_gamma": (0, (6, 2, 1, 2, 1, 2))}


def plot(rows: list[dict], path: Path, title: str, x: str = "iteration", error_unit: str = "m") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (("success", "success rate"), ("reach", "plans reaching the goal"),
              ("given", "success | a plan reaches the goal"), ("model_error", f"model error along actions ({error_unit})"))
    fig, axes = plt.subplots(1, 4, figsize=(17, 3.9))
    for ax, (key, label) in zip(axes, panels):
        for arm in sorted({r["arm"] for r in rows}):
            rs = sorted((r for r in rows if r["arm"] == arm), key=lambda r: r[x])
            xs = np.array([r[x] for r in rs], float)
            n = max(r["seeds"] for r in rs)
            tier, method = arm.split("/", 1)
            # Colour = method (as in every other report), line style = tier: a method's arms in
            # different tiers read as one family.
            (line,) = ax.plot(xs, [r[key] for r in rs], marker="o", ms=3, color=METHOD_COLORS.get(method),
                              linestyle=TIER_LINESTYLES.get(tier, "-"),
                              label=f"{arm} ({n} seed{'s' * (n != 1)})")
            ax.fill_between(xs, [r[key + "_low"] for r in rs], [r[key + "_high"] for r in rs],
                            color=line.get_color(), alpha=0.15, linewidth=0)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("online iteration" if x == "iteration" else "target transitions used")
        ax.grid(alpha=0.3)
    # One legend for the four panels, below them (inside a panel it hid the curves).
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 4), fontsize=8, frameon=False)
    fig.suptitle(title + " (95 % two-level bootstrap CI)", fontsize=10)
    fig.tight_layout(rect=(0, 0.06 * ((len(labels) + 3) // 4), 1, 1))
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def online_data_table(root: Path, domain: str, finished=None) -> list[dict]:
    """Per arm and iteration (means over the runs that finished it): online success, contact
    share of the new transitions, fraction below gamma and MDE label mean after the fine-tune."""
    acc = defaultdict(lambda: defaultdict(list))
    for cfg_path in sorted(root.glob("*/*_seed*/config.json")):
        run_dir = cfg_path.parent
        tier = run_dir.parent.name
        if tier not in TIERS or (domain == "rope") == (tier == "water"):
            continue
        config = json.loads(cfg_path.read_text())["config"]
        method = config["method"]
        if finished is not None and (f"{tier}/{method}", int(config["seed"])) not in finished:
            continue
        episodes = defaultdict(list)
        for p in sorted((run_dir / "episodes").glob("episode_*.json")):
            r = json.loads(p.read_text())
            episodes[int(r["iteration"])].append(r)
        for p in sorted((run_dir / "iterations").glob("iteration_*.json")):
            rec = json.loads(p.read_text())
            it = int(rec["iteration"])
            rows = episodes.get(it, [])
            n = sum(int(r["transitions"]) for r in rows)
            key = (f"{tier}/{method}", it)
            acc[key]["online_success"].append(np.mean([bool(r["success"]) for r in rows]) if rows else np.nan)
            acc[key]["contact_share"].append(sum(int(r["contact_transitions"]) for r in rows) / n if n else np.nan)
            acc[key]["below_gamma"].append(float(rec.get("fraction_below_gamma", np.nan)))
            acc[key]["mde_label_mean"].append(float(rec.get("mde", {}).get("label_mean", np.nan)))
    out = []
    for (arm, it), vals in sorted(acc.items()):
        row = {"arm": arm, "iteration": it, "seeds": len(vals["online_success"])}
        for k, v in vals.items():
            v = np.asarray(v, float)
            row[k] = float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
        out.append(row)
    return out


def report(args) -> int:
    from focus_drake.data import atomic_write_bytes

    root, out = Path(args.root), Path(args.out)
    arms: dict[str, dict] = {}
    configs = {}
    in_progress = []
    for cfg_path in sorted(root.glob("*/*_seed*/config.json")):
        run_dir = cfg_path.parent
        tier = run_dir.parent.name
        if tier not in TIERS or (args.domain == "rope") == (tier == "water"):
            continue
        cfg = json.loads(cfg_path.read_text())
        method, seed = cfg["config"]["method"], int(cfg["config"]["seed"])
        ev = read_eval(run_dir)
        wanted = len(eval_iterations(int(cfg["config"]["iterations"]))) * EVAL_EPISODES
        if len(ev) < wanted:  # only finished runs count (every evaluation episode on disk)
            in_progress.append(f"{tier}/{run_dir.name} ({len(ev)}/{wanted} evaluation episodes)")
            continue
        arms.setdefault(f"{tier}/{method}", {})[seed] = ev
        configs[f"{tier}/{method}"] = cfg
    if not arms:
        print(f"online_study report: no evaluated runs under {root}", file=sys.stderr)
        return 2
    iterations = max(int(c["config"]["iterations"]) for c in configs.values())
    its = eval_iterations(iterations)
    last = its[-1]
    base = "water" if args.domain == "water" else "primary"
    comparisons = [
        # (label, arm a, arm b, primary?)
        ("FOCUS vs AllData", f"{base}/focus", f"{base}/all_data", True),
        ("FOCUS vs AllDataNoMDE", f"{base}/focus", f"{base}/all_data_no_mde", True),
        ("AllData vs AllDataNoMDE", f"{base}/all_data", f"{base}/all_data_no_mde", False),
    ]
    if args.domain == "rope":
        comparisons += [
            ("phi global vs FOCUS (per fine-tune)", "phi_global/focus", "primary/focus", False),
            ("phi global vs AllData", "phi_global/focus", "primary/all_data", False),
            (f"phi 0.5j+{PHI_CONST_C} vs FOCUS (0.5j)", "phi_const/focus", "primary/focus", False),
            (f"phi 0.5j+{PHI_CONST_C} vs AllData", "phi_const/focus", "primary/all_data", False),
            ("closed loop: FOCUS vs AllData", "closed_loop/focus", "closed_loop/all_data", False),
            ("closed loop: FOCUS vs AllDataNoMDE", "closed_loop/focus", "closed_loop/all_data_no_mde", False),
            ("FOCUS closed vs open loop", "closed_loop/focus", "primary/focus", False),
            ("AllData closed vs open loop", "closed_loop/all_data", "primary/all_data", False),
            ("AllDataNoMDE closed vs open loop", "closed_loop/all_data_no_mde", "primary/all_data_no_mde", False),
            ("EXPLORATORY d_max = gamma: FOCUS vs AllData", "dmax_gamma/focus", "dmax_gamma/all_data", False),
            ("EXPLORATORY d_max = gamma: FOCUS vs AllDataNoMDE", "dmax_gamma/focus", "dmax_gamma/all_data_no_mde", False),
        ]
    tests = []
    for label, a, b, primary in comparisons:
        if a not in arms or b not in arms:
            continue
        for it in its + ["pooled"]:
            sel = its if it == "pooled" else [it]
            c = compare(arms[a], arms[b], sel)
            if c["pairs"]:
                tests.append({"comparison": label, "a": a, "b": b, "iteration": it,
                              "primary": primary and it == last, **c})
    prim = [t for t in tests if t["primary"]]
    for t, adj in zip(prim, holm([t["p_mcnemar"] for t in prim])):
        t["p_holm"] = adj
    table = arm_table(arms, its)
    out.mkdir(parents=True, exist_ok=True)
    title = f"online study, {args.domain} ({ROPE_SCENARIO if args.domain == 'rope' else WATER_SCENARIO})"
    # The rope's distance is metres; the watering domain's a weighted L1 over position, angle and volumes.
    unit = "m" if args.domain == "rope" else "weighted L1"
    plot(table, out / "fig4_evaluation.png", title, error_unit=unit)
    plot(table, out / "fig4_vs_data.png", title + ", against data used", x="data_used", error_unit=unit)
    for tier in sorted({a.split("/")[0] for a in arms} - {base}):
        sub_arms, seeds = tier_figure_arms(arms, tier, base)
        plot(arm_table(sub_arms, its), out / f"fig4_{tier}.png",
             f"{title}: {tier} against {base}, seeds {seeds}", error_unit=unit)

    data_rows = online_data_table(root, args.domain, finished={(a, seed) for a, v in arms.items() for seed in v})
    complete = {a: sorted(v) for a, v in arms.items()}
    lines = [f"# {title}: pre-registered tests", "",
             f"Generated by `python experiments/online_study.py report --root {root} --out {out}"
             + (f" --heldout {args.heldout}" if args.heldout else "") + (" --domain water" if args.domain == "water" else "") + "`.",
             f"Iterations {iterations}; evaluated after {its}; {EVAL_EPISODES} evaluation episodes per seed.",
             "Finished runs (seeds) per arm: " + "; ".join(f"{a} {s}" for a, s in complete.items()) + ".",
             "Not counted (unfinished): " + (", ".join(in_progress) if in_progress else "none") + ".", "",
             "## Evaluation success and Fig. 4 metrics (mean, 95 % two-level bootstrap CI)", "",
             f"| arm | iteration | episodes | data used | success | plans reaching goal | success given plan | model error ({unit}) | planning s / episode | planning s / action |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in table:
        lines.append(f"| {r['arm']} | {r['iteration']} | {r['episodes']} | {r['data_used']:.0f} | "
                     f"{fmt(r['success'])} [{fmt(r['success_low'])}, {fmt(r['success_high'])}] | "
                     f"{fmt(r['reach'])} [{fmt(r['reach_low'])}, {fmt(r['reach_high'])}] | "
                     f"{fmt(r['given'])} [{fmt(r['given_low'])}, {fmt(r['given_high'])}] | "
                     f"{fmt(r['model_error'], 3)} [{fmt(r['model_error_low'], 3)}, {fmt(r['model_error_high'], 3)}] | "
                     f"{fmt(r['planning_seconds'], 1)} | {fmt(r['planning_seconds_per_action'], 2)} |")
    lines += ["", "## Paired tests (exact two-sided McNemar over (seed, evaluation episode))", "",
              "| comparison | iteration | pairs | success a | success b | a - b [95 % CI] | a only / b only | p | Holm p |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for t in tests:
        mark = " **(primary)**" if t["primary"] else ""
        lines.append(f"| {t['comparison']}{mark} | {t['iteration']} | {t['pairs']} | {fmt(t['a'])} | {fmt(t['b'])} | "
                     f"{fmt(t['difference'])} [{fmt(t['diff_low'])}, {fmt(t['diff_high'])}] | {t['a_only']} / {t['b_only']} | "
                     f"{fmt_p(t['p_mcnemar'])} | {fmt_p(t['p_holm']) if 'p_holm' in t else ''} |")
    lines += ["", "## The online data (training episodes; descriptive, not a pre-registered test)", "",
              "Per arm and iteration, means over seeds: the online episodes' success, the share of the "
              "iteration's new transitions in contact, and after that iteration's fine-tune the share of "
              "all data so far below gamma and the MDE's mean label (the fine-tuned model's error).", "",
              "| arm | iteration | seeds | online success | contact share | below gamma after fine-tune | MDE label mean (m) |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in data_rows:
        lines.append(f"| {r['arm']} | {r['iteration']} | {r['seeds']} | {fmt(r['online_success'])} | "
                     f"{fmt(r['contact_share'])} | {fmt(r['below_gamma'])} | {fmt(r['mde_label_mean'], 3)} |")
    lines += ["", "## The evaluation planners' trees (descriptive)", "",
              "Per arm and evaluated iteration, over every plan of the finished runs' evaluation episodes: "
              "the median and 90th percentile of the tree size, and how the plans stopped.", "",
              "| arm | iteration | plans | tree size median / p90 | not progressing | time limit | extension limit | goal reached (in the model) |",
              "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for arm, arm_runs in arms.items():
        for it in its:
            recs = [q for ev in arm_runs.values() for (i, _), r in ev.items() if i == it for q in r.get("plan_records", [])]
            if not recs:
                continue
            sizes = np.array([q["tree_size"] for q in recs], float)
            share = {k: np.mean([q["stop_reason"] == k for q in recs]) for k in
                     ("not_progressing", "time_limit", "max_extensions", "goal_reached")}
            lines.append(f"| {arm} | {it} | {len(recs)} | {np.median(sizes):.0f} / {np.percentile(sizes, 90):.0f} | "
                         f"{share['not_progressing']:.2f} | {share['time_limit']:.2f} | {share['max_extensions']:.2f} | "
                         f"{share['goal_reached']:.2f} |")
    base_arms = [f"{base}/{m}" for m in METHODS]
    complete_tier = all(sorted(arms.get(a, {})) == list(SEEDS) for a in base_arms)
    holds = complete_tier and len(prim) == 2 and all(t["a"] > t["b"] and t["p_holm"] < 0.05 for t in prim)
    seeds_done = sorted(set.intersection(*(set(arms.get(a, {})) for a in base_arms)))
    lines += ["", f"**Pre-registered decision** (FOCUS above both baselines at iteration {last}, Holm p < 0.05, "
              f"on the complete tier of seeds {list(SEEDS)}): "
              + (("the paper's claim **holds**." if holds else "the paper's claim **does not hold** here.")
                 if complete_tier else
                 f"**not decided**: the {base} tier is incomplete (all three methods finished for seeds "
                 f"{seeds_done}); the tables above are interim and descriptive.")]
    text = "\n".join(lines) + "\n"
    atomic_write_bytes(out / "study.md", text.encode())
    atomic_write_bytes(out / "study.json", json.dumps({"iterations": iterations, "evaluated": its, "arms": complete,
                                                       "not_counted": in_progress,
                                                       "table": table, "tests": tests, "tier_complete": complete_tier,
                                                       "decision_holds": holds if complete_tier else None,
                                                       "online_data": data_rows},
                                                      indent=1, default=float).encode())
    print(text)
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="verb", required=True)
    r = sub.add_parser("run", help="run (or resume) the study's runs in the pre-registered order")
    r.add_argument("--root", required=True, help="study folder (one sub-folder per tier)")
    r.add_argument("--iterations", type=int, required=True, help="online iterations per run (pre-registered rule)")
    r.add_argument("--tiers", default=None, help=f"comma-separated subset of {','.join(TIERS)} "
                                                  "(default: the pre-registered rope tiers, in order; water and the exploratory dmax_gamma only when named)")
    r.add_argument("--parallel", type=int, default=2, help="runs at a time (one process each, one thread)")
    q = sub.add_parser("report", help="tables, tests and figures from the run folders")
    q.add_argument("--root", required=True)
    q.add_argument("--out", required=True)
    q.add_argument("--domain", choices=("rope", "water"), default="rope")
    q.add_argument("--heldout", default=None, help="(recorded in the command line; run experiments/online_report.py "
                                                   "--heldout per tier for the held-out error tables)")
    args = p.parse_args(argv)
    if args.verb == "run":
        if args.iterations < 1 or args.parallel < 1:
            print("online_study: --iterations and --parallel must be >= 1", file=sys.stderr)
            return 2
        from focus_drake.interrupts import ctrl_c_once

        # A second Ctrl-C during the clean-up is ignored (focus_drake.interrupts).
        with ctrl_c_once(keep_ignoring=argv is None):
            try:
                return run(args)
            except KeyboardInterrupt:  # Ctrl-C: the pool's workers are ended, every file is atomic
                print(f"online_study: interrupted; the same command resumes from {args.root}",
                      file=sys.stderr, flush=True)
                return 130
    return report(args)


if __name__ == "__main__":
    sys.exit(main())
