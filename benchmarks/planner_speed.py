"""Planner speed: the batched RRT against OMPL's control RRT and a batch-1 loop, same run.

    .venv/bin/python benchmarks/planner_speed.py [--model NAME|PATH] [--mde PATH]
        [--scenario target_rope] [--extensions-per-round E] [--ompl-seconds S]
        [--bf16 auto|on|off]
    .venv/bin/python benchmarks/planner_speed.py --analytic
    .venv/bin/python benchmarks/planner_speed.py --pair focus_it7|phi_const_it7

Measured in one run, over the same models, the same engine-bay tasks (starts and goals of the
scenario, default ``target_rope``) and the same feasibility (workspace, obstacles, the robot's
inverse kinematics), on one torch thread:

  * batched, no MDE: the planner as shipped (rounds of E extensions x K candidates, one
    dynamics call per round, lazy feasibility) -> ``batched_propagations_per_s``;
  * batched with the MDE -> ``with_mde_propagations_per_s``, ``mde_edges_per_s`` (edges per
    second spent inside the MDE's calls) and ``median_plan_seconds`` (wall time of a whole
    ``plan`` call, smoothing included, median over the tasks);
  * OMPL-style batch 1: one candidate per extension and one extension per round, so every
    dynamics call and every MDE call is for ONE transition (the original's OMPL control-RRT
    loop), with the MDE if one is given -> ``ompl_style_batch1_propagations_per_s``, on a
    smaller extension budget per task;
  * OMPL's own control RRT (``ompl.control.RRT`` from the PyPI wheel, the optional ``bench``
    extra: ``pip install ompl==2.0.1``; ``make bench`` installs it) over the same models,
    feasibility, MDE threshold and random accepts, a Python state propagator calling the models
    at batch 1 (the peer a user would pick; see :func:`run_ompl_rrt`), ``--ompl-seconds`` per
    task -> ``ompl_rrt_propagations_per_s`` and ``with_mde_vs_ompl_rrt_ratio``; without OMPL
    installed these two lines are not printed (one line on stderr says so);
  * the ratios ``with_mde_vs_ompl_style_ratio`` (and without the MDE) and, for the bound, the
    dynamics model's own throughput at batch 1 and at the batched planner's batch size;
  * bf16 inference (``--bf16``, :mod:`focus_drake.learning.precision`): the batched planner
    again with both networks' layers in bf16 -> the same figures with a ``_bf16`` suffix and
    ``bf16_vs_fp32_with_mde_ratio``; by default only where the CPU has native bf16
    (``avx512_bf16`` / ``amx_bf16``); ``--bf16 on`` measures it emulated elsewhere, suffixed
    ``_bf16_emulated``.

``--pair NAME``: a dynamics model and the MDE trained with it in one run of the issue-13
online study, as the online loop plans with them (shipped in models/benchmark/, data card
models/benchmark/README.md), on the study's scene ``target_rope_soft`` with the study's
planner settings (5 s, 1,600 extensions, d_max 0.0255 m, random accepts on):
``focus_it7`` (FOCUS, phi 0.5 j per fine-tune, seed 0, after iteration 7: an MDE that rejects
almost every candidate) and ``phi_const_it7`` (FOCUS, phi 0.5 j + 43, seed 0, after iteration 7:
the variant whose MDE lets plans through). docs/planning.md says which figures are judged on
which pair (decided before they were measured).

A propagation is one transition predicted by the dynamics model while growing the tree.

Models: ``--model`` (default: the shipped ``source_rope``, models/pretrained/source_rope.pt)
and ``--mde`` (an MDE checkpoint trained on the target scene, for example an online run's
models/mde_000.pt). Without a dynamics model it exits non-zero with one line; without
``--mde`` it measures and prints only the figures that need no MDE. ``--analytic`` uses the
analytic rope model and a sphere-region MDE in free space, and says so.
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
import time
from pathlib import Path

import numpy as np

from focus_drake.domains.base import get_domain
from focus_drake.rope.analytic import AnalyticRopeDynamics, SphereRegionMDE, rope_start_state
from focus_drake.rope.planning import make_rope_feasibility
from focus_drake.planning.rrt import PlannerConfig, plan
from focus_drake.planning.sampling import make_displacement_sampler, per_point_max_norm

WORKSPACE_LOWER = np.array([-0.8, -0.8, 0.3])
WORKSPACE_UPPER = np.array([0.8, 0.8, 1.4])
MAX_GRIPPER_DISTANCE = 0.78


# name: (dynamics, MDE) in models/benchmark/; the study's scene and planner settings.
PAIRS = {
    "focus_it7": ("focus_it7_dynamics.pt", "focus_it7_mde.pt"),
    "phi_const_it7": ("phi_const_it7_dynamics.pt", "phi_const_it7_mde.pt"),
}
PAIR_SCENARIO = "target_rope_soft"
PAIR_PLANNER = dict(time_limit_s=5.0, max_extensions=1600, d_max=0.025537995249032972,
                    random_accepts=True)


class BenchmarkError(RuntimeError):
    pass


def apply_pair(args) -> dict:
    """Sets args.model / args.mde / args.scenario from ``--pair``; the planner overrides."""
    if args.pair is None:
        return {}
    from focus_drake.paths import models_dir

    folder = Path(models_dir()) / "benchmark"
    dyn, mde = (folder / name for name in PAIRS[args.pair])
    for path in (dyn, mde):
        if not path.exists():
            raise BenchmarkError(f"--pair {args.pair}: {path} is missing")
    args.model, args.mde, args.scenario = str(dyn), mde, PAIR_SCENARIO
    return dict(PAIR_PLANNER)


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default=None,
                        help="dynamics checkpoint or shipped model name (default source_rope)")
    parser.add_argument("--mde", type=Path, default=None, help="MDE checkpoint")
    parser.add_argument("--pair", choices=sorted(PAIRS), default=None,
                        help="an online-study model pair from models/benchmark/ (sets --model, "
                             "--mde, --scenario and the study's planner settings)")
    parser.add_argument("--scenario", default=None,
                        help="scenario whose tasks are planned (default target_rope, the engine bay)")
    parser.add_argument("--analytic", action="store_true",
                        help="analytic rope model and sphere-region MDE in free space instead")
    parser.add_argument("--goals", type=int, default=12, help="number of tasks (default 12)")
    parser.add_argument("--candidates", type=int, default=None, help="K (default the planner's)")
    parser.add_argument("--extensions-per-round", type=int, default=None,
                        help="E (default the planner's)")
    parser.add_argument("--ompl-extensions", type=int, default=150,
                        help="extension budget per task of the OMPL-style loop (default 150)")
    parser.add_argument("--plan-time-limit", type=float, default=None,
                        help="planner time limit per task (s, default 10)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--mde-backend", choices=("numba", "numpy"), default="numba",
                        help="the MDE's inference backend (default numba; numpy: the reference)")
    parser.add_argument("--ompl-seconds", type=float, default=1.0,
                        help="time per task of OMPL's control RRT (default 1 s; 0: skip it)")
    parser.add_argument("--bf16", choices=("auto", "on", "off"), default="auto",
                        help="also measure the batched planner with bf16 inference (_bf16 "
                             "figures): auto (default) where the CPU has native bf16, on: "
                             "also emulated (slow, says so), off: never")
    args = parser.parse_args(argv)
    if args.goals < 1:
        parser.error(f"--goals must be >= 1, got {args.goals}")
    if args.pair is not None:
        given = [flag for flag, value in (("--model", args.model), ("--mde", args.mde),
                                          ("--scenario", args.scenario),
                                          ("--plan-time-limit", args.plan_time_limit))
                 if value is not None] + (["--analytic"] if args.analytic else [])
        if given:
            parser.error(f"--pair sets the model, MDE, scenario and planner limits itself; "
                         f"drop {', '.join(given)}")
    args.model = "source_rope" if args.model is None else args.model
    args.scenario = "target_rope" if args.scenario is None else args.scenario
    args.plan_time_limit = 10.0 if args.plan_time_limit is None else args.plan_time_limit
    return args


def load_models(args, domain):
    """(dynamics, mde or None, label)."""
    if args.analytic:
        return AnalyticRopeDynamics(), None, "analytic"
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.learning.mde.estimator import ModelDeviationEstimator
    from focus_drake.learning.pairing import check_pairing
    from focus_drake.paths import resolve_model_path

    try:
        model_path = resolve_model_path(args.model)
    except FileNotFoundError as err:
        raise BenchmarkError(f"{err} (pass --model PATH, or --analytic)") from None
    if args.mde is not None and not args.mde.exists():
        raise BenchmarkError(f"MDE checkpoint not found: {args.mde}")
    try:
        dynamics = load_dynamics(model_path, domain)
        mde = ModelDeviationEstimator.load(args.mde, domain) if args.mde else None
        # an MDE of another model measures nothing a planner would meet (learning.pairing)
        check_pairing(mde, dynamics, mde_label=f"--mde {args.mde}",
                      dynamics_label_text=f"--model {args.model}", override=None)
    except (OSError, ValueError) as err:
        raise BenchmarkError(str(err)) from err
    if mde is not None:
        mde.inference_backend = args.mde_backend
    mde_label = f", MDE {args.mde} (backend {args.mde_backend})" if args.mde else ""
    return dynamics, mde, f"{model_path}{mde_label}"


def load_problem(args, domain, mde=None):
    """(starts (G, S), goals (G, 3), feasible, sampler, kwargs for plan())."""
    if not args.analytic:
        os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")
        from focus_drake.domains.registry import make_environment

        try:
            env = make_environment(str(args.scenario))
        except Exception as err:  # noqa: BLE001 - any scenario problem stops the benchmark
            raise BenchmarkError(f"cannot build scenario {args.scenario}: {err}") from err
        tasks = env.tasks()[: args.goals]
        if not tasks:
            raise BenchmarkError(f"scenario {args.scenario} lists no tasks")
        starts = np.array([env.reset_to_task(t) for t in tasks])
        goals = np.array([t.goal for t in tasks], dtype=float)
        problem = env.planning_problem()
        if mde is not None and hasattr(mde, "set_scene"):
            mde.set_scene(env.scene_voxels())
        kwargs = dict(projection=problem.projection, sample_target=problem.sample_target,
                      action_norm=problem.action_norm)
        return starts, goals, problem.feasible, problem.sample_actions, kwargs
    # Free space: a rope hanging between two grippers, goals around its middle.
    start = rope_start_state(AnalyticRopeDynamics())
    middle = domain.rope_points(start)[domain.num_points // 2]
    rng = np.random.default_rng(args.seed)
    directions = rng.standard_normal((args.goals, 3))
    directions[:, 2] = np.abs(directions[:, 2])
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    goals = middle + directions * rng.uniform(0.2, 0.4, size=(args.goals, 1))
    feasible = make_rope_feasibility(WORKSPACE_LOWER, WORKSPACE_UPPER, MAX_GRIPPER_DISTANCE)
    starts = np.repeat(start[None], len(goals), axis=0)
    sampler = make_displacement_sampler(domain, max_displacement=0.10)
    return starts, goals, feasible, sampler, dict(action_norm=per_point_max_norm)


class TimedMDE:
    """Counts the seconds spent inside the MDE (for ``mde_edges_per_s``)."""

    def __init__(self, inner):
        self.inner, self.seconds = inner, 0.0

    def predict_error(self, states, actions, next_states):
        t0 = time.perf_counter()
        out = np.asarray(self.inner.predict_error(states, actions, next_states))
        self.seconds += time.perf_counter() - t0
        return out


def run_tasks(starts, goals, dynamics, mde, feasible, sampler, domain, config, seed, kwargs):
    """Plan every task; (propagations, growth seconds, plan seconds list, reached, stats)."""
    props, grow, seconds, reached, mde_edges, extensions = 0, 0.0, [], 0, 0, 0
    for g, goal in enumerate(goals):
        t0 = time.perf_counter()
        result = plan(starts[g], goal, dynamics, mde, feasible, sampler, domain, config,
                      np.random.default_rng((seed, g)), **kwargs)
        seconds.append(time.perf_counter() - t0)
        props += result.stats.propagations
        grow += result.stats.planning_seconds
        reached += result.reached_goal
        mde_edges += result.stats.mde_edges
        extensions += result.stats.extensions
    return dict(props=props, grow=grow, seconds=seconds, reached=reached, mde_edges=mde_edges,
                extensions=extensions)


OMPL_PIN = "ompl==2.0.1"  # the `bench` extra of pyproject.toml


def ompl_available() -> bool:
    try:
        import ompl.control  # noqa: F401
    except ImportError:
        return False
    return True


def run_ompl_rrt(starts, goals, dynamics, mde, feasible, sampler, domain, config, seed,
                 seconds_per_task):
    """OMPL's own control RRT (``ompl.control.RRT``, the PyPI wheel) over the same models,
    feasibility, MDE threshold and random accepts, as a user would set it up from Python: the
    state space is the full state (S) plus two entries the propagator writes (the edge passed
    its checks; the MDE's predicted error, the next edge's previous error), bounded by the
    task's start +- 0.6 m per coordinate; a control is the grippers' displacement, uniform in
    +-max_displacement per coordinate and shortened to max_displacement per gripper (the
    planner's sampler draws the direction uniformly on the sphere); one propagation (one
    batch-1 dynamics call, the cheap feasibility stage, then a batch-1 MDE call, then the
    inverse kinematics) per extension, 1 step per control; goal bias = the planner's; goal =
    ``domain.goal_reached``. Each task runs ``seconds_per_task`` (or to its goal).
    (propagations, seconds inside solve, goals reached)."""
    from ompl import base as ob
    from ompl import control as oc
    from ompl import util as ou

    ou.setLogLevel(ou.LogLevel.LOG_WARN)
    S, A = domain.state_dim, domain.action_dim
    ref = np.asarray(domain.action_reference_indices, dtype=int)
    step = float(getattr(sampler, "max_displacement", 0.10))
    d_max = config.d_max  # resolved in main
    stages = getattr(feasible, "stages", None) or ((feasible,) if feasible else ())
    uses_previous = bool(getattr(mde, "uses_previous_error", False))
    props, seconds, reached = 0, 0.0, 0
    for g, goal in enumerate(goals):
        rng = np.random.default_rng((seed, g))
        space = ob.RealVectorStateSpace(S + 2)
        bounds = ob.RealVectorBounds(S + 2)
        for i in range(S):
            bounds.setLow(i, float(starts[g][i]) - 0.6)
            bounds.setHigh(i, float(starts[g][i]) + 0.6)
        bounds.setLow(S, 0.0), bounds.setHigh(S, 1.0)
        bounds.setLow(S + 1, 0.0), bounds.setHigh(S + 1, 10.0)
        space.setBounds(bounds)
        cspace = oc.RealVectorControlSpace(space, A)
        cbounds = ob.RealVectorBounds(A)
        cbounds.setLow(-step), cbounds.setHigh(step)
        cspace.setBounds(cbounds)
        setup = oc.SimpleSetup(cspace)
        si = setup.getSpaceInformation()
        count = [0]

        def propagate(start, control, duration, result):
            count[0] += 1
            s = np.fromiter((start[i] for i in range(S + 1 + 1)), float, S + 2)
            u = np.fromiter((control[i] for i in range(A)), float, A).reshape(-1, 3)
            norm = np.linalg.norm(u, axis=1, keepdims=True)
            u = np.where(norm > step, u * (step / np.maximum(norm, 1e-12)), u)
            state, action = s[None, :S], (s[ref] + u.reshape(-1))[None]
            nxt = dynamics.predict(state, action)
            ok = bool(np.all(np.isfinite(nxt)))
            err = 0.0
            if ok and stages:
                ok = bool(stages[0](state, action, nxt)[0])
            if ok and mde is not None:
                kw = {"previous_errors": s[S + 1:S + 2]} if uses_previous else {}
                err = float(np.asarray(mde.predict_error(state, action, nxt, **kw))[0])
                ok = err < d_max or (config.random_accepts
                                     and rng.random() < config.random_accept_prob)
            for stage in stages[1:]:
                ok = ok and bool(stage(state, action, nxt)[0])
            for i in range(S):
                result[i] = float(nxt[0, i])
            result[S] = 1.0 if ok else 0.0
            result[S + 1] = min(max(err, 0.0), 10.0)

        setup.setStatePropagator(propagate)
        setup.setStateValidityChecker(lambda state: state[S] > 0.5)

        class Goal(ob.GoalRegion):
            def __init__(self, si):
                super().__init__(si)
                self.setThreshold(float(domain.goal_tolerance))

            def distanceGoal(self, state):
                x = np.fromiter((state[i] for i in range(S)), float, S)
                return float(domain.goal_distance(x[None], goal)[0])

        start = si.allocState()
        for i in range(S):
            start[i] = float(starts[g][i])
        start[S], start[S + 1] = 1.0, 0.0
        setup.setStartState(start)
        setup.setGoal(Goal(si))
        planner = oc.RRT(si)
        planner.setGoalBias(config.goal_bias)
        setup.setPlanner(planner)
        si.setPropagationStepSize(1.0)
        si.setMinMaxControlDuration(1, 1)
        t0 = time.perf_counter()
        setup.solve(seconds_per_task)
        seconds += time.perf_counter() - t0
        props += count[0]
        reached += bool(setup.haveExactSolutionPath())
        del setup, planner, si, start, space, cspace, propagate, Goal
        gc.collect()  # OMPL's objects refer to Python callables: free them before exit
    return dict(props=props, grow=seconds, reached=reached)


def model_throughput(dynamics, start, sampler, batch, seconds=1.0):
    """Transitions/s of the bare dynamics model at ``batch`` (best of 3)."""
    states = np.repeat(start[None], batch, axis=0)
    actions, _ = sampler(start, batch, np.random.default_rng(0))
    dynamics.predict(states, actions)
    best = 0.0
    for _ in range(3):
        n, t0 = 0, time.perf_counter()
        while (elapsed := time.perf_counter() - t0) < seconds / 3:
            dynamics.predict(states, actions)
            n += batch
        best = max(best, n / elapsed)
    return best


def run(args) -> int:
    from focus_drake.threads import use_thread_policy

    threads = use_thread_policy(1)
    domain = get_domain("rope")
    try:
        pair_planner = apply_pair(args)
        dynamics, mde, label = load_models(args, domain)
        starts, goals, feasible, sampler, kwargs = load_problem(args, domain, mde)
    except BenchmarkError as err:
        print(f"planner_speed: cannot run: {err}", file=sys.stderr)
        return 2
    if args.analytic:
        middle = domain.rope_points(starts[0])[domain.num_points // 2]
        mde = SphereRegionMDE(center=middle + np.array([0.0, 0.0, 0.2]), radius=0.08)
    base = PlannerConfig(time_limit_s=args.plan_time_limit)
    overrides = dict(pair_planner)
    if args.candidates:
        overrides["num_candidates"] = args.candidates
    if args.extensions_per_round:
        overrides["extensions_per_round"] = args.extensions_per_round
    if "d_max" not in overrides:  # resolved once here: the dynamics checkpoint's, else the domain's
        from focus_drake.learning.thresholds import model_d_max

        overrides["d_max"] = model_d_max(dynamics, domain)
    from dataclasses import replace

    config = replace(base, **overrides)
    load_before = os.getloadavg()
    print(f"models: {label}; scenario {'free space (analytic)' if args.analytic else args.scenario}; "
          f"{len(goals)} tasks; K = {config.num_candidates}, E = {config.extensions_per_round}; "
          f"d_max {config.d_max}; time limit {config.time_limit_s} s; "
          f"torch threads {threads}; load average {load_before[0]:.2f} {load_before[1]:.2f} "
          f"{load_before[2]:.2f} (2 cores)")
    if args.analytic:
        print("NOTE: analytic rope model and sphere-region MDE, not the learned models")

    nomde = run_tasks(starts, goals, dynamics, None, feasible, sampler, domain, config,
                      args.seed, kwargs)
    print(f"batched, no MDE: reached {nomde['reached']}/{len(goals)}, {nomde['extensions']} "
          f"extensions, median plan {np.median(nomde['seconds']):.3f} s")
    timed = TimedMDE(mde) if mde is not None else None
    withmde = None
    if mde is not None:
        withmde = run_tasks(starts, goals, dynamics, timed, feasible, sampler, domain, config,
                            args.seed, kwargs)
        print(f"batched, with MDE: reached {withmde['reached']}/{len(goals)}, "
              f"{withmde['extensions']} extensions, {withmde['mde_edges']} MDE edges, plan "
              "seconds " + " ".join(f"{s:.2f}" for s in withmde["seconds"]))
    # The original's loop: one candidate, one extension per round, batch-1 model calls.
    ompl_cfg = replace(config, num_candidates=1, extensions_per_round=1, smoothing_tries=0,
                       max_extensions=args.ompl_extensions, time_limit_s=60.0)
    ompl = run_tasks(starts, goals, dynamics, mde, feasible, sampler, domain, ompl_cfg,
                     args.seed, kwargs)
    ompl_nomde = None
    if mde is not None:
        ompl_nomde = run_tasks(starts, goals, dynamics, None, feasible, sampler, domain,
                               ompl_cfg, args.seed, kwargs)
    ompl_rrt = None
    if args.ompl_seconds > 0 and not args.analytic and ompl_available():
        ompl_rrt = run_ompl_rrt(starts, goals, dynamics, mde, feasible, sampler, domain, config,
                                args.seed, args.ompl_seconds)
        print(f"OMPL control RRT{' with the MDE' if mde is not None else ''}: "
              f"{ompl_rrt['props']} propagations in {ompl_rrt['grow']:.1f} s, reached "
              f"{ompl_rrt['reached']}/{len(goals)} in {args.ompl_seconds:g} s per task")
    elif args.ompl_seconds > 0 and not args.analytic:
        print(f"planner_speed: OMPL is not installed (pip install '{OMPL_PIN}', the `bench` "
              "extra): ompl_rrt_propagations_per_s not measured", file=sys.stderr)
    bf16 = None
    from focus_drake.learning.precision import native_bf16

    measure_bf16 = (args.bf16 == "on" or (args.bf16 == "auto" and native_bf16())) \
        and hasattr(dynamics, "inference_precision")
    if measure_bf16:
        dynamics.inference_precision = "bf16"
        if mde is not None:
            mde.inference_precision = "bf16"
        bf16 = {"native": native_bf16()}
        bf16["nomde"] = run_tasks(starts, goals, dynamics, None, feasible, sampler, domain,
                                  config, args.seed, kwargs)
        if mde is not None:
            timed_bf16 = TimedMDE(mde)
            bf16["withmde"] = run_tasks(starts, goals, dynamics, timed_bf16, feasible, sampler,
                                        domain, config, args.seed, kwargs)
            bf16["mde_seconds"] = timed_bf16.seconds
        dynamics.inference_precision = "fp32"
        if mde is not None:
            mde.inference_precision = "fp32"
        print(f"bf16 inference ({'native' if bf16['native'] else 'EMULATED: this CPU has no native bf16'}): "
              f"no MDE reached {bf16['nomde']['reached']}/{len(goals)}"
              + (f", with the MDE {bf16['withmde']['reached']}/{len(goals)}" if mde is not None else ""))
    elif args.bf16 == "auto":
        print("planner_speed: this CPU has no native bf16 (avx512_bf16 / amx_bf16): the _bf16 "
              "figures are not measured (--bf16 on measures them emulated)", file=sys.stderr)
    batch = config.num_candidates * config.extensions_per_round
    bare_1 = model_throughput(dynamics, starts[0], sampler, 1)
    bare_b = model_throughput(dynamics, starts[0], sampler, batch)
    load_after = os.getloadavg()
    if min(nomde["grow"], ompl["grow"]) <= 0 or (withmde is not None and timed.seconds <= 0):
        print("planner_speed: nothing was measured", file=sys.stderr)
        return 3
    batched_rate = nomde["props"] / nomde["grow"]
    ompl_rate = ompl["props"] / ompl["grow"]
    print(f"dynamics model alone, one thread: {bare_1:.0f}/s at batch 1, {bare_b:.0f}/s at "
          f"batch {batch} (E x K)")
    print(f"OMPL-style loop: {ompl['extensions']} extensions"
          f"{' with the MDE' if mde is not None else ''}; load average at the end "
          f"{load_after[0]:.2f}")
    print(f"batched_propagations_per_s {batched_rate:.1f}")
    if withmde is not None:
        with_rate = withmde["props"] / withmde["grow"]
        ompl_nomde_rate = ompl_nomde["props"] / ompl_nomde["grow"]
        print(f"with_mde_propagations_per_s {with_rate:.1f}")
        print(f"ompl_style_batch1_propagations_per_s {ompl_rate:.1f}")
        print(f"ompl_style_batch1_no_mde_propagations_per_s {ompl_nomde_rate:.1f}")
        print(f"with_mde_vs_ompl_style_ratio {with_rate / ompl_rate:.2f}")
        print(f"no_mde_vs_ompl_style_ratio {batched_rate / ompl_nomde_rate:.2f}")
        print(f"mde_edges_per_s {withmde['mde_edges'] / timed.seconds:.1f}")
        print(f"median_plan_seconds {float(np.median(withmde['seconds'])):.3f}")
        print(f"reached_goals_with_mde {withmde['reached']}/{len(goals)}")
    else:
        print(f"ompl_style_batch1_no_mde_propagations_per_s {ompl_rate:.1f}")
        print(f"no_mde_vs_ompl_style_ratio {batched_rate / ompl_rate:.2f}")
        print(f"median_plan_seconds_no_mde {float(np.median(nomde['seconds'])):.3f}")
        print("planner_speed: no MDE (--mde PATH): with_mde_propagations_per_s, mde_edges_per_s "
              "and median_plan_seconds not measured", file=sys.stderr)
    if ompl_rrt is not None and ompl_rrt["grow"] > 0:
        ompl_rrt_rate = ompl_rrt["props"] / ompl_rrt["grow"]
        print(f"ompl_rrt_propagations_per_s {ompl_rrt_rate:.1f}")
        if withmde is not None:
            print(f"with_mde_vs_ompl_rrt_ratio {with_rate / ompl_rrt_rate:.2f}")
        else:
            print(f"no_mde_vs_ompl_rrt_ratio {batched_rate / ompl_rrt_rate:.2f}")
    if bf16 is not None:
        suffix = "_bf16" if bf16["native"] else "_bf16_emulated"
        rate16 = bf16["nomde"]["props"] / bf16["nomde"]["grow"]
        print(f"batched_propagations_per_s{suffix} {rate16:.1f}")
        print(f"bf16_vs_fp32_no_mde_ratio{suffix[5:]} {rate16 / batched_rate:.3f}")
        if "withmde" in bf16:
            w16 = bf16["withmde"]
            with16 = w16["props"] / w16["grow"]
            print(f"with_mde_propagations_per_s{suffix} {with16:.1f}")
            print(f"bf16_vs_fp32_with_mde_ratio{suffix[5:]} {with16 / with_rate:.3f}")
            print(f"mde_edges_per_s{suffix} {w16['mde_edges'] / bf16['mde_seconds']:.1f}")
            print(f"median_plan_seconds{suffix} {float(np.median(w16['seconds'])):.3f}")
            print(f"reached_goals_with_mde{suffix} {w16['reached']}/{len(goals)}")
            if ompl_rrt is not None and ompl_rrt["grow"] > 0:
                print(f"with_mde_vs_ompl_rrt_ratio{suffix} {with16 / ompl_rrt_rate:.2f}")
    print(f"extensions_per_round {config.extensions_per_round}")
    return 0


def main(argv=None) -> int:
    return run(parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
