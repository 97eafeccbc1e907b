"""Train the shipped engine-bay MDE (``models/pretrained/bay_rope_mde.pt``) for the shipped
``source_rope`` dynamics, with the MDE design the v3 online study uses, and write its data card's
figures (issue 29 item 2; the card is ``models/pretrained/bay_rope_mde.md``).

    focus-drake collect --scenario target_rope_soft --trajectories N --seed 11 --out runs/bay_mde_train
    focus-drake collect --scenario target_rope_soft --trajectories M --seed 12 --out runs/bay_mde_heldout
    OMP_NUM_THREADS=1 python experiments/train_shipped_mde.py --data runs/bay_mde_train \\
        --heldout runs/bay_mde_heldout --out models/pretrained/bay_rope_mde.pt

The MDE is the one an online run's first fine-tune trains (:func:`focus_drake.runs.online.
finetune.finetune_mde` with ``V3_ONLINE_PHASE`` of experiments/online_study.py): open-loop labels
(each trajectory rolled out with the dynamics model from its first observed state, the previous
error as an input; :func:`focus_drake.learning.mde.dataset.open_loop_dataset`, cut at the study's
100-step window), a 32^3 crop at 0.025 m around the rope with the engine bay's voxels, a softplus
output, Adam 5e-4, ``mde_epochs_initial`` (10) epochs from scratch, seed 0. Only the data differ
from a run: random-action trajectories of the bay (``focus-drake collect``) instead of planned
episodes. It is judged at the dynamics checkpoint's calibrated d_max (what ``plan`` uses without
``--d-max``). Writes the checkpoint (with the fingerprint of ``source_rope``), ``<out stem>.json``
(training history, in-sample and held-out calibration, the inputs) and ``<out stem>.calibration.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv=None) -> dict:
    from online_study import V3_ONLINE_PHASE

    from focus_drake.data import atomic_write_json, load_transitions, read_manifest, save_figure
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.learning.mde.calibration import calibration
    from focus_drake.learning.mde.estimator import ModelDeviationEstimator
    from focus_drake.learning.thresholds import model_d_max, model_gamma
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.finetune import _crop_spec, _scene_grid, mde_labels
    from focus_drake.threads import use_thread_policy

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default="source_rope", help="dynamics checkpoint or shipped name")
    p.add_argument("--scenario", default="target_rope_soft", help="the scene of the data and voxels")
    p.add_argument("--data", required=True, help="training dataset folder (focus-drake collect)")
    p.add_argument("--heldout", required=True, help="held-out dataset folder (calibration only)")
    p.add_argument("--out", required=True, help="MDE checkpoint to write")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    use_thread_policy(1)
    t0 = time.time()
    model = load_dynamics(args.model, "rope")
    domain = model.domain
    cfg = OnlineConfig(scenario=args.scenario, pretrained=args.model, seed=args.seed,
                       **V3_ONLINE_PHASE).validate()
    d_max = model_d_max(model, domain)
    train, heldout = load_transitions(args.data), load_transitions(args.heldout)
    mde = ModelDeviationEstimator(domain, cfg.mde_config(), _crop_spec(cfg, domain),
                                  scene=_scene_grid(cfg), seed=cfg.seed)
    dataset, contact, info = mde_labels(cfg, domain, model.predict, train)
    history = mde.train(dataset, epochs=cfg.mde_epochs_at(0, True), seed=cfg.seed * 1000,
                        from_scratch=True)
    in_sample = calibration(mde.predict_on(dataset), dataset.labels, d_max, contact)
    held, held_contact, held_info = mde_labels(cfg, domain, model.predict, heldout)
    held_pred = mde.predict_on(held)
    held_out = calibration(held_pred, held.labels, d_max, held_contact)
    gamma = model_gamma(model, domain)
    # the same figures at gamma (a looser threshold with more labels below it), and how well
    # the predictions order the edges (what a planner's choice among candidates needs)
    held_out["at_gamma"] = {k: v for k, v in calibration(held_pred, held.labels, gamma).items()
                            if k in ("d_max", "labels_below_d_max", "predicted_below_d_max",
                                     "accepted_above_d_max", "accuracy_at_d_max")}
    held_out["spearman"] = float(np.corrcoef(np.argsort(np.argsort(held_pred)),
                                             np.argsort(np.argsort(held.labels)))[0, 1])
    held_out["below_d_max_accepted"] = int(np.sum((held.labels < d_max) & (held_pred < d_max)))
    held_out["below_d_max_labels"] = int(np.sum(held.labels < d_max))
    out = Path(args.out)

    def folder(path, transitions):
        m = read_manifest(Path(path))
        return {"folder": str(path), "scenario": m.get("scenario"), "seed": m.get("seed"),
                "trajectories": int(len(np.unique(transitions.trajectory))),
                "transitions": int(len(transitions))}

    record = {
        "dynamics": args.model, "scenario": args.scenario, "d_max": d_max,
        "d_max_source": "the dynamics checkpoint's calibrated d_max (learning.thresholds.model_d_max)",
        "data": folder(args.data, train), "heldout": folder(args.heldout, heldout),
        "labels": {"kind": cfg.mde_labels, "window": cfg.dynamics_trajectory_window,
                   "train_edges": len(dataset), "train_restarts": int(info.get("restarts", 0)),
                   "heldout_edges": len(held), "heldout_restarts": int(held_info.get("restarts", 0))},
        "mde_config": asdict(mde.config), "crop_spec": mde.crop_spec.to_dict(),
        "epochs": len(history["train_loss"]), "train_loss": history["train_loss"],
        "train_seconds": round(history["seconds"], 1),
        "calibration": {"in_sample": in_sample, "held_out": held_out},
        "seconds": round(time.time() - t0, 1),
    }
    mde.save(out, {"card": out.with_suffix(".md").name, "data": record["data"],
                   "heldout": record["heldout"], "d_max": d_max,
                   "held_out_accuracy_at_d_max": held_out.get("accuracy_at_d_max")},
             dynamics=model)
    record["dynamics_fingerprint"] = mde.dynamics_fingerprint
    atomic_write_json(out.with_suffix(".json"), record)
    save_figure(calibration_figure(held_pred, held.labels, held_contact, d_max),
                out.with_suffix(".calibration.png"), dpi=110)
    print(json.dumps({k: record[k] for k in ("d_max", "labels", "epochs", "train_seconds", "seconds")}))
    print("held out:", json.dumps({k: held_out.get(k) for k in (
        "edges", "accuracy_at_d_max", "labels_below_d_max", "predicted_below_d_max",
        "accepted_above_d_max", "mean_label", "mean_predicted", "mean_absolute_error", "at_gamma",
        "spearman", "below_d_max_labels", "below_d_max_accepted")}))
    return record


def calibration_figure(predicted, labels, contact, d_max):
    """Predicted vs label (log-log) of the held-out edges, free space and contact, with d_max
    on both axes: the quadrants are the planner's accept / reject decisions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.2, 4.8))
    lo = max(1e-4, float(min(np.min(labels), np.min(predicted))) * 0.8)
    hi = float(max(np.max(labels), np.max(predicted))) * 1.2
    for mask, colour, name in ((~contact, "tab:blue", "free space"), (contact, "tab:orange", "contact")):
        if mask.any():
            ax.scatter(labels[mask], predicted[mask], s=5, alpha=0.45, color=colour,
                       label=f"{name} ({int(mask.sum())})")
    ax.plot([lo, hi], [lo, hi], color="k", lw=0.8, label="predicted = label")
    ax.axvline(d_max, color="tab:red", ls="--", lw=0.8)
    ax.axhline(d_max, color="tab:red", ls="--", lw=0.8, label=f"d_max = {d_max:.4f} m")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    ax.set_xlabel("label: open-loop error of source_rope (m)")
    ax.set_ylabel("MDE prediction (m)")
    ax.set_title("bay_rope_mde on held-out bay trajectories")
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    return fig


if __name__ == "__main__":
    main()
