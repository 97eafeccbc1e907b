"""Paper Fig. 3 / Fig. 7 on the plant-watering domain: offline validation of FOCUS against
AllData and LowInitialError, at the paper's sizes (about 854 training and 130 validation
transitions).

Runs ``focus_drake.validation.run_validation`` with the watering settings
(``focus_drake.domains.water.WATER_DEFAULTS``: gamma 0.10, phi 5j+3, a 3 x 128 MLP): source
data from ``source_watering`` (100 trajectories x 20 actions), target training data from
``target_watering`` (43 x 20 = 860 transitions), target validation data from 10 other target
trajectories, of which 130 free-space (D_ST) transitions are kept. Dataset folders that exist
under ``--data`` are reused, missing ones are collected into ``<out>/data/``. Everything else goes into
``--out``; ``focus-drake validate --config <out>/config.json --out <new>`` regenerates a run.

    python experiments/water_validate.py --out runs/water/validate --seeds 10
    python experiments/water_validate.py --small --out runs/water/validate_small
"""

import argparse
import sys
from pathlib import Path

import torch

from focus_drake.domains.water import WATER_DEFAULTS
from focus_drake.validation import ValidationConfig, run_validation


def water_validation_config(data: Path | None, seeds: int, small: bool = False, **overrides) -> ValidationConfig:
    base = dict(
        source_scenario="source_watering", target_scenario="target_watering",
        actions_per_trajectory=20, source_trajectories=100, target_train_trajectories=43,
        target_validation_trajectories=10, validation_transitions=130,
        hidden=WATER_DEFAULTS["hidden"], phi=WATER_DEFAULTS["phi"],
        gamma=None,  # the pre-trained checkpoint's calibrated gamma (the domain's 0.10 for an old one)
        pretrain_epochs=100, finetune_epochs=20, seeds=tuple(range(seeds)),
    )
    if small:
        base.update(source_trajectories=10, target_train_trajectories=5, target_validation_trajectories=2,
                    actions_per_trajectory=12, validation_transitions=None, hidden=(64, 64),
                    pretrain_epochs=20, finetune_epochs=3, bootstrap_samples=1000, small=True)
    if data is not None:
        for key, sub in (("source_data", "source"), ("target_train_data", "target_train"),
                         ("target_validation_data", "target_validation")):
            if (data / sub / "manifest.json").exists():
                base[key] = str(data / sub)
    base.update(overrides)
    return ValidationConfig(**base)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--data", default=None, help="folder holding source/, target_train/, target_validation/ "
                                                "datasets to reuse (default: collect into --out)")
    p.add_argument("--model", default=None, help="pre-trained checkpoint (default: pre-train on the source data)")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--phi", default=None, help=f"FOCUS schedule (default {WATER_DEFAULTS['phi']})")
    p.add_argument("--gamma", type=float, default=None,
                   help="FOCUS threshold (default: the checkpoint's calibrated gamma, else 0.10)")
    p.add_argument("--small", action="store_true", help="a quick run (not a result)")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    overrides = {k: v for k, v in (("phi", args.phi), ("pretrained_model", args.model),
                                                ("gamma", args.gamma)) if v is not None}
    config = water_validation_config(Path(args.data) if args.data else None, args.seeds, args.small, **overrides)
    try:
        run_validation(config, args.out, progress=not args.no_progress)
    except (FileNotFoundError, FileExistsError, ValueError, KeyError) as exc:
        print(f"water_validate: {exc}", file=sys.stderr)
        return 2
    print(f"run folder: {args.out}; regenerate: focus-drake validate --config {args.out}/config.json --out {args.out}_again")
    return 0


if __name__ == "__main__":
    sys.exit(main())
