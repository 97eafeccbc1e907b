"""Compact per-epoch record and a cross-target summary of finished validation runs.

``focus-drake validate`` writes ``histories.json`` (every epoch record of every method and seed,
a few hundred kB). For a results folder this keeps what the paper's Fig. 7 reads from it, as
small JSON: per method the fraction of training transitions with e < gamma per epoch (mean,
min, max and per seed), and FOCUS's weight histograms and mean weight per epoch (mean over seeds)
with phi at the end of each epoch. With several runs it also draws one figure comparing their
methods (mean one-step error on the free-space validation transitions with its 95% CI,
relative to the pre-trained model) and writes their headline numbers side by side.

    python experiments/validation_summary.py RUN_DIR [RUN_DIR ...] [--per-epoch-into DIR ...]
        [--figure summary.png --json summary.json --labels rope,soft,water]

Reads only what the runs wrote; computes no new statistic (the CIs and p-values are the runs').
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def per_epoch(run_dir: Path) -> dict:
    h = json.loads((run_dir / "histories.json").read_text())
    res = json.loads((run_dir / "results.json").read_text())
    out = {"run": str(run_dir), "gamma": res["gamma"], "gamma_source": res.get("gamma_source"),
           "phi": res["phi"], "step_counter": res.get("step_counter"), "methods": {}}
    for method, runs in h.items():
        frac = np.array([[r["fraction_below_gamma"] for r in run["epochs"]] for run in runs])
        out["methods"][method] = {
            "seeds": [run["seed"] for run in runs],
            "steps_per_fine_tune": [run["steps"] for run in runs],
            "fraction_below_gamma_per_epoch": {
                "mean": frac.mean(axis=0).round(4).tolist(), "min": frac.min(axis=0).round(4).tolist(),
                "max": frac.max(axis=0).round(4).tolist(), "per_seed": frac.round(4).tolist()},
            "val_mean_error_per_epoch": np.mean(
                [[r["val_mean_error"] for r in run["epochs"]] for run in runs], axis=0).round(5).tolist(),
        }
    focus = h["focus"]
    hist = np.array([[r["weight_hist"] for r in run["epochs"]] for run in focus], dtype=float)
    out["focus_weights"] = {
        "bin_edges": focus[0]["weight_bin_edges"],
        "histogram_per_epoch_mean_over_seeds": hist.mean(axis=0).round(1).tolist(),
        "mean_weight_per_epoch": np.mean([[r["mean_weight"] for r in run["epochs"]] for run in focus],
                                         axis=0).round(4).tolist(),
        "phi_per_epoch": [r["phi"] for r in focus[0]["epochs"]],
        "step_per_epoch": [r["step"] for r in focus[0]["epochs"]],
    }
    return out


def headline(run_dir: Path) -> dict:
    from focus_drake.runs.validation.report import recorded_verdict

    res = json.loads((run_dir / "results.json").read_text())
    frac = res["focus_fraction_below_gamma_per_epoch"]
    return {
        "run": str(run_dir), "domain": res["domain"], "gamma": res["gamma"], "gamma_source": res.get("gamma_source"),
        "phi": res["phi"], "train_transitions": res["train_transitions"],
        "validation_transitions": res["validation_transitions"],
        "pretrained_mean_error": res["pretrained"]["validation_mean_error"],
        "methods": {m: {"mean_error": s["mean_error"], "ci95": s["ci95"], "per_seed": s["per_seed_mean_error"]}
                    for m, s in res["methods"].items()},
        "focus_vs": {b: {k: t.get(k) for k in ("p_two_sided", "p_focus_lower", "fraction_focus_lower",
                                                "per_seed_focus_lower", "per_seed_p_two_sided", "pairs")}
                     for b, t in res["focus_vs"].items()},
        "focus_fraction_below_gamma": {"epoch0": frac[0], "epoch1": frac[1] if len(frac) > 1 else None,
                                       "last": frac[-1]},
        "claim_holds": recorded_verdict(res),  # right also for runs made without a baseline
        "diverged": res.get("diverged", {}),
    }


def figure(rows: list, labels: list, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(rows), figsize=(4.2 * len(rows), 3.8), squeeze=False)
    for ax, row, label in zip(axes[0], rows, labels):
        methods = sorted(row["methods"], key=lambda m: (m != "focus", m))  # FOCUS first
        base = row["pretrained_mean_error"]
        for i, m in enumerate(methods):
            mean = row["methods"][m]["mean_error"]
            lo, hi = row["methods"][m]["ci95"]
            ax.errorbar([i], [mean / base], yerr=[[(mean - lo) / base], [(hi - mean) / base]], fmt="o",
                        capsize=4, color=f"C{i}")
            ax.plot(np.full(len(row["methods"][m]["per_seed"]), i + 0.15),
                    np.array(row["methods"][m]["per_seed"]) / base, ".", color=f"C{i}", alpha=0.6)
        ax.axhline(1.0, color="k", ls="--", lw=0.8, label="pre-trained (no adaptation)")
        ax.set_xticks(range(len(methods)), labels=[m.replace("_", "\n") for m in methods], fontsize=8)
        ax.set_xlim(-0.5, len(methods) - 0.5)
        p = ", ".join(f"{b.split('_')[0]}: p={t['p_two_sided']:.1e}" for b, t in row["focus_vs"].items())
        ax.set_title(f"{label} (gamma {row['gamma']:.3g})\nFOCUS vs {p}", fontsize=8)
        ax.set_ylabel("mean validation error / pre-trained's")
        ax.legend(fontsize=7)
    fig.suptitle("Offline validation: mean one-step error on free-space validation transitions, "
                 "95% CI (dots: seeds)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="finished validation run folders")
    p.add_argument("--per-epoch-into", nargs="*", default=None,
                   help="for each run, a folder to write its per_epoch.json into (same order)")
    p.add_argument("--figure", default=None, help="cross-run comparison figure (PNG)")
    p.add_argument("--json", default=None, help="cross-run headline numbers (JSON)")
    p.add_argument("--labels", default=None, help="comma-separated run labels for the figure")
    args = p.parse_args(argv)
    runs = [Path(r) for r in args.runs]
    for r in runs:
        for f in ("results.json", "histories.json"):
            if not (r / f).exists():
                print(f"validation_summary: {r}: no {f} (not a finished validation run)", file=sys.stderr)
                return 2
    if args.per_epoch_into is not None:
        if len(args.per_epoch_into) != len(runs):
            print(f"validation_summary: --per-epoch-into: give one folder per run ({len(runs)})", file=sys.stderr)
            return 2
        from focus_drake.data import atomic_write_json

        for r, d in zip(runs, args.per_epoch_into):
            Path(d).mkdir(parents=True, exist_ok=True)
            atomic_write_json(Path(d) / "per_epoch.json", per_epoch(r))
            print(f"written: {d}/per_epoch.json")
    labels = args.labels.split(",") if args.labels else [r.name for r in runs]
    if len(labels) != len(runs):
        print(f"validation_summary: --labels: give one label per run ({len(runs)})", file=sys.stderr)
        return 2
    rows = [headline(r) for r in runs]
    if args.json:
        from focus_drake.data import atomic_write_json

        atomic_write_json(Path(args.json), {"runs": dict(zip(labels, rows))})
        print(f"written: {args.json}")
    if args.figure:
        figure(rows, labels, Path(args.figure))
        print(f"written: {args.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
