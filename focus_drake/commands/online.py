"""focus-drake online: the FOCUS online-learning loop (plan, execute, fine-tune dynamics and MDE)."""

from __future__ import annotations

import typing
from dataclasses import fields


# What each OnlineConfig field's flag does (its default is added from the domain configs).
FIELD_HELP = {
    "method": "focus (FOCUS loss + MDE), all_data (unweighted fine-tuning + MDE) or all_data_no_mde "
              "(unweighted, planning without an MDE)",
    "scenario": "target scenario with tasks: a YAML path or a shipped name (target_rope, "
                "target_rope_soft, target_rope_bay2, target_watering); its domain chooses the defaults marked "
                "'the domain's'",
    "pretrained": "pre-trained dynamics: a checkpoint file or a shipped model's name",
    "iterations": "online iterations (each: the episodes, then fine-tuning)",
    "episodes_per_iteration": "episodes per iteration",
    "attempts_per_episode": "plan-then-execute cycles per episode",
    "episode_time_limit_s": "wall-clock limit of one episode (s)",
    "max_actions_per_plan": "execution stops after this many actions of one plan",
    "seed": "random seed of the run (episode N uses the generator [seed, N])",
    "empty_plan": "a plan with no action: recovery executes one random feasible action (the "
                  "original), use_attempt executes nothing and uses the attempt up",
    "planner_time_limit_s": "safety cap on the time of one plan (s); the extension budget, not "
                            "this, should end a plan",
    "planner_not_progressing": "first_extensions (the original) stops a plan only when its first "
                               "--planner-not-progressing-extensions extensions all added nothing; "
                               "in_a_row stops after that many rejected extensions in a row",
    "planner_not_progressing_extensions": "the 'not progressing' count of extensions",
    "planner_closest_node": "a plan that misses the goal ends at the closest node the planner "
                            "added (tree, the original) or the closest including the start "
                            "(with_root)",
    "planner_max_extensions": "RRT extensions per plan at most",
    "planner_num_candidates": "sampled actions tried per RRT extension",
    "planner_random_target_candidates": "sampled actions tried per RRT extension toward a random "
                                        "target (1: the original's one random control)",
    "planner_extensions_per_round": "RRT extensions batched per round (docs/planning.md)",
    "planner_smoothing_parallel": "shortcut tries batched together when smoothing a plan",
    "planner_random_accepts": "let the planner accept an edge the MDE does not trust now and then "
                              "(the paper's exploration; never in evaluation)",
    "planner_smoothing_tries": "shortcut tries when smoothing a plan",
    "planner_max_steps": "a sampled action is applied for 1..this many model steps",
    "d_max": "planner threshold on the MDE's predicted error",
    "dynamics_epochs": "dynamics fine-tuning epochs at iteration 0, on all target data so far "
                       "(iteration i: int(this + i x --dynamics-epochs-per-iteration))",
    "dynamics_epochs_per_iteration": "dynamics fine-tuning epochs added per iteration",
    "dynamics_repeat": "passes over the data per dynamics fine-tuning epoch (the original's repeat)",
    "dynamics_training": "trajectory: each episode one example, rolled out open loop from its first "
                         "state, loss over every step, FOCUS weight = product of consecutive masks; "
                         "one_step: every transition alone",
    "dynamics_trajectory_window": "trajectory training: longest example (a longer episode is cut "
                                  "into pieces)",
    "dynamics_batch_size": "dynamics fine-tuning batch size",
    "dynamics_lr": "dynamics fine-tuning learning rate (Adam)",
    "phi": "FOCUS schedule phi(j), 'a*j+b' (e.g. 0.5j, 5j+3) or a name",
    "phi_counter": "FOCUS's step j: fine_tune restarts it in every iteration's fine-tune (the "
                   "original code), global counts every fine-tuning step of the run (the paper)",
    "gamma": "FOCUS threshold on the one-step error",
    "execution": "open_loop runs a plan's first --max-actions-per-plan actions, then replans; "
                 "closed_loop replans every --closed-loop-every actions or on a deviation",
    "closed_loop_every": "closed_loop: replan after this many actions",
    "closed_loop_deviation": "closed_loop: replan as soon as the observed state is this far from "
                             "the plan",
    "mde_epochs_initial": "MDE training epochs from scratch after the first iteration",
    "mde_epochs": "MDE fine-tuning epochs after later iterations",
    "mde_epochs_per_iteration": "MDE epochs added per iteration (iteration i: int(base + i x this))",
    "mde_lr": "MDE learning rate (Adam)",
    "mde_labels": "MDE labels: open_loop = each episode's open-loop error from its first state, with "
                  "the previous error as an input (the original); one_step = each transition's error",
    "mde_label_policy": "which dynamics model labels an episode for the MDE: in_sample = the one "
                        "fine-tuned on it (the original); out_of_fold = one fine-tuned without it",
    "mde_label_folds": "out_of_fold: episode folds (one extra dynamics fine-tune each)",
    "mde_crop_size": "voxels per side of the MDE's crop around the rope (a multiple of 4)",
    "mde_crop_resolution": "side of one voxel of the MDE's crop (m)",
    "mde_output": "MDE output layer: softplus x label scale, or linear x label scale",
    "replan_error": "evaluation: replan as soon as the observed state deviates this much from the plan",
    "async_finetune": "fine-tune iteration i in a background process while iteration i+1's episodes "
                      "run with the models of iteration i-1",
    "torch_threads": "torch threads of the run's process (docs/threads.md)",
    "inference_precision": "the networks' precision when planning: fp32, or bf16 where the CPU "
                           "has native bf16 (fp32 elsewhere; recorded in config.json)",
}

# What "not given" (None) means for the OnlineConfig fields whose default is None.
_NONE_MEANS = {
    "gamma": "the pre-trained checkpoint's calibrated gamma",
    "d_max": "the pre-trained checkpoint's calibrated d_max",
    "closed_loop_deviation": "the run's gamma",
    "planner_random_target_candidates": "all --planner-num-candidates",
}

CONFIG_EPILOG = ("A default marked 'the domain's' is that of the domain of --scenario "
                 "(focus_drake/<domain>/configs/online.yaml); a flag overrides it. A resumed run "
                 "keeps its own config.json.")


def _flag_type(annotation):
    """What a flag parses to, from the config field's type (``float | None`` -> float)."""
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    return args[0] if args else annotation


def add_config_arguments(p, leave_out=()):
    """One flag per OnlineConfig field (--episodes-per-iteration, --planner-time-limit-s, ...),
    typed by the field's annotation; its help shows the default of every domain (rope, water:
    :mod:`focus_drake.commands.help_defaults`). ``leave_out``: fields the command sets itself
    (a sweep's method and seed come from --methods and --seeds), which get no flag."""
    from focus_drake.commands.help_defaults import default_text, online_defaults
    from focus_drake.runs.online.config import OnlineConfig

    by_domain = online_defaults()
    hints = typing.get_type_hints(OnlineConfig)
    p.epilog = CONFIG_EPILOG
    for f in fields(OnlineConfig):
        if f.name in leave_out:
            continue
        flag = "--" + f.name.replace("_", "-")
        kind = _flag_type(hints[f.name])
        text = FIELD_HELP[f.name]
        if f.name == "pretrained":
            p.add_argument(flag, default=None,
                           help=f"{text} (default: the shipped model of the scenario's domain, "
                                "source_rope / source_watering)")
            continue
        default = default_text({d: getattr(c, f.name) for d, c in by_domain.items()},
                               none=_NONE_MEANS.get(f.name, "not given"))
        if kind is bool:
            p.add_argument(flag, type=parse_bool, default=None,
                           metavar="BOOL", help=f"{text} ({default}; true/false, yes/no, on/off, 1/0)")
        else:
            p.add_argument(flag, type=kind, default=None, help=f"{text} ({default})")


_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


def parse_bool(value: str) -> bool:
    """A BOOL flag's value: true/false, yes/no, on/off or 1/0 (any case); anything else is
    refused (argparse turns the ValueError into one line naming the flag, exit 2)."""
    v = str(value).strip().lower()
    if v in _TRUE:
        return True
    if v in _FALSE:
        return False
    raise ValueError(value)


parse_bool.__name__ = "BOOL (true/false, yes/no, on/off, 1/0)"


def new_run_defaults(args):
    """(the fields a new run of this command line starts from, the file they are read from or
    None): the domain's ``focus_drake/<domain>/configs/online.yaml`` for the domain of
    --scenario (else of OnlineConfig's default scenario); fields it does not list keep
    OnlineConfig's defaults."""
    from focus_drake.runs.domain_configs import config_path, domain_defaults, scenario_domain
    from focus_drake.runs.online.config import OnlineConfig

    scenario = getattr(args, "scenario", None) or OnlineConfig.scenario
    domain = scenario_domain(scenario)
    if not domain:
        return {}, None
    return domain_defaults(domain, "online", OnlineConfig), config_path(domain, "online")


def config_from_args(args, base=None):
    """The OnlineConfig of a command line: ``base`` (a resumed run's config) or, for a new run,
    the scenario's domain defaults (``focus_drake/<domain>/configs/online.yaml``), with every
    flag given on top."""
    from focus_drake.runs.online.config import OnlineConfig

    values = dict(vars(base)) if base is not None else new_run_defaults(args)[0]
    for f in fields(OnlineConfig):
        v = getattr(args, f.name, None)
        if v is not None:
            values[f.name] = v
    return OnlineConfig(**values)


def add_arguments(p):
    p.add_argument("--run", required=True, help="run folder (created; holds everything of the run)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --run (after a crash; with a larger --iterations: extend it)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bars (default: a bar per iteration's episodes)")
    p.add_argument("--workers", type=int, default=1,
                   help="run each iteration's episodes in this many worker processes, one torch "
                   "thread each (the data is the same for any number; not part of the run's "
                   "settings, so a run may be resumed with another count; default 1)")
    add_config_arguments(p)


def run(args) -> int:
    from focus_drake.runs.online.loop import OnlineRun

    pretrained = args.checked_models["pretrained"]  # --pretrained, loaded by the check
    if args.resume:
        from focus_drake.runs.online.config import OnlineConfig
        from focus_drake.runs.online.run_folder import read_config

        # Flags given with --resume must match the run (a larger --iterations extends it).
        given = any(getattr(args, f.name, None) is not None for f in fields(OnlineConfig))
        asked = config_from_args(args, read_config(args.run)) if given else None
        run_ = OnlineRun(args.run, asked, resume=True, pretrained=pretrained)
    else:
        run_ = OnlineRun(args.run, config_from_args(args), pretrained=pretrained)
    summary = run_.run(progress=not args.no_progress, workers=args.workers)
    print(run_.report())
    print(f"{summary['episodes']} episodes, success rate {summary['success_rate']:.2f}; run folder {args.run}")
    return 0


def resume_hint(args) -> str:
    """What continues an interrupted run (the CLI's line after Ctrl-C): every finished
    episode and fine-tuning is kept, the interrupted one is redone."""
    from pathlib import Path

    started = (Path(args.run) / "config.json").exists()
    again = "the same command" if args.resume or not started else "the same command with --resume"
    return f"{again} resumes from {args.run}"
