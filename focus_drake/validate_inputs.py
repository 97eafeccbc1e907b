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

import math
import os
from dataclasses import fields
from pathlib import Path

from focus_drake.errors import InputError, MissingInputError, OutputPathError

# --- rules -----------------------------------------------------------------------------------
# (lower bound, inclusive?, upper bound or None); numbers are also required to be finite.
AT_LEAST_1 = (1, True, None)
AT_LEAST_0 = (0, True, None)
POSITIVE = (0, False, None)

# Flags by argparse dest, the same rule in every verb that has the flag.
FLAG_RULES = {
    "trajectories": AT_LEAST_1, "actions": AT_LEAST_1, "record_actions": AT_LEAST_1,
    "workers": (1, True, 256), "seed": AT_LEAST_0, "epochs": AT_LEAST_1,
    "pretrain_epochs": AT_LEAST_1, "batch_size": AT_LEAST_1, "lr": POSITIVE,
    "horizon": AT_LEAST_1, "grad_clip": AT_LEAST_0, "val_fraction": (0, True, 1, False),
    "gamma": POSITIVE, "d_max": POSITIVE, "episodes": AT_LEAST_1, "eval_episodes": AT_LEAST_1,
    "plan_time_limit": POSITIVE, "eval_plan_time_limit": POSITIVE, "attempts": AT_LEAST_1,
    "task": AT_LEAST_0, "port": (1, True, 65535), "duration": POSITIVE,
    "seeds": AT_LEAST_1, "source_trajectories": AT_LEAST_1,
    "target_train_trajectories": AT_LEAST_1, "target_validation_trajectories": AT_LEAST_1,
    "eval_episodes_per_iteration": AT_LEAST_1, "percentile": (0, False, 100, False),
    "conv_channels": AT_LEAST_1, "conv_layers": AT_LEAST_1, "episode": AT_LEAST_0,
    "eval_iteration": AT_LEAST_0,
}
# Per-verb exceptions to FLAG_RULES.
VERB_RULES = {
    "view": {"actions": AT_LEAST_0},
    "demo": {"iterations": AT_LEAST_1},
}

# OnlineConfig fields (gamma and d_max: None = the checkpoint's calibrated value).
ONLINE_RULES = {
    "iterations": AT_LEAST_1, "episodes_per_iteration": AT_LEAST_1,
    "attempts_per_episode": AT_LEAST_1, "episode_time_limit_s": POSITIVE,
    "max_actions_per_plan": AT_LEAST_1, "seed": AT_LEAST_0, "planner_time_limit_s": POSITIVE,
    "planner_max_extensions": AT_LEAST_1, "planner_num_candidates": AT_LEAST_1,
    "planner_smoothing_tries": AT_LEAST_0, "planner_max_steps": AT_LEAST_1, "d_max": POSITIVE,
    "dynamics_epochs": AT_LEAST_1, "dynamics_batch_size": AT_LEAST_1, "dynamics_lr": POSITIVE,
    "gamma": POSITIVE, "mde_epochs_initial": AT_LEAST_1, "mde_epochs": AT_LEAST_1,
    "mde_lr": POSITIVE, "replan_error": POSITIVE, "torch_threads": (1, True, 64),
    "workers": (1, True, 256),
}


def flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def check_number(name: str, value, rule) -> None:
    """Raise InputError naming ``name`` unless ``value`` is a finite number within ``rule``."""
    if value is None or isinstance(value, bool):
        return
    if not isinstance(value, (int, float)):
        return
    lo, lo_inclusive, hi = rule[:3]
    hi_inclusive = rule[3] if len(rule) > 3 else True
    if not math.isfinite(value):
        raise InputError(f"{name}: must be a finite number, got {value}")
    if lo is not None and (value < lo or (value == lo and not lo_inclusive)):
        raise InputError(f"{name}: must be {'>=' if lo_inclusive else '>'} {lo}, got {value}")
    if hi is not None and (value > hi or (value == hi and not hi_inclusive)):
        raise InputError(f"{name}: must be {'<=' if hi_inclusive else '<'} {hi}, got {value}")


def check_finite_numbers(args) -> None:
    for dest, value in vars(args).items():
        if isinstance(value, float) and not math.isfinite(value):
            raise InputError(f"{flag(dest)}: must be a finite number, got {value}")


# --- paths -----------------------------------------------------------------------------------
def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_output_file(name: str, path) -> None:
    """An output file: not a folder, its parent a folder that exists or can be made, writable."""
    if path is None:
        return
    p = Path(path)
    if p.is_dir():
        raise OutputPathError(f"{name} {path}: is a folder, expected a file path")
    if p.exists() and not os.access(p, os.W_OK):
        raise OutputPathError(f"{name} {path}: exists and is not writable")
    _check_parent(name, path, p.parent)


def check_output_folder(name: str, path) -> None:
    """An output folder: not a file, itself (or its nearest existing parent) writable."""
    if path is None:
        return
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputPathError(f"{name} {path}: is a file, expected a folder")
    if p.is_dir():
        if not os.access(p, os.W_OK | os.X_OK):
            raise OutputPathError(f"{name} {path}: the folder is not writable")
        return
    _check_parent(name, path, p.parent)


def _check_parent(name, path, parent: Path) -> None:
    base = _nearest_existing(parent)
    if not base.is_dir():
        raise OutputPathError(f"{name} {path}: {base} is a file, not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise OutputPathError(f"{name} {path}: cannot write in {base} (permission denied or "
                              f"read-only)")


def check_input_file(name: str, path) -> Path:
    p = Path(path)
    if not p.exists():
        raise MissingInputError(f"{name} {path}: file not found")
    if p.is_dir():
        raise MissingInputError(f"{name} {path}: is a folder, expected a file")
    return p


def check_dataset_folder(name: str, path) -> None:
    from focus_drake.data import list_trajectories

    p = Path(path)
    if not p.exists():
        raise MissingInputError(f"{name} {path}: dataset folder not found")
    if not p.is_dir():
        raise MissingInputError(f"{name} {path}: is a file, expected a dataset folder")
    if not list_trajectories(p):
        raise MissingInputError(f"{name} {path}: no trajectory files (traj_*.npz) in it")


def resolve_checkpoint(name: str, spec) -> Path:
    """A checkpoint given as a path, or as the bare name of a shipped one (models/pretrained)."""
    from focus_drake.paths import resolve_model_path

    try:
        return resolve_model_path(spec)
    except FileNotFoundError as exc:
        raise MissingInputError(f"{name} {spec}: {exc}") from None


def check_dynamics_checkpoint(name: str, spec, domain: str | None = None) -> dict:
    """A readable dynamics checkpoint (of ``domain`` if given); returns its payload."""
    from focus_drake.learning.checkpoint import CheckpointError, read_checkpoint

    path = check_input_file(name, resolve_checkpoint(name, spec))
    try:
        payload = read_checkpoint(path)
    except CheckpointError as exc:
        raise InputError(f"{name}: {exc}") from None
    if domain is not None and payload.get("domain") != domain:
        raise InputError(f"{name} {spec}: field 'domain' of the checkpoint is "
                         f"{payload.get('domain')!r} but the scenario is a {domain!r} scene")
    return payload


def check_scenario(name: str, spec):
    """Load and check a scenario in full (ScenarioError names the file and field)."""
    from focus_drake.scenario_checks import load_any_scenario

    return load_any_scenario(spec)


# --- text values -----------------------------------------------------------------------------
def check_phi(name: str, value) -> None:
    if value is None:
        return
    from focus_drake.learning.losses import parse_phi

    try:
        phi = parse_phi(value)
        v = float(phi(0.0)), float(phi(1000.0))
    except (ValueError, TypeError) as exc:
        raise InputError(f"{name}: {exc}") from None
    if not all(math.isfinite(x) for x in v):
        raise InputError(f"{name}: the schedule {value!r} is not finite")


def check_hidden(name: str, value) -> None:
    if value is None:
        return
    from focus_drake.learning.dynamics import parse_hidden

    try:
        sizes = parse_hidden(value)
    except ValueError as exc:
        raise InputError(f"{name}: {exc}") from None
    if not sizes or any(not 1 <= h <= 65536 for h in sizes):
        raise InputError(f"{name}: hidden sizes must be 1..65536, like '512,512', got {value!r}")


def check_int_list(name: str, value) -> None:
    if value is None or str(value).strip() in ("", "all"):
        return
    from focus_drake.sweep import parse_seeds

    try:
        items = parse_seeds(value, name)
    except ValueError:
        raise InputError(f"{name}: expected numbers like '0,4,9' or '0-3', got {value!r}") from None
    if any(i < 0 for i in items):
        raise InputError(f"{name}: must be >= 0, got {value!r}")


# --- the online configuration ----------------------------------------------------------------
def check_online_config(cfg, via_flags: bool = True, files: bool = True) -> None:
    """Every OnlineConfig field in range, phi parsable and, with ``files``, the scenario
    loadable with tasks and the pre-trained checkpoint readable and of the scenario's domain
    (InputError names the field and its flag)."""
    def name(field):
        return f"OnlineConfig.{field} ({flag(field)})" if via_flags else f"OnlineConfig.{field}"

    for f in fields(cfg):
        value = getattr(cfg, f.name)
        if f.name in ONLINE_RULES:
            check_number(name(f.name), value, ONLINE_RULES[f.name])
        elif isinstance(value, float) and not math.isfinite(value):
            raise InputError(f"{name(f.name)}: must be a finite number, got {value}")
    check_phi(name("phi"), cfg.phi)
    if not files:
        return
    scenario = check_scenario(name("scenario"), cfg.scenario)
    if not scenario.tasks:
        raise InputError(f"{name('scenario')}: scenario {cfg.scenario} lists no tasks (start/goal "
                         f"pairs), which the online loop needs")
    if cfg.pretrained:
        check_dynamics_checkpoint(name("pretrained"), cfg.pretrained, scenario.domain)


# --- per verb --------------------------------------------------------------------------------
def check_args(args) -> None:
    """Check a parsed command line (``args.verb`` says which) before the verb runs."""
    verb = getattr(args, "verb", None)
    check_finite_numbers(args)
    rules = {**FLAG_RULES, **VERB_RULES.get(verb, {})}
    online_fields = set()
    if verb in ("online", "sweep"):
        from focus_drake.online import OnlineConfig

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
    from focus_drake.online import OnlineConfig, read_config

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

        from focus_drake.online import default_pretrained_for

        check_scenario("--scenario", cfg.scenario)
        cfg = replace(cfg, pretrained=default_pretrained_for(cfg.scenario))
    check_online_config(cfg)


def _sweep(args):
    from focus_drake.commands.online import config_from_args
    from focus_drake.online import METHODS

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
