"""focus-drake validate: offline validation of the adaptation methods (paper Fig. 3 and Fig. 7).

Fine-tunes one pre-trained model with focus, all_data and low_initial_error over several seeds
and compares their one-step error on free-space target transitions. Dataset folders not given
are collected first (the domain's scenes: source_rope / target_rope, or
source_watering / target_watering). Examples::

    focus-drake validate --small                        # quick end-to-end run (not a result)
    focus-drake validate --source-data data/source --target-train-data data/target_train \\
        --target-validation-data data/target_val --out runs/validate
    focus-drake validate --config runs/validate/config.json --out runs/validate_again
    focus-drake validate --domain water --out runs/water/validate     # the watering domain's
    focus-drake validate --domain water --small --out runs/water/validate_small   # settings

A domain's defaults (scenes, model size, phi, dataset sizes; the sizes of a --small run) are
in ``focus_drake/<domain>/configs/validation.yaml``; a flag overrides a field.

Everything (config.json, results.json, report.txt, errors.npz, figures) goes into --out.
"""

from __future__ import annotations

import time
from pathlib import Path


SCENARIOS_OWN = "the scenario's"  # actions_per_trajectory None: the scenario's actions per trajectory
VALIDATION_EPILOG = (
    "A default marked 'the domain's' is that of the run's domain (--domain, else the domain of "
    "--target-scenario, else of the target data, else rope; focus_drake/<domain>/configs/"
    "validation.yaml, its small_run with --small); a flag overrides it. Without "
    "--target-scenario (--source-scenario) the scenario is the one the given target (source) "
    "data was collected in, as its manifest records.")


def add_arguments(p):
    from focus_drake.commands.help_defaults import default_text, validation_defaults
    from focus_drake.learning.defaults import DEFAULT_HIDDEN  # a model of hidden None

    full, small = validation_defaults(), validation_defaults(small=True)

    def default(field, none="none", value=lambda v: v):
        """The field's default in every domain, and with --small where that differs."""
        text = default_text({d: value(getattr(c, field)) for d, c in full.items()}, none)
        small_text = default_text({d: value(getattr(c, field)) for d, c in small.items()}, none,
                                  prefix="--small")
        same = small_text.replace("--small", "default", 1) == text
        return text if same else f"{text}; {small_text}"

    p.epilog = VALIDATION_EPILOG
    p.add_argument("--out", default=None, help="run folder (default runs/validate_<time>)")
    p.add_argument("--config", default=None,
                   help="a run's config.json to start from (regenerate a run; default: the domain's "
                        "defaults and the flags)")
    p.add_argument("--small", action="store_true",
                   help="a quick run: small datasets, small model, few seeds and epochs (the "
                        "domain's small_run sizes)")
    p.add_argument("--source-data", default=None, help="source dataset folder (default: collect)")
    p.add_argument("--target-train-data", default=None, help="target training dataset folder (default: collect)")
    p.add_argument("--target-validation-data", default=None,
                   help="target validation dataset folder, trajectories not in the training data (default: collect)")
    p.add_argument("--model", "--pretrained", dest="model", default=None,
                   help="pre-trained checkpoint: a file or a shipped model's name, e.g. source_rope "
                        "(default: pre-train on the source data)")
    p.add_argument("--methods", type=_methods, default=None,
                   help="the methods to compare, comma-separated, focus among them, e.g. focus,all_data "
                        f"({default('methods', value=lambda m: ','.join(m))})")
    p.add_argument("--seeds", type=int, default=None,
                   help=f"number of fine-tuning seeds ({default('seeds', value=len)})")
    p.add_argument("--epochs", type=int, default=None,
                   help=f"fine-tuning epochs ({default('finetune_epochs')})")
    p.add_argument("--pretrain-epochs", type=int, default=None,
                   help=f"pre-training epochs, without --model ({default('pretrain_epochs')})")
    p.add_argument("--hidden", default=None,
                   help="hidden sizes of a model to pre-train, e.g. 512,512 "
                        f"({default('hidden', value=lambda h: DEFAULT_HIDDEN if h is None else h)})")
    p.add_argument("--phi", default=None, help=f"FOCUS schedule ({default('phi')})")
    p.add_argument("--gamma", type=float, default=None,
                   help="FOCUS threshold (default: the pre-trained checkpoint's calibrated gamma; the "
                        "domain's for a checkpoint without one)")
    p.add_argument("--horizon", type=int, default=None, help=f"rollout length T ({default('horizon')})")
    p.add_argument("--training", choices=("one_step", "trajectory"), default=None,
                   help="fine-tuning examples: one_step (windows of --horizon transitions) or "
                        "trajectory (each target trajectory rolled out open loop, FOCUS weight = "
                        f"product of consecutive masks) ({default('finetune_training')})")
    p.add_argument("--repeat", type=int, default=None,
                   help=f"passes over the target data per fine-tuning epoch ({default('finetune_repeat')})")
    p.add_argument("--trajectory-window", type=int, default=None,
                   help=f"--training trajectory: longest example ({default('trajectory_window')})")
    p.add_argument("--source-trajectories", type=int, default=None,
                   help=f"source trajectories to collect ({default('source_trajectories')})")
    p.add_argument("--target-train-trajectories", type=int, default=None,
                   help=f"target training trajectories to collect ({default('target_train_trajectories')})")
    p.add_argument("--target-validation-trajectories", type=int, default=None,
                   help="target validation trajectories to collect "
                        f"({default('target_validation_trajectories')})")
    p.add_argument("--actions", type=int, default=None,
                   help="actions per collected trajectory "
                        f"({default('actions_per_trajectory', none=SCENARIOS_OWN)})")
    p.add_argument("--source-scenario", default=None,
                   help=f"scenario to collect source data in ({default('source_scenario')})")
    p.add_argument("--target-scenario", default=None,
                   help="scenario to collect target data in; its domain chooses the defaults when "
                        f"--domain is not given ({default('target_scenario')})")
    from focus_drake.domains.table import known_domains

    p.add_argument("--domain", choices=known_domains(), default=None,
                   help="start from the domain's defaults (focus_drake/<domain>/configs/"
                        "validation.yaml: scenes, model, phi, sizes, and its small_run sizes with "
                        "--small; default: the domain of --target-scenario, else of the target data, else "
                        "rope)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def _methods(text: str) -> tuple:
    """``--methods``: the config's rule (:func:`~focus_drake.checks.fields.check_names`), in
    argparse's line naming the flag."""
    import argparse

    from focus_drake.checks.fields import check_names
    from focus_drake.learning.defaults import METHODS
    from focus_drake.runs.sweep import parse_names
    from focus_drake.runs.validation.config import METHODS_WHY

    return check_names("", parse_names(text), METHODS, required="focus", why=METHODS_WHY, error=argparse.ArgumentTypeError)


def build_config(args):
    from focus_drake.learning.dynamics import parse_hidden
    from focus_drake.runs.validation.config import ValidationConfig, small_config

    if args.config:
        config = ValidationConfig.from_file(args.config)
        overrides = {}
    else:
        config = None
        overrides = {}
    mapping = {
        "source_data": args.source_data,
        "target_train_data": args.target_train_data,
        "target_validation_data": args.target_validation_data,
        "pretrained_model": args.model,
        "finetune_epochs": args.epochs,
        "pretrain_epochs": args.pretrain_epochs,
        "hidden": parse_hidden(args.hidden) if args.hidden else None,
        "phi": args.phi,
        "gamma": args.gamma,
        "horizon": args.horizon,
        "finetune_training": args.training,
        "finetune_repeat": args.repeat,
        "trajectory_window": args.trajectory_window,
        "source_trajectories": args.source_trajectories,
        "target_train_trajectories": args.target_train_trajectories,
        "target_validation_trajectories": args.target_validation_trajectories,
        "actions_per_trajectory": args.actions,
        "source_scenario": args.source_scenario,
        "target_scenario": args.target_scenario,
        "seeds": tuple(range(args.seeds)) if args.seeds else None,
        "methods": args.methods,
    }
    overrides.update({k: v for k, v in mapping.items() if v is not None})
    if config is not None:
        return ValidationConfig.from_dict({**config.to_dict(), **overrides})
    # A scenario no flag names is the one the given data was collected in (recorded in
    # config.json as what the run used), not the domain's default scene.
    overrides = {**data_scenarios(args), **overrides}
    defaults = domain_validation_defaults(args, small=args.small,
                                          target_scenario=overrides.get("target_scenario"))
    return (small_config(**{**defaults, **overrides}) if args.small
            else ValidationConfig(**{**defaults, **overrides}))


# The scenario fields and the dataset flags collected in them.
DATA_OF_SCENARIO = {"source_scenario": ("source_data",),
                    "target_scenario": ("target_train_data", "target_validation_data")}


def data_scenarios(args) -> dict:
    """``{"source_scenario" / "target_scenario": scenario}`` for each scenario that no flag
    gives but a given dataset folder records (:func:`recorded_scenario`); the training data
    before the validation data. A folder that records none adds nothing (the domain's default
    scene stays). InputError naming the data flag for a recorded scenario that does not load."""
    found = {}
    for field, data_flags in DATA_OF_SCENARIO.items():
        if getattr(args, field, None):
            continue
        for data in data_flags:
            folder = getattr(args, data, None)
            spec = recorded_scenario(data, folder, field) if folder else None
            if spec:
                found[field] = spec
                break
    return found


def recorded_scenario(data: str, folder, field: str) -> str | None:
    """The scenario dataset ``folder`` (of flag ``--data``) was collected in, as something that
    loads: the name it records (:func:`focus_drake.data.dataset_scenario`: its manifest, else
    its trajectories' fingerprint) when that is a shipped scenario, else the copy of the
    scenario ``collect`` wrote into the folder (``scenario.yaml``, data collected from a
    scenario file) when it is the scenario of that name; None when the folder records none.
    Neither: InputError naming the flag and asking for ``--source/target-scenario``
    (``field``)."""
    from focus_drake.data import dataset_scenario
    from focus_drake.errors import InputError, UserError
    from focus_drake.checks.inputs import flag
    from focus_drake.domains.registry import load_any_scenario

    name, where = dataset_scenario(folder)
    if not name:
        return None
    copy = Path(folder) / "scenario.yaml"
    for spec in (name, copy):
        try:
            if load_any_scenario(spec).name == name:
                return str(spec)
        except UserError:  # not a shipped name; a copy that is missing or does not load
            continue
    raise InputError(f"{flag(data)} {folder}: records scenario '{name}' (its {where}), which is "
                     f"not a shipped scenario, and the folder has no {copy.name} of it; give "
                     f"{flag(field)} (the scenario's name or YAML file)")


def domain_validation_defaults(args, small: bool = False, target_scenario=None) -> dict:
    """The domain's validation defaults (``--domain``, else the domain of the target scenario:
    ``target_scenario``, default --target-scenario; else the domain the target data's manifests
    record; else rope); with ``small``, without the sizes and with the domain's ``small_run``
    fields on top (:func:`focus_drake.runs.domain_configs.validation_start`)."""
    from focus_drake.runs.domain_configs import scenario_domain, validation_start
    from focus_drake.runs.validation.config import ValidationConfig

    domain = getattr(args, "domain", None)
    target_scenario = target_scenario or getattr(args, "target_scenario", None)
    if domain is None and target_scenario:
        domain = scenario_domain(target_scenario)
    folders = [f for f in (getattr(args, d, None) for d in DATA_OF_SCENARIO["target_scenario"]) if f]
    if domain is None and folders:
        from focus_drake.learning.workflow import dataset_domain

        domain = dataset_domain(folders)
    return validation_start(domain or "rope", ValidationConfig, small=small)


def run(args) -> int:
    from focus_drake.runs.validation.run import run_validation

    config = build_config(args)  # checked at parse time (commands.arguments)
    out = args.out or f"runs/validate_{'small_' if config.small else ''}{time.strftime('%Y%m%d_%H%M%S')}"
    results = run_validation(config, out, progress=not args.no_progress,
                             pretrained=args.checked_models.get("model"))  # --model, as checked
    print(f"run folder: {out} (report.txt, results.json, fig3_validation_error.png, fig7_weights.png)")
    print(f"regenerate: focus-drake validate --config {out}/config.json --out {out}_again")
    return 0 if results else 1
