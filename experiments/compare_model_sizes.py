"""Accuracy and speed of dynamics-model sizes on source data (chooses the default hidden size).

    python experiments/compare_model_sizes.py --data data/source --out runs/model_sizes \\
        --hidden 512,512 1024,1024 --epochs 50

Pre-trains one model per size on the same by-trajectory split (same seed), then reports the
held-out one-step error (mean, median, 97th percentile), the pre-training time and the batch-1024
inference throughput measured in the same run. Writes ``results.json`` and one checkpoint (with
loss curves) per size into --out.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, nargs="+", help="source dataset folder(s)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--hidden", nargs="+", default=["512,512", "1024,1024"])
    p.add_argument("--epochs", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--val-fraction", type=float, default=0.1)
    args = p.parse_args(argv)

    import torch

    from focus_drake.learning.dynamics import DynamicsConfig, parse_hidden
    from focus_drake.learning.trainer import one_step_errors, pretrain_config, split_by_trajectory
    from focus_drake.learning.workflow import load_folders, pretrain_from_folders

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    _, val = split_by_trajectory(load_folders(args.data), args.val_fraction, seed=args.seed)
    rng = np.random.default_rng(0)
    # random inputs of the data's layout (the held-out transitions' state and action sizes)
    s = rng.normal(size=(1024, val.states.shape[1]))
    a = rng.normal(size=(1024, val.actions.shape[1]))
    rows = []
    for text in args.hidden:
        hidden = parse_hidden(text)
        name = "x".join(map(str, hidden))
        cfg = pretrain_config(epochs=args.epochs, seed=args.seed)
        t0 = time.time()
        model, history = pretrain_from_folders(args.data, out / f"model_{name}.pt", cfg,
                                               DynamicsConfig(hidden=hidden),
                                               validation_fraction=args.val_fraction,
                                               split_seed=args.seed, progress=True)
        seconds = time.time() - t0
        e, _ = one_step_errors(model, val)
        model.predict(s, a)
        n, t1 = 0, time.perf_counter()
        while time.perf_counter() - t1 < 2.0:
            model.predict(s, a)
            n += 1
        tput = n * 1024 / (time.perf_counter() - t1)
        best_epoch = int(np.argmin(history.series("val_mean_error")))
        row = {
            "hidden": list(hidden), "validation_transitions": int(len(val)),
            "val_mean_error": float(e.mean()), "val_median_error": float(np.median(e)),
            "val_p97_error": float(np.quantile(e, 0.97)),
            "val_mean_error_per_epoch": history.series("val_mean_error"),
            "best_epoch_by_val": best_epoch,
            "pretrain_seconds": seconds, "throughput_batch_1024": tput,
            "gflops_batch_1024": tput * model.flops_per_transition() / 1e9,
        }
        rows.append(row)
        print(f"{name}: val mean error {row['val_mean_error']:.4f} m (median {row['val_median_error']:.4f}, "
              f"p97 {row['val_p97_error']:.4f}), pre-train {seconds:.0f} s, {tput:.0f} transitions/s at batch 1024")
    (out / "results.json").write_text(json.dumps({"data": args.data, "epochs": args.epochs,
                                                  "torch": torch.__version__, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
