"""focus-drake plan: plan with the learned models and execute in a scene, recorded in Meshcat.

Rope and watering scenes alike (the recorder is the scenario's domain's, see
:mod:`focus_drake.runs.replays`). The replay draws the RRT tree (green where the MDE trusts the
edge, red where not; rope: over the rope centroids, water: over the container positions), the
model's prediction after each action over the executed scene (rope: green tubes; water: a
green stick along the planned container's tilt) and the goal (rope: the goal region; water: a
frame at the level the goal fills the target container to, gold at the end if the goal was
reached, red if not).
"""

from __future__ import annotations


def add_arguments(p):
    from focus_drake.paths import shipped_scenarios_text

    p.add_argument("--scenario", default="target_rope",
                   help="scenario with tasks, rope or watering: a YAML path or a shipped name, "
                        f"{shipped_scenarios_text()} (default target_rope)")
    p.add_argument("--model", default=None,
                   help="dynamics checkpoint: a file or a shipped model's name (default: the shipped "
                        "model of the scenario's domain, source_rope / source_watering)")
    p.add_argument("--d-max", type=float, default=None,
                   help="planner threshold on the MDE's error (default: the dynamics checkpoint's "
                        "calibrated d_max; the domain's for a checkpoint without one)")
    p.add_argument("--mde", default=None,
                   help="MDE checkpoint: a file or a shipped MDE's name (bay_rope_mde, trained for "
                        "source_rope in target_rope_soft); default: plan without an MDE")
    p.add_argument("--allow-mde-mismatch", action="store_true",
                   help="plan with an MDE trained for another dynamics model than --model (an "
                        "experiment: its predicted errors are that model's); default: refused")
    p.add_argument("--task", type=int, default=0, help="index of the scenario's task (default 0)")
    p.add_argument("--record", default="plan_replay.html", help="HTML replay to write (default plan_replay.html)")
    p.add_argument("--attempts", type=int, default=3, help="plan-then-execute attempts (default 3)")
    p.add_argument("--plan-time-limit", type=float, default=None,
                   help="time cap of each plan, s (default: OnlineConfig's planner_time_limit_s, 300; "
                        "the planner stops by its own rule well before it)")
    p.add_argument("--seed", type=int, default=0,
                   help="random seed of the planner's sampling (default 0)")


def model_choice(args, domain) -> tuple[str, str | None]:
    """(the dynamics checkpoint to plan with, how messages name it): ``--model`` as given (named
    by the flag: None), else the shipped model of the scenario's domain, named as that default
    (no flag was given)."""
    if args.model is not None:
        return args.model, None
    from focus_drake.checks.inputs import default_model_label
    from focus_drake.paths import default_pretrained

    model = default_pretrained(domain.name)
    return model, default_model_label(model, domain.name)


def plan_models(args, domain):
    """The models of a plan, loaded in full into ``domain`` (one line naming the flag or the
    default model for a bad file). The command-line check calls it; :func:`run` plans with
    the models it loaded (``args.checked_models``). An MDE trained for another dynamics model
    is refused in one line naming both, unless ``--allow-mde-mismatch``
    (:func:`focus_drake.learning.pairing.check_pairing`)."""
    from focus_drake.checks.inputs import (check_dynamics_checkpoint, check_mde_checkpoint,
                                           check_mde_pairing)
    from focus_drake.runs.online.episode import Models

    model, what = model_choice(args, domain)
    dynamics = check_dynamics_checkpoint("--model", model, domain, what=what)
    mde = check_mde_checkpoint("--mde", args.mde, domain) if args.mde else None
    check_mde_pairing("--mde", args.mde, mde, dynamics,
                      allow_mismatch=getattr(args, "allow_mde_mismatch", False),
                      dynamics_text=f"--model {model}" if what is None else f"the {what}")
    return Models(dynamics, mde)


def run(args) -> int:
    import numpy as np

    from focus_drake.domains.base import unit_suffix
    from focus_drake.domains.registry import make_environment
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.episode import Models
    from focus_drake.domains.registry import load_any_scenario, scenario_domain_object
    from focus_drake.runs.replays import record_episode
    from focus_drake.viz import replay_line, start_meshcat

    # The models the check loaded (every input was checked, commands.arguments), then the
    # server and scene.
    scenario = load_any_scenario(args.scenario)
    domain = scenario_domain_object(scenario)
    model, default = model_choice(args, domain)
    if default is not None:
        print(f"dynamics model: the {default}")
    models = Models(args.checked_models["model"], args.checked_models["mde"])
    if models.mde is not None:
        print(f"MDE: {args.mde} (--mde)")
    env = make_environment(scenario, meshcat=start_meshcat())
    tasks = env.tasks()
    from focus_drake.learning.thresholds import describe, resolve_thresholds

    # The thresholds, resolved once here (--d-max, else the model's calibrated, else the
    # domain's) and passed down as floats: d_max for the planner and the replay's colours.
    thresholds = resolve_thresholds(models.dynamics, env.domain, d_max=args.d_max, checkpoint=model)
    if models.mde is not None:
        print(describe(thresholds, env.domain.error_unit))
    else:  # no d_max to report: without an MDE the planner has no constraint on the model error
        print("no MDE (--mde): the planner trusts the model everywhere (no d_max)")
    cap = {} if args.plan_time_limit is None else {"planner_time_limit_s": args.plan_time_limit}
    cfg = OnlineConfig(pretrained=model, attempts_per_episode=args.attempts, scenario=args.scenario,
                       gamma=thresholds["gamma"], d_max=thresholds["d_max"], **cap)
    metrics = record_episode(env, models, tasks[args.task], cfg, args.record,
                             rng=np.random.default_rng(args.seed), evaluation=True)
    print(f"task {tasks[args.task].name}: success {metrics['success']}, plans {metrics['plans']} "
          f"({metrics['plans_reaching_goal']} reaching the goal in the model), final distance "
          f"{metrics['final_goal_distance']:.3f}{unit_suffix(env.domain.goal_distance_unit)}, model error "
          f"{metrics['model_error']:.4f}{unit_suffix(env.domain.error_unit)}")
    print(replay_line(args.record, metrics["replay_seconds"]))
    return 0
