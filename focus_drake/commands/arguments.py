"""Check before work: every command-line value and config field is checked when the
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

A checkpoint is checked by loading it in full (:func:`~focus_drake.checks.inputs.load_checkpoint_arg`),
and the loaded model is what the verb works with: :func:`check_args` sets
``args.checked_models`` (``{dest: model}``: ``"model"``, ``"mde"``, ``"pretrained"``, each
checkpoint the verb's check loaded), and the verb's ``run`` hands those models on (to
``adapt_from_folders``, ``OnlineRun``, ``run_validation``, the planner) instead of loading the
files again. Each checkpoint a user names is read once in the command's process.
"""

from __future__ import annotations

import math  # noqa: F401
from dataclasses import fields
from pathlib import Path

from focus_drake.errors import InputError, MissingInputError, UserError
from focus_drake.checks.fields import SEED_RULE
from focus_drake.checks.inputs import (
    FLAG_RULES,
    VERB_RULES,
    check_dataset_folder,
    check_dynamics_checkpoint,
    check_finite_numbers,
    check_hidden,
    check_input_file,
    check_no_link_loops,
    check_number,
    check_online_config,
    check_output_file,
    check_output_folder,
    check_phi,
    check_writable_folders,
    check_port_free,
    check_scenario,
    flag,
    format_numbers,
)


# The folders of an online run that a resumed run writes in.
RUN_FOLDERS = (".", "data", "episodes", "plans", "models", "iterations")


def check_int_list(name: str, value, once: bool = False) -> None:
    """A flag's list of numbers ("0,4,9", "0-3"): each >= 0, a seed <= SEED_RULE's bound, and
    with ``once`` none listed twice (a sweep's seeds: each is a run folder)."""
    if value is None or str(value).strip() in ("", "all"):
        return
    from focus_drake.runs.sweep import TooManyNumbers, parse_seeds

    try:
        items = parse_seeds(value, name)
    except TooManyNumbers as exc:
        raise InputError(f"{name}: {exc}") from None
    except ValueError:
        raise InputError(f"{name}: expected numbers like '0,4,9' or '0-3', got {value!r}") from None
    if any(i < 0 for i in items):
        raise InputError(f"{name}: must be >= 0, got {value!r}")
    if name == "--seeds" and max(items, default=0) > SEED_RULE[2]:  # each is a run's seed
        raise InputError(f"{name}: each must be <= {SEED_RULE[2]} (a run's seed), got {max(items)}")
    if once:
        from focus_drake.checks.fields import listed_twice

        twice = listed_twice(items)
        if twice:
            raise InputError(f"{name}: {', '.join(map(str, twice))} listed twice, got {value!r}")


# --- per verb --------------------------------------------------------------------------------
def check_args(args) -> dict:
    """Check a parsed command line (``args.verb`` says which) before the verb runs. Returns the
    models of the checkpoints the checks loaded, ``{dest: model}``, also set as
    ``args.checked_models`` for the verb's ``run`` (see the module docstring)."""
    verb = getattr(args, "verb", None)
    check_finite_numbers(args)
    check_no_link_loops(args)
    rules = {**FLAG_RULES, **VERB_RULES.get(verb, {})}
    online_fields = set()
    if verb in ("online", "sweep"):
        from focus_drake.runs.online.config import OnlineConfig

        online_fields = {f.name for f in fields(OnlineConfig)}
    for dest, value in vars(args).items():
        if dest in rules and dest not in online_fields and not isinstance(value, str):
            check_number(flag(dest), value, rules[dest])
    for dest in ("phi",):
        if dest not in online_fields:
            check_phi(flag(dest), getattr(args, dest, None))
    check_hidden("--hidden", getattr(args, "hidden", None))
    checker = _VERBS.get(verb)
    args.checked_models = (checker(args) if checker is not None else None) or {}
    return args.checked_models


def _collect(args):
    from focus_drake.data import check_folder_kind

    check_output_folder("--out", args.out)
    check_folder_kind(args.out, "dataset", "--out")  # not into an online run's folder
    from focus_drake.data import read_manifest

    read_manifest(args.out)  # its fields' types, before the scene is built
    check_output_file("--record", args.record)
    check_scenario("--scenario", args.scenario)


def _view(args):
    # Everything (the recorded episode's files too) before Meshcat starts.
    check_port_free("--port", args.port)
    check_output_file("--record", args.record)
    if getattr(args, "run", None) is not None:
        if args.scenario is not None:
            raise InputError("give --scenario or --run, not both")
        if args.episode is None:
            raise InputError("--run needs --episode N")
        if not (Path(args.run) / "config.json").is_file():
            raise MissingInputError(f"--run {args.run}: no online run here "
                                    f"({Path(args.run) / 'config.json'} is missing)")
        from focus_drake.runs.episode_replay import check_recorded_episode
        from focus_drake.runs.online.run_folder import check_run_records, read_config

        check_run_records(args.run, read_config(args.run))  # every record readable, first
        try:
            _, _, _, traj_file, plan_file = check_recorded_episode(args.run, args.episode,
                                                                   args.eval_iteration)
        except MissingInputError as exc:
            which = (f"--episode {args.episode}" if args.eval_iteration is None else
                     f"--eval-iteration {args.eval_iteration} --episode {args.episode}")
            raise MissingInputError(f"{which}: {exc}") from None
        _check_replay_files(traj_file, plan_file)
    elif args.scenario is None:
        raise InputError("give --scenario (a scene) or --run DIR --episode N")
    else:
        if args.eval_iteration is not None or args.episode is not None:
            raise InputError("--episode / --eval-iteration replay an episode of --run DIR")
        check_scenario("--scenario", args.scenario)


def _check_replay_files(traj_file, plan_file) -> None:
    """The recorded trajectory and plans of an episode to replay read in full (a truncated
    file is refused here, before Meshcat starts, not after)."""
    from focus_drake.data import load_trajectory
    from focus_drake.runs.plan_records import load_episode_plans

    for path, load in ((traj_file, load_trajectory), (plan_file, load_episode_plans)):
        try:
            load(path)  # a damaged file: DataError naming it (read_npz)
        except UserError:
            raise
        except (KeyError, ValueError, IndexError) as exc:  # a readable zip of other arrays
            raise InputError(f"{path}: not a recorded episode's file ({type(exc).__name__}: "
                             f"{exc}); it cannot be replayed") from None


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
    from focus_drake.learning.workflow import dataset_domain_object

    for d in args.data:
        check_dataset_folder("--data", d)
    model = check_dynamics_checkpoint("--model", args.model, dataset_domain_object(args.data),
                                      domain_from="--data")
    check_output_file("--out", args.out)
    return {"model": model}


def _plan(args):
    # Everything, the checkpoints loaded in full into the scene's domain, before Meshcat starts
    # (the command plans with the models loaded here).
    from focus_drake.commands.plan import plan_models
    from focus_drake.domains.registry import scenario_domain_object

    if getattr(args, "allow_mde_mismatch", False) and not args.mde:
        # the override of the MDE pairing check: without an MDE it would say nothing
        raise InputError("--allow-mde-mismatch needs --mde (it accepts an MDE trained for "
                         "another dynamics model; without an MDE there is no pair to check)")
    scenario = check_scenario("--scenario", args.scenario)
    if not 0 <= args.task < len(scenario.tasks):
        raise InputError(f"--task {args.task}: the scenario {args.scenario} has "
                         f"{len(scenario.tasks)} tasks (0..{len(scenario.tasks) - 1})")
    models = plan_models(args, scenario_domain_object(scenario))
    check_output_file("--record", args.record)
    return {"model": models.dynamics, "mde": models.mde}


def online_names(args, run_config=None):
    """field -> how messages name it, by where its value came from: the flag
    (``--episodes-per-iteration``) when the command line gave it; else, resuming, the field of
    the run's ``config.json``; else, for a new run, the field of the domain's online.yaml that
    set it (``.../rope/configs/online.yaml: field 'episodes_per_iteration'``), or, for a value
    no file set, ``OnlineConfig.<field>`` (the dataclass's default; for ``pretrained``, "the
    scenario's default model": the shipped model of its domain)."""
    from focus_drake.commands.online import new_run_defaults
    from focus_drake.runs.online.config import OnlineConfig

    given = {f.name for f in fields(OnlineConfig) if getattr(args, f.name, None) is not None}
    from_yaml, yaml_path = ({}, None) if run_config is not None else new_run_defaults(args)

    def name(field):
        if field in given:
            return flag(field)
        if run_config is not None:
            return f"{run_config}: field '{field}'"
        if field in from_yaml:
            return f"{yaml_path}: field '{field}'"
        if field == "pretrained":
            return "the scenario's default model"
        return f"OnlineConfig.{field}"

    return name


def _checked_online_config(args, base=None, run_config=None):
    """(cfg, model): the OnlineConfig of a command line, checked in full (ranges, choices,
    scenario, the pre-trained checkpoint; an empty --pretrained is the scenario's shipped model;
    errors name the flag), and the pre-trained model that check loaded."""
    from dataclasses import replace

    from focus_drake.commands.online import config_from_args
    from focus_drake.runs.online.config import OnlineConfig, default_pretrained_for

    name = online_names(args, run_config)
    try:
        cfg = config_from_args(args, base)
    except TypeError as exc:
        raise InputError(f"online settings: {exc}") from None
    if not isinstance(cfg, OnlineConfig):
        return cfg, None
    if not cfg.pretrained:  # the shipped model of the scenario's domain
        check_scenario(name("scenario"), cfg.scenario)
        cfg = replace(cfg, pretrained=default_pretrained_for(cfg.scenario))
    cfg.validate(name=name)
    return cfg, check_online_config(cfg, name=name)


def _online(args):
    from focus_drake.runs.online.run_folder import read_config

    from focus_drake.data import check_folder_kind

    check_output_folder("--run", args.run)
    check_folder_kind(args.run, "online run", "--run")  # not into a dataset's folder
    if args.resume:
        from focus_drake.commands.online import config_from_args
        from focus_drake.runs.online.run_folder import resume_differences

        base = read_config(args.run)  # RunError naming the missing, corrupt or mistyped config.json
        # A flag that differs from the run's settings is named before they are checked (a
        # --scenario of another domain is the flag's fault, not the run's 'pretrained').
        differs = resume_differences(base, config_from_args(args, base), name=flag)
        if differs:
            raise InputError(f"{differs}: the run in {args.run} keeps the settings of its config.json "
                             "(a larger --iterations extends it); start a new run for other settings")
        _, pretrained = _checked_online_config(args, base, Path(args.run) / "config.json")
        from focus_drake.runs.online.run_folder import check_run_records

        check_run_records(args.run, base)  # every record and trajectory, before any episode
        check_writable_folders("--run", args.run, RUN_FOLDERS)
    else:
        if (Path(args.run) / "config.json").exists():
            raise InputError(f"--run {args.run}: already holds a run; pass --resume to continue it "
                             f"or choose another folder")
        _, pretrained = _checked_online_config(args)
    return {"pretrained": pretrained}


def _sweep(args):
    from focus_drake.data import check_folder_kind
    from focus_drake.checks.fields import check_names
    from focus_drake.runs.online.config import METHODS
    from focus_drake.runs.sweep import parse_names

    check_output_folder("--root", args.root)
    check_folder_kind(args.root, "sweep root", "--root")  # its runs go in sub-folders, not into a run or dataset
    # a method or seed listed twice would be two runs writing one folder
    check_names("--methods", parse_names(args.methods), METHODS, error=InputError)
    check_int_list("--seeds", args.seeds, once=True)
    check_int_list("--eval-iterations", getattr(args, "eval_iterations", None))
    # (The pre-trained model loaded by the check is not handed on: each run of the sweep is a
    # process of its own, which loads it: focus_drake.runs.sweep.run_one.)
    cfg, _ = _checked_online_config(args)
    from focus_drake.runs.sweep import check_eval_iterations, parse_iterations

    check_eval_iterations(parse_iterations(getattr(args, "eval_iterations", None)), cfg.iterations)


def _evaluate(args):
    from focus_drake.runs.online.run_folder import finished_iterations, read_config
    from focus_drake.runs.sweep import parse_iterations

    check_int_list("--iterations", args.iterations)
    asked = parse_iterations(args.iterations)
    seen, first = {}, None
    for run in args.run:
        if not (Path(run) / "config.json").is_file():
            raise MissingInputError(f"--run {run}: no online run here ({Path(run) / 'config.json'} "
                                    f"is missing)")
        same = seen.setdefault(Path(run).resolve(), run)
        if same is not run:
            raise InputError(f"--run: {same} and {run} are the same run, given twice (its episodes "
                             "would count twice); give each run once")
        cfg = read_config(run)
        from focus_drake.runs.online.run_folder import check_run_records

        check_run_records(run, cfg)
        check_writable_folders("--run", run, (".", "evaluation"))  # its evaluation/ files
        # One row per method and iteration pools the runs: of one scenario (and domain) only.
        first = first or (run, cfg.scenario, _scenario_key(cfg.scenario))
        if _scenario_key(cfg.scenario) != first[2]:
            raise InputError(f"--run: {first[0]} is of scenario {first[1]} ({_domain_name(first[1])}) but "
                             f"{run} of {cfg.scenario} ({_domain_name(cfg.scenario)}); evaluate pools "
                             "the runs it is given: evaluate each scenario's runs separately")
        done = finished_iterations(run, cfg)
        if asked is None and not done:
            raise InputError(f"--run {run}: no fine-tuned iteration to evaluate yet (focus-drake "
                             f"online --run {run} --resume continues the run)")
        missing = [i for i in asked or [] if i not in done]
        if missing:
            raise InputError(f"--iterations {args.iterations}: run {run} has no fine-tuned iteration "
                             f"{format_numbers(missing)} (finished: {format_numbers(done) or 'none yet'})")
    check_output_file("--figure", args.figure)


def _scenario_key(scenario: str):
    """A scenario as evaluate compares runs: its file (a shipped name and its path are one)."""
    from focus_drake.paths import resolve_scenario_path

    try:
        return resolve_scenario_path(scenario).resolve()
    except FileNotFoundError:
        return str(scenario)


def _domain_name(scenario: str) -> str:
    from focus_drake.runs.domain_configs import scenario_domain

    return f"domain {scenario_domain(scenario) or 'unknown'}"


def _validate(args):
    from focus_drake.commands.validate import build_config

    if args.config:
        if args.small:  # the config's sizes are the run's: --small would be ignored
            raise InputError("give --config or --small, not both (a config.json holds its run's sizes; "
                             "a --small run's config.json has small: true)")
        check_input_file("--config", args.config)
    for name in ("source_data", "target_train_data", "target_validation_data"):
        if getattr(args, name, None):
            check_dataset_folder(flag(name), getattr(args, name))
    checked = {}
    if args.model:
        # Of the target data's domain when it is given (validation loads it so).
        data = args.target_train_data or args.target_validation_data
        if data:
            from focus_drake.learning.workflow import dataset_domain

            checked["model"] = check_dynamics_checkpoint(
                "--model", args.model, dataset_domain([data]),
                domain_from=flag("target_train_data" if args.target_train_data
                                 else "target_validation_data"))
        else:
            checked["model"] = check_dynamics_checkpoint("--model", args.model)
    for name, data_names in (("source_scenario", ("source_data",)),
                             ("target_scenario", ("target_train_data", "target_validation_data"))):
        if getattr(args, name, None):
            scenario = check_scenario(flag(name), getattr(args, name))
            for data in data_names:
                if getattr(args, data, None):
                    check_data_scenario(flag(data), getattr(args, data), flag(name), scenario)
    if not args.config:
        # A scenario no flag names is the one the data records: it must load too (by name, or
        # the data folder's scenario.yaml; else InputError naming the data flag).
        from focus_drake.commands.validate import data_scenarios

        data_scenarios(args)
    from focus_drake.data import check_folder_kind

    check_output_folder("--out", args.out)
    check_folder_kind(args.out, "validation run", "--out")  # not into a dataset or an online run
    try:
        build_config(args)
    except UserError:
        raise  # names the --config file and field already
    except (ValueError, TypeError) as exc:
        raise InputError(f"validation settings: {exc}") from None
    return checked


def check_data_scenario(data_flag: str, folder, scenario_flag: str, scenario) -> None:
    """Refuse a dataset collected in another scenario than the one the user named (by name;
    a dataset that records none is taken as given)."""
    from focus_drake.data import dataset_scenario

    recorded, where = dataset_scenario(folder)
    if recorded is not None and recorded != scenario.name:
        raise InputError(f"{data_flag} {folder}: collected in scenario '{recorded}' (its {where}), "
                         f"but {scenario_flag} is '{scenario.name}'")


def _demo(args):
    from focus_drake.domains.registry import scenario_domain_object

    from focus_drake.commands.demo import check_demo_folder

    from focus_drake.data import check_folder_kind

    check_output_folder("--out", args.out)
    check_folder_kind(args.out, "demo", "--out")  # not into a dataset or an online run
    scenario = check_scenario("--scenario", args.scenario)
    checked = {}
    if getattr(args, "model", None):
        checked["model"] = check_dynamics_checkpoint("--model", args.model,
                                                     scenario_domain_object(scenario))
    check_demo_folder(args)  # one demo per --out (a larger --iterations extends it)
    return checked


_VERBS = {"collect": _collect, "view": _view, "pretrain": _pretrain, "adapt": _adapt,
          "plan": _plan, "online": _online, "sweep": _sweep, "evaluate": _evaluate,
          "validate": _validate, "demo": _demo}
