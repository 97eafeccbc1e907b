"""focus-drake adapt: fine-tune a dynamics model on target data.

Example::

    focus-drake adapt --model runs/source_model.pt --data data/target --method focus \\
        --out runs/focus_model.pt

Methods: ``focus`` (error-weighted loss, weights recomputed every step), ``all_data`` (no
weights), ``low_initial_error`` (mask e < gamma computed once by the source model). Writes the
checkpoint, ``<out stem>.history.json`` and ``<out stem>.weights.png`` (weights per epoch).
"""

from __future__ import annotations


def add_arguments(p):
    from focus_drake.learning.defaults import METHODS

    p.add_argument("--model", required=True,
                   help="checkpoint to start from: a file or a shipped model's name (source_rope)")
    p.add_argument("--data", required=True, nargs="+", help="target dataset folder(s)")
    p.add_argument("--out", required=True, help="checkpoint to write")
    p.add_argument("--method", default="focus", choices=METHODS, help="adaptation method (default focus)")
    p.add_argument("--epochs", type=int, default=20, help="epochs (default 20)")
    p.add_argument("--batch-size", type=int, default=32, help="batch size (default 32, as the original)")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default 1e-3)")
    p.add_argument("--phi", default="0.5j",
                   help="FOCUS schedule phi(j) over the optimiser step j of this fine-tune, "
                        "'a*j+b' or a name (default 0.5j)")
    p.add_argument("--gamma", type=float, default=None, help="FOCUS threshold (default: the checkpoint's calibrated gamma; the domain's "
                        "for a checkpoint without one)")
    p.add_argument("--horizon", type=int, default=1, help="rollout length T (default 1)")
    p.add_argument("--grad-clip", type=float, default=0.01, help="gradient-norm clip, 0 for none (default 0.01)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from focus_drake.learning.trainer import finetune_config
    from focus_drake.learning.workflow import adapt_from_folders, sidecar

    cfg = finetune_config(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                          phi=args.phi, gamma=args.gamma, horizon=args.horizon,
                          grad_clip_norm=args.grad_clip or None, seed=args.seed)
    _, history = adapt_from_folders(args.model, args.data, args.out, args.method, cfg,
                                    progress=not args.no_progress,
                                    model=args.checked_models["model"])  # as checked
    first, last = history.epochs[0], history.epochs[-1]
    print(f"gamma {history.thresholds['gamma']:.4g} ({history.thresholds['gamma_source']})")
    print(f"{args.method}: {history.steps} steps in {history.seconds:.1f} s; training transitions "
          f"with e < gamma: {first['fraction_below_gamma']:.0%} before, {last['fraction_below_gamma']:.0%} after")
    print(f"checkpoint: {args.out}\nweights figure: {sidecar(args.out, 'weights.png')}")
    return 0
