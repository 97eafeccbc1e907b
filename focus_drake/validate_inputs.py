"""Validate before work: every command-line value and config field is checked when the
command line is parsed, before any scene is built, any simulation or training starts.

``focus_drake.cli.main`` calls :func:`check_args` after argparse; a bad value raises
:class:`~focus_drake.errors.InputError` (or another ``UserError``) naming the flag or field,
which the CLI prints as one line with exit code 2. Checked:

* numbers: ranges (``--epochs >= 1``, ``--val-fraction`` in [0, 1), ``--port`` in 1..65535,
  ...) and finiteness (argparse's ``float`` accepts ``nan``), keyed by flag name so that flags
  added later get the same rule;
* text values that must parse: ``--phi``, ``--hidden``, ``--iterations``, ``--seeds``;
* inputs that must exist: scenarios (loaded and checked in full), checkpoints (format read),
  dataset and run folders;
* outputs that must be writable: output files (not a folder, parent creatable and writable)
  and output folders (not a file);
* the online loop's configuration (:func:`check_online_config`, also called by
  ``OnlineConfig.validate`` for runs started from Python).
"""

from __future__ import annotations

import math  # noqa: F401
from dataclasses import fields
from pathlib import Path

from focus_drake.errors import InputError, MissingInputError, OutputPathError  # noqa: F401
# The checks themselves (re-exported: this module's names before the split).
from focus_drake.input_checks import (  # noqa: F401
    AT_LEAST_0,
    AT_LEAST_1,
    FLAG_RULES,
    ONLINE_RULES,
    POSITIVE,
    VERB_RULES,
    check_dataset_folder,
    check_dynamics_checkpoint,
    check_finite_numbers,
    check_hidden,
    check_input_file,
    check_number,
    check_online_config,
    check_output_file,
    check_output_folder,
    check_phi,
    check_scenario,
    flag,
    resolve_checkpoint,
)


def check_int_list(name: str, value) -> None:
    if value is None or str(value).strip() in ("", "all"):
        return
    from focus_drake.runs.sweep import parse_seeds

    try:
        items = parse_seeds(value, name)
    except ValueError:
        raise InputError(f"{name}: expected numbers like '0,4,9' or '0-3', got {value!r}") from None
    if any(i < 0 for i in items):
        raise InputError(f"{name}: must be >= 0, got {value!r}")


# --- per verb --------------------------------------------------------------------------------
def check_args(args) -> None:
    """Check a parsed command line (``args.verb`` says which) before the verb runs."""
    verb = getattr(args, "verb", None)
    check_finite_numbers(args)
    rules = {**FLAG_RULES, **VERB_RULES.get(verb, {})}
    online_fields = set()
    if verb in ("online", "sweep"):
        from focus_drake.runs.online import OnlineConfig

        online_fields = {f.name for f in fields(OnlineConfig)}
    for dest, value in vars(args).items():
        if dest in rules and dest not in online_fields and not isinstance(value, str):
            check_number(flag(dest), value, rules[dest])
    for dest in ("phi",):
        if dest not in online_fields:
            check_phi(flag(dest), getattr(args, dest, None))
    check_hidden("--hidden", getattr(args, "hidden", None))
    checker = _VERBS.get(verb)
    if checker is not None:
        checker(args)


def _collect(args):
    check_output_folder("--out", args.out)
    check_output_file("--record", args.record)
    check_scenario("--scenario", args.scenario)


def _view(args):
    check_output_file("--record", args.record)
    if getattr(args, "run", None) is not None:
        if not (Path(args.run) / "config.json").is_file():
            raise MissingInputError(f"--run {args.run}: no online run here "
                                    f"({Path(args.run) / 'config.json'} is missing)")
    if args.scenario is not None:
        check_scenario("--scenario", args.scenario)


def _pretrain(args):
    for d in args.data:
        check_dataset_folder("--data", d)
    for d in getattr(args, "calibration_data", None) or []:
        check_dataset_folder("--calibration-data", d)
    check_output_file("--out", args.out)
    from focus_drake.learning.dynamics import DynamicsConfig, parse_hidden
    from focus_drake.learning.workflow import dataset_domain

    settings = {k: getattr(args, k) for k in ("frame", "absolute_inputs", "architecture",
                                              "conv_channels", "conv_layers") if hasattr(args, k)}
    if args.hidden is not None:
        settings["hidden"] = parse_hidden(args.hidden)
    try:
        DynamicsConfig(**settings)
    except (ValueError, TypeError) as exc:
        raise InputError(f"model settings (--frame, --architecture, ...): {exc}") from None
    domain = dataset_domain(args.data)
    if domain != "rope" and (getattr(args, "augment_yaw", False) or getattr(args, "augment_mirror", False)):
        raise InputError(f"--augment-yaw / --augment-mirror: defined for rope data, --data is {domain} data")


def _adapt(args):
    check_dynamics_checkpoint("--model", args.model)
    for d in args.data:
        check_dataset_folder("--data", d)
    check_output_file("--out", args.out)


def _plan(args):
    scenario = check_scenario("--scenario", args.scenario)
    if not 0 <= args.task < len(scenario.tasks):
        raise InputError(f"--task {args.task}: the scenario {args.scenario} has "
                         f"{len(scenario.tasks)} tasks (0..{len(scenario.tasks) - 1})")
    if args.model:
        check_dynamics_checkpoint("--model", args.model, scenario.domain)
    if args.mde:
        check_input_file("--mde", args.mde)
    check_output_file("--record", args.record)


def _online(args):
    from focus_drake.commands.online import config_from_args
    from focus_drake.runs.online import OnlineConfig, read_config

    check_output_folder("--run", args.run)
    if args.resume:
        base = read_config(args.run)  # RunError naming the missing or corrupt config.json
    else:
        if (Path(args.run) / "config.json").exists():
            raise InputError(f"--run {args.run}: already holds a run; pass --resume to continue it "
                             f"or choose another folder")
        base = None
    try:
        cfg = config_from_args(args, base)
    except TypeError as exc:
        raise InputError(f"online settings: {exc}") from None
    if not isinstance(cfg, OnlineConfig):
        return
    if not cfg.pretrained:  # the shipped model of the scenario's domain
        from dataclasses import replace

        from focus_drake.runs.online import default_pretrained_for

        check_scenario("--scenario", cfg.scenario)
        cfg = replace(cfg, pretrained=default_pretrained_for(cfg.scenario))
    check_online_config(cfg)


def _sweep(args):
    from focus_drake.commands.online import config_from_args
    from focus_drake.runs.online import METHODS

    check_output_folder("--root", args.root)
    methods = [m for m in str(args.methods).split(",") if m]
    unknown = [m for m in methods if m not in METHODS]
    if not methods or unknown:
        raise InputError(f"--methods: unknown method(s) {unknown or methods} (known: "
                         f"{', '.join(METHODS)})")
    check_int_list("--seeds", args.seeds)
    check_int_list("--eval-iterations", getattr(args, "eval_iterations", None))
    cfg = config_from_args(args)
    if cfg.pretrained:
        check_online_config(cfg)


def _evaluate(args):
    for run in args.run:
        if not (Path(run) / "config.json").is_file():
            raise MissingInputError(f"--run {run}: no online run here ({Path(run) / 'config.json'} "
                                    f"is missing)")
    check_int_list("--iterations", args.iterations)
    check_output_file("--figure", args.figure)


def _validate(args):
    from focus_drake.commands.validate import build_config

    if args.config:
        check_input_file("--config", args.config)
    for name in ("source_data", "target_train_data", "target_validation_data"):
        if getattr(args, name, None):
            check_dataset_folder(flag(name), getattr(args, name))
    if args.model:
        check_dynamics_checkpoint("--model", args.model)
    for name in ("source_scenario", "target_scenario"):
        if getattr(args, name, None):
            check_scenario(flag(name), getattr(args, name))
    check_output_folder("--out", args.out)
    try:
        build_config(args)
    except (ValueError, TypeError) as exc:
        raise InputError(f"validation settings: {exc}") from None


def _demo(args):
    check_output_folder("--out", args.out)
    check_scenario("--scenario", args.scenario)
    if getattr(args, "model", None):
        check_dynamics_checkpoint("--model", args.model)


_VERBS = {"collect": _collect, "view": _view, "pretrain": _pretrain, "adapt": _adapt,
          "plan": _plan, "online": _online, "sweep": _sweep, "evaluate": _evaluate,
          "validate": _validate, "demo": _demo}
