"""focus-drake online: the FOCUS online-learning loop (plan, execute, fine-tune dynamics and MDE)."""

from __future__ import annotations

import typing
from dataclasses import fields


# What "not given" (None) means for the OnlineConfig fields whose default is None.
_NONE_MEANS = {
    "gamma": "the pre-trained checkpoint's calibrated gamma",
    "d_max": "the pre-trained checkpoint's calibrated d_max",
    "closed_loop_deviation": "the run's gamma",
}


def _flag_type(annotation):
    """What a flag parses to, from the config field's type (``float | None`` -> float)."""
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    return args[0] if args else annotation


def add_config_arguments(p):
    """One flag per OnlineConfig field (--episodes-per-iteration, --planner-time-limit-s, ...),
    typed by the field's annotation."""
    from focus_drake.runs.online import OnlineConfig

    defaults = OnlineConfig()
    hints = typing.get_type_hints(OnlineConfig)
    for f in fields(OnlineConfig):
        flag = "--" + f.name.replace("_", "-")
        default = getattr(defaults, f.name)
        kind = _flag_type(hints[f.name])
        if f.name == "pretrained":
            p.add_argument(flag, default=None,
                           help="pre-trained dynamics: a checkpoint file or a shipped model's name "
                                "(default: the shipped model of the scenario's domain, source_rope / "
                                "source_watering)")
        elif kind is bool:
            p.add_argument(flag, type=lambda v: v.lower() in ("1", "true", "yes", "on"), default=None,
                           metavar="BOOL", help=f"(default {default})")
        elif default is None:
            p.add_argument(flag, type=kind, default=None,
                           help=f"(default: {_NONE_MEANS.get(f.name, 'not given')})")
        else:
            p.add_argument(flag, type=kind, default=None, help=f"(default {default!r})")


def config_from_args(args, base=None):
    """The OnlineConfig of a command line: ``base`` (a resumed run's config) or, for a new run,
    the scenario's domain defaults (``focus_drake/<domain>/configs/online.yaml``), with every
    flag given on top."""
    from focus_drake.runs.domain_configs import domain_defaults, scenario_domain
    from focus_drake.runs.online import OnlineConfig

    if base is not None:
        values = dict(vars(base))
    else:
        scenario = getattr(args, "scenario", None) or OnlineConfig.scenario
        domain = scenario_domain(scenario)
        values = domain_defaults(domain, "online", OnlineConfig) if domain else {}
    for f in fields(OnlineConfig):
        v = getattr(args, f.name, None)
        if v is not None:
            values[f.name] = v
    return OnlineConfig(**values)


def add_arguments(p):
    p.add_argument("--run", required=True, help="run folder (created; holds everything of the run)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --run (after a crash; with a larger --iterations: extend it)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--workers", type=int, default=1,
                   help="run each iteration's episodes in this many worker processes, one torch "
                   "thread each (the data is the same for any number; not part of the run's "
                   "settings, so a run may be resumed with another count; default 1)")
    add_config_arguments(p)


def run(args) -> int:
    from focus_drake.runs.online import OnlineRun

    if args.resume:
        from focus_drake.runs.online import OnlineConfig, read_config

        # Flags given with --resume must match the run (a larger --iterations extends it).
        given = any(getattr(args, f.name, None) is not None for f in fields(OnlineConfig))
        asked = config_from_args(args, read_config(args.run)) if given else None
        run_ = OnlineRun(args.run, asked, resume=True)
    else:
        run_ = OnlineRun(args.run, config_from_args(args))
    summary = run_.run(progress=not args.no_progress, workers=args.workers)
    print(run_.report())
    print(f"{summary['episodes']} episodes, success rate {summary['success_rate']:.2f}; run folder {args.run}")
    return 0
