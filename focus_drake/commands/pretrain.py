"""focus-drake pretrain: train the dynamics model on source data.

Example::

    focus-drake pretrain --data data/source --out runs/source_model.pt --epochs 50

Writes the checkpoint, ``<out stem>.history.json`` (per-epoch train and validation errors) and
``<out stem>.loss.png`` (loss curves). The validation split holds out whole trajectories (or
``--calibration-data`` folders are held out instead). gamma is calibrated as the paper says, the
``--percentile`` (97) of the model's one-step error on the held-out transitions, and d_max = gamma
x the original's d_max / gamma for the domain (rope 0.5, water 0.7); both are stored in the
checkpoint and used by adapt, validate, online and plan unless --gamma / --d-max override them.
Training runs on one torch thread and is seeded: the same command gives the same weights.
"""

from __future__ import annotations


def add_arguments(p):
    from focus_drake.learning.defaults import DEFAULT_HIDDEN

    p.add_argument("--data", required=True, nargs="+", help="source dataset folder(s) (traj_*.npz)")
    p.add_argument("--out", required=True, help="checkpoint to write (e.g. runs/source_model.pt)")
    p.add_argument("--epochs", type=int, default=50, help="training epochs (default 50)")
    p.add_argument("--hidden", default=None,
                   help="hidden layer sizes, e.g. 256,256 (default "
                        f"{','.join(map(str, DEFAULT_HIDDEN))})")
    p.add_argument("--batch-size", type=int, default=64, help="batch size (default 64, as the original)")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default 1e-3)")
    p.add_argument("--horizon", type=int, default=1,
                   help="open-loop rollout length T of the training segments (default 1)")
    p.add_argument("--grad-clip", type=float, default=0.01,
                   help="global gradient-norm clip, 0 for none (default 0.01, as the original)")
    p.add_argument("--val-fraction", type=float, default=0.1,
                   help="fraction of trajectories held out for validation (default 0.1)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--calibration-data", nargs="+", default=None,
                   help="held-out source folder(s) for validation curves and the calibration of "
                        "gamma / d_max (then all of --data trains; default: a --val-fraction split)")
    p.add_argument("--percentile", type=float, default=97.0,
                   help="gamma = this percentile of the held-out one-step error (default 97, the paper's)")
    p.add_argument("--frame", default="centroid", choices=("centroid", "gripper"),
                   help="input frame (default centroid; gripper: exact yaw/translation equivariance, rope)")
    p.add_argument("--absolute-inputs", action="store_true",
                   help="gripper frame: add the frame's world pose as a zero-initialised input that "
                        "is frozen in pre-training and trains when fine-tuning")
    p.add_argument("--architecture", default="mlp", choices=("mlp", "conv1d"),
                   help="mlp (default) or conv1d over the rope points (rope)")
    p.add_argument("--conv-channels", type=int, default=64, help="conv1d channels (default 64)")
    p.add_argument("--conv-layers", type=int, default=4, help="conv1d layers (default 4)")
    p.add_argument("--augment-yaw", action="store_true",
                   help="augment with random rotations about the vertical axis (rope)")
    p.add_argument("--augment-mirror", action="store_true",
                   help="augment with the left/right mirror, grippers swapped (rope)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from focus_drake.learning.dynamics import DynamicsConfig, parse_hidden
    from focus_drake.learning.trainer import pretrain_config
    from focus_drake.learning.workflow import pretrain_from_folders, sidecar

    dyn = DynamicsConfig(frame=args.frame, absolute_inputs=args.absolute_inputs,
                         architecture=args.architecture, conv_channels=args.conv_channels,
                         conv_layers=args.conv_layers,
                         **({} if args.hidden is None else {"hidden": parse_hidden(args.hidden)}))
    cfg = pretrain_config(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                          horizon=args.horizon, grad_clip_norm=args.grad_clip or None, seed=args.seed,
                          augment_yaw=args.augment_yaw, augment_mirror=args.augment_mirror)
    model, history = pretrain_from_folders(args.data, args.out, cfg, dyn,
                                           validation_fraction=args.val_fraction,
                                           split_seed=args.seed, progress=not args.no_progress,
                                           calibration_data=args.calibration_data,
                                           percentile=args.percentile)
    last = history.epochs[-1]
    val = f", validation mean error {last['val_mean_error']:.4f} m" if "val_mean_error" in last else ""
    print(f"pre-trained {list(model.config.hidden)} on {args.data} in {history.seconds:.1f} s: "
          f"train mean error {last['train_mean_error']:.4f} m{val}")
    t = model.thresholds
    if t is not None:
        print(f"held-out ({t['heldout_transitions']} transitions): mean {t['heldout_mean']:.4f}, median "
              f"{t['heldout_median']:.4f}, p97 {t['heldout_p97']:.4f}; calibrated gamma {t['gamma']:.4f} "
              f"(p{t['percentile']:g}), d_max {t['d_max']:.4f} (gamma x {t['d_max_ratio']:g}, "
              f"p{t['d_max_percentile']:.0f} of the held-out error)")
    else:
        print("no held-out data (--val-fraction 0, no --calibration-data): no calibrated thresholds; "
              "users of this checkpoint fall back to the domain's gamma and d_max")
    print(f"checkpoint: {args.out}\nloss curves: {sidecar(args.out, 'loss.png')}")
    return 0


def resume_hint(args) -> str:
    """Pre-training writes its checkpoint at the end: an interrupted one left nothing."""
    return (f"{args.out} is as it was (pre-training writes it when it ends; the same command "
            "starts over)")
