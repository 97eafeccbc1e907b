"""focus-drake pretrain: train the dynamics model on source data.

Example::

    focus-drake pretrain --data data/source --out runs/source_model.pt --epochs 50

Writes the checkpoint, ``<out stem>.history.json`` (per-epoch train and validation errors) and
``<out stem>.loss.png`` (loss curves). The validation split holds out whole trajectories.
"""

from __future__ import annotations

import sys


def add_arguments(p):
    p.add_argument("--data", required=True, nargs="+", help="source dataset folder(s) (traj_*.npz)")
    p.add_argument("--out", required=True, help="checkpoint to write (e.g. runs/source_model.pt)")
    p.add_argument("--epochs", type=int, default=50, help="training epochs (default 50)")
    p.add_argument("--hidden", default=None,
                   help="hidden layer sizes, e.g. 512,512 (default: the library default)")
    p.add_argument("--batch-size", type=int, default=64, help="batch size (default 64, as the original)")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default 1e-3)")
    p.add_argument("--horizon", type=int, default=1,
                   help="open-loop rollout length T of the training segments (default 1)")
    p.add_argument("--grad-clip", type=float, default=0.01,
                   help="global gradient-norm clip, 0 for none (default 0.01, as the original)")
    p.add_argument("--val-fraction", type=float, default=0.1,
                   help="fraction of trajectories held out for validation (default 0.1)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from focus_drake.learning.dynamics import DynamicsConfig, parse_hidden
    from focus_drake.learning.trainer import pretrain_config
    from focus_drake.learning.workflow import pretrain_from_folders, sidecar

    try:
        dyn = DynamicsConfig() if args.hidden is None else DynamicsConfig(hidden=parse_hidden(args.hidden))
        cfg = pretrain_config(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                              horizon=args.horizon, grad_clip_norm=args.grad_clip or None, seed=args.seed)
        model, history = pretrain_from_folders(args.data, args.out, cfg, dyn,
                                               validation_fraction=args.val_fraction,
                                               split_seed=args.seed, progress=not args.no_progress)
    except (FileNotFoundError, ValueError, KeyError) as exc:
        print(f"focus-drake pretrain: {exc}", file=sys.stderr)
        return 2
    last = history.epochs[-1]
    val = f", validation mean error {last['val_mean_error']:.4f} m" if "val_mean_error" in last else ""
    print(f"pre-trained {list(model.config.hidden)} on {args.data} in {history.seconds:.1f} s: "
          f"train mean error {last['train_mean_error']:.4f} m{val}")
    print(f"checkpoint: {args.out}\nloss curves: {sidecar(args.out, 'loss.png')}")
    return 0
