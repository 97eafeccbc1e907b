"""Exploratory (docs/results/mde_unselected_v3/README.md, planned before computing): are the v3
rope tier's MDEs optimistic on edges the planner did not select?

For each FOCUS and AllData run of the rope tier and each iteration i in 0, 6, 13, 18, the run's
dynamics_i and mde_i (the pair iteration i + 1 planned with) label and predict the held-out
target set's random-action edges, as the fine-tune labels its own (open loop, the run's
window). Beside it: the same pair on iteration i + 1's executed edges, as the study recorded it
(``mde_calibration.held_out`` of record i + 1, from the digests), and recomputed here from the
run folder with this checkout's code, which checks that this code labels and predicts as the
study's did.

    python experiments/mde_unselected.py --runs /work/study/v3/primary --digests docs/results \\
        --heldout docs/results/online_rope_v3/heldout_bay2_seed2 --out docs/results/mde_unselected_v3

Writes ``results.json``, ``table.md`` and ``calibration.png`` under ``--out`` (the folder may
hold the plan's README; an existing results.json is not overwritten). Needs the run folders
(their models are not committed); one thread, about 30 s.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

METHODS = ("focus", "all_data")
SEEDS = (200, 201, 202, 203, 204)
ITERATIONS = (0, 6, 13, 18)
CALIBRATED = (0.67, 1.5)  # the plan's band for the free-space ratio of means
NEEDED = 30  # of the 40 cells, for either reading


def _figures(cal: dict) -> dict:
    """The plan's three measures from a ``calibration`` dict."""
    def ratio(part):
        return (cal.get(part) or {}).get("ratio_of_means")

    return {"free_ratio": ratio("free_space"), "contact_ratio": ratio("contact"),
            "accepted_above_d_max": cal.get("accepted_above_d_max"),
            # context, added after the first result (not in the plan): the labels' level and base rate
            # (results.json lists these names under "added_after_result")
            "mean_label": cal.get("mean_label"), "labels_below_d_max": cal.get("labels_below_d_max"),
            "predicted_below_d_max": cal.get("predicted_below_d_max"),
            "free_edges": (cal.get("free_space") or {}).get("edges", 0),
            "contact_edges": (cal.get("contact") or {}).get("edges", 0)}


def cell(run_dir: Path, digest: dict, i: int, heldout) -> dict:
    """One (run, iteration) cell: the unselected edges' figures, the recorded selected ones,
    and the selected ones recomputed here."""
    from focus_drake.learning.mde.calibration import calibration
    from focus_drake.runs.online.episode import load_dynamics_checkpoint, load_mde_checkpoint
    from focus_drake.runs.online.finetune import _iteration_transitions, mde_labels
    from focus_drake.runs.online.run_folder import dynamics_path, mde_path, read_config

    cfg = read_config(run_dir)
    record = next((r for r in digest["iterations"] if r["iteration"] == i + 1), None)
    recorded = None if record is None else (record.get("mde_calibration") or {}).get("held_out")
    if recorded is None or recorded.get("mde_iteration") != i:
        raise SystemExit(f"mde_unselected: {run_dir.name}: record {i + 1} holds no held-out calibration of mde_{i:03d}")
    d_max = recorded["d_max"]
    dynamics = load_dynamics_checkpoint(dynamics_path(run_dir, i), None)
    mde = load_mde_checkpoint(mde_path(run_dir, i), dynamics.domain)
    ds, contact, _ = mde_labels(cfg, dynamics.domain, dynamics.predict, heldout)
    unselected = calibration(mde.predict_on(ds), ds.labels, d_max, contact)
    executed = _iteration_transitions(run_dir, cfg, i + 1)
    ds, contact, _ = mde_labels(cfg, dynamics.domain, dynamics.predict, executed)
    again = calibration(mde.predict_on(ds), ds.labels, d_max, contact)
    return {"d_max": d_max, "unselected": _figures(unselected), "selected": _figures(recorded),
            "selected_recomputed": _figures(again),
            "recomputed_mean_label_difference": abs(again["mean_label"] - recorded["mean_label"]),
            "recomputed_mean_predicted_difference": abs(again["mean_predicted"] - recorded["mean_predicted"])}


def reading(cells: list[dict]) -> dict:
    """The plan's reading rule over the cells."""
    lo, hi = CALIBRATED
    calibrated = [c for c in cells if c["unselected"]["free_ratio"] is not None
                  and lo <= c["unselected"]["free_ratio"] <= hi]
    selection = [c for c in calibrated if c["selected"]["free_ratio"] is not None and c["selected"]["free_ratio"] < lo]
    under = [c for c in cells if c["unselected"]["free_ratio"] is not None and c["unselected"]["free_ratio"] < lo]
    if len(calibrated) >= NEEDED and len(selection) == len(calibrated):
        verdict = "S"
    elif len(under) >= NEEDED:
        verdict = "M"
    else:
        verdict = "mixed"
    return {"cells": len(cells), "calibrated_on_unselected": len(calibrated),
            "of_those_selected_below": len(selection), "under_predicting_on_unselected": len(under),
            "verdict": verdict}


WORDS = {"S": "(S) selection is the leading explanation",
         "M": "(M) the MDE under-predicts on edges it did not pick too",
         "mixed": "mixed: neither reading reaches 30 of 40 cells"}


def _f(x, digits=2):
    return "-" if x is None else f"{x:.{digits}f}"


def _by_method_and_iteration(cells: list[dict], columns: list[tuple[str, str, int]]) -> list[str]:
    """A markdown table of the median over the seeds of each (key, header, digits) column, on
    the unselected and the selected edges, per method and iteration."""
    head = " | ".join(f"{name}, unselected | selected" for _, name, _ in columns)
    lines = [f"| method | i | {head} |", "| --- | --- |" + " --- | --- |" * len(columns)]
    for m in METHODS:
        for i in ITERATIONS:
            group = [c for c in cells if c["method"] == m and c["iteration"] == i]
            row = []
            for key, _, digits in columns:
                for side in ("unselected", "selected"):
                    v = [c[side][key] for c in group if c[side][key] is not None]
                    row.append(_f(float(np.median(v)) if v else None, digits))
            lines.append(f"| {m} | {i} | " + " | ".join(row) + " |")
    return lines


def table(cells: list[dict], verdict: dict) -> str:
    lines = ["| method | seed | i | d_max | free ratio, unselected | selected (recorded) | contact ratio, unselected "
             "| selected | accepted above d_max, unselected | selected |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for c in cells:
        u, s = c["unselected"], c["selected"]
        lines.append(f"| {c['method']} | {c['seed']} | {c['iteration']} | {c['d_max']:.4f} | {_f(u['free_ratio'])} | "
                     f"{_f(s['free_ratio'])} | {_f(u['contact_ratio'])} | {_f(s['contact_ratio'])} | "
                     f"{_f(u['accepted_above_d_max'])} | {_f(s['accepted_above_d_max'])} |")
    lines += ["", "Per method and iteration (median over the 5 seeds):", ""]
    lines += _by_method_and_iteration(cells, [("free_ratio", "free ratio", 2), ("contact_ratio", "contact ratio", 2),
                                              ("accepted_above_d_max", "accepted above d_max", 2)])
    lines += ["", "Context, added after the first result (not in the plan): the labels' level and how many are "
              "below d_max (median over the 5 seeds).", ""]
    lines += _by_method_and_iteration(cells, [("mean_label", "mean label (m)", 3),
                                              ("labels_below_d_max", "labels below d_max", 2),
                                              ("predicted_below_d_max", "predicted below d_max", 2)])
    worst = max(max(c["recomputed_mean_label_difference"], c["recomputed_mean_predicted_difference"]) for c in cells)
    lines += ["", f"Reading (the plan's rule): {verdict['calibrated_on_unselected']} of {verdict['cells']} cells "
              f"calibrated on unselected edges (free-space ratio in [{CALIBRATED[0]}, {CALIBRATED[1]}]), "
              f"{verdict['of_those_selected_below']} of them below {CALIBRATED[0]} on the selected edges; "
              f"{verdict['under_predicting_on_unselected']} under {CALIBRATED[0]} on unselected edges: "
              f"**{WORDS[verdict['verdict']]}**.", "",
              f"This code against the study's record, on the selected edges: the largest difference of a mean label "
              f"or a mean prediction over the {len(cells)} cells is {worst:.2e} m."]
    return "\n".join(lines) + "\n"


def plot(cells: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from focus_drake.data import save_figure
    from focus_drake.runs.stats import METHOD_COLORS

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    for ax, key, title in ((axes[0], "free_ratio", "free space"), (axes[1], "contact_ratio", "contact")):
        for m, marker in zip(METHODS, ("o", "s")):
            pts = [(c["selected"][key], c["unselected"][key]) for c in cells
                   if c["method"] == m and c["selected"][key] is not None and c["unselected"][key] is not None]
            if pts:
                x, y = zip(*pts)
                ax.scatter(x, y, marker=marker, color=METHOD_COLORS.get(m), label=m, alpha=0.8)
        ax.axhspan(*CALIBRATED, color="0.9", zorder=0, label="calibrated band (plan)")
        ax.plot([0, 2], [0, 2], color="0.5", lw=0.8, ls="--")
        ax.set_xlabel("predicted / label, executed (selected) edges")
        ax.set_ylabel("predicted / label, held-out (unselected) edges")
        ax.set_title(f"MDE ratio of means, {title}")
        ax.set_xlim(0, 2)
        ax.set_ylim(0, max(2.0, max((c["unselected"][key] or 0) for c in cells) * 1.05))
        ax.legend(fontsize=8)
    fig.suptitle("Exploratory: v3 rope MDEs on edges the planner did and did not pick (i = 0, 6, 13, 18)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", required=True, help="the rope tier's run folders (the study's ROOT/primary)")
    p.add_argument("--digests", required=True, help="the checkout's docs/results (online_rope_v3/runs/primary)")
    p.add_argument("--heldout", required=True, help="the pre-registered held-out set (online_rope_v3/heldout_bay2_seed2)")
    p.add_argument("--out", required=True, help="folder for results.json, table.md and calibration.png")
    args = p.parse_args(argv)
    out = Path(args.out)
    if (out / "results.json").exists():
        print(f"mde_unselected: --out: {out / 'results.json'} exists; choose another folder", file=sys.stderr)
        return 2
    if not (Path(args.heldout) / "manifest.json").is_file():
        print(f"mde_unselected: --heldout: {args.heldout} is not a dataset folder (no manifest.json)", file=sys.stderr)
        return 2
    import torch
    from tqdm import tqdm

    from focus_drake.data import atomic_write_bytes, load_transitions

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from online_study import read_digest, v3_digest_path

    torch.set_num_threads(1)
    jobs = [(m, s, i) for m in METHODS for s in SEEDS for i in ITERATIONS]
    for m, s, _ in jobs:
        run_dir, digest = Path(args.runs) / f"{m}_seed{s}", v3_digest_path(Path(args.digests), "primary", m, s)
        for path, flag in ((run_dir / "config.json", "--runs"), (digest, "--digests")):
            if not path.is_file():
                print(f"mde_unselected: {flag}: {path} is missing", file=sys.stderr)
                return 2
    heldout = load_transitions(args.heldout)
    digests, cells = {}, []
    for m, s, i in tqdm(jobs, desc="MDE cells", unit="cell"):
        if (m, s) not in digests:
            digests[m, s] = read_digest(v3_digest_path(Path(args.digests), "primary", m, s))
        c = cell(Path(args.runs) / f"{m}_seed{s}", digests[m, s], i, heldout)
        cells.append({"method": m, "seed": s, "iteration": i, **c})
    verdict = reading(cells)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "table.md", table(cells, verdict).encode())
    plot(cells, out / "calibration.png")
    atomic_write_bytes(out / "results.json", json.dumps({"cells": cells, "reading": verdict, "added_after_result": [
        "mean_label", "labels_below_d_max", "predicted_below_d_max", "selected_recomputed",
        "recomputed_mean_label_difference", "recomputed_mean_predicted_difference"],
                                                         "heldout": Path(args.heldout).name}, indent=1).encode())
    print(f"mde_unselected: {WORDS[verdict['verdict']]}; {out}/table.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
