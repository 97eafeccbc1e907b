"""Planner speed: the batched RRT against a batch-1 planning loop over the same models.

    .venv/bin/python benchmarks/planner_speed.py [--model PATH] [--mde PATH] [--scenario FILE]
    .venv/bin/python benchmarks/planner_speed.py --analytic

Measured in one run, over the same models and goals:
  * batched: the planner as shipped, K candidates per extension in one dynamics call and one
    MDE call;
  * batch-1 (the headline baseline): the same planner and goals with one candidate per
    extension, so that every dynamics and MDE call is for one transition, as in the
    original's OMPL loop; a smaller extension budget keeps it short;
  * for information, a stricter variant: the batched planner's K candidates per extension,
    each sent to the models on its own (isolates the worth of batching the model calls from
    the planner's per-extension work).
Figures (last lines): ``batched_propagations_per_s`` and ``batch1_propagations_per_s``
(transitions predicted per second of tree growth), their ratio, ``mde_edges_per_s`` (edges
scored per second spent inside the MDE's batched calls while planning), and
``median_plan_seconds`` (wall time of a whole ``plan`` call, smoothing included, median over
the goals).

Without ``--analytic`` it needs the pre-trained models and exits non-zero if it cannot find or
load them. ``--analytic`` benchmarks with the analytic rope model and a sphere-region MDE, and
says so: those figures measure the planner with a cheap stand-in, not the learned models.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from focus_drake.domains.base import get_domain
from focus_drake.planning.analytic import AnalyticRopeDynamics, SphereRegionMDE, rope_start_state
from focus_drake.planning.feasibility import make_rope_feasibility
from focus_drake.planning.rrt import PlannerConfig, plan
from focus_drake.planning.sampling import make_displacement_sampler, per_point_max_norm

REPO = Path(__file__).resolve().parent.parent
# Where `focus-drake pretrain --out` is documented to leave the source model.
DEFAULT_MODEL = REPO / "runs" / "source_model.pt"
WORKSPACE_LOWER = np.array([-0.8, -0.8, 0.3])
WORKSPACE_UPPER = np.array([0.8, 0.8, 1.4])
MAX_GRIPPER_DISTANCE = 0.78


class BenchmarkError(RuntimeError):
    pass


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, default=None,
                        help=f"dynamics checkpoint (default {DEFAULT_MODEL})")
    parser.add_argument("--mde", type=Path, default=None, help="MDE checkpoint (optional)")
    parser.add_argument("--scenario", type=Path, default=None,
                        help="scenario with tasks (default for learned models: target_rope, "
                        "the engine bay)")
    parser.add_argument("--analytic", action="store_true",
                        help="benchmark with the analytic rope model instead of trained models")
    parser.add_argument("--untrained", action="store_true",
                        help="the learned models' default architectures with untrained weights: "
                        "speed figures only (their plans mean nothing)")
    parser.add_argument("--goals", type=int, default=8, help="number of goals (default 8)")
    parser.add_argument("--candidates", type=int, default=64, help="K per extension")
    parser.add_argument("--batch1-extensions", type=int, default=30,
                        help="extension budget per goal of the batch-1 loop")
    # K = 64 transitions per call is too little work to split across threads; on this shared
    # 2-core machine two threads made the untrained models 30x slower than one (load ~9).
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads for the learned models (default 1; 0: torch's)")
    parser.add_argument("--plan-time-limit", type=float, default=10.0,
                        help="planner time limit per goal (s, default 10)")
    parser.add_argument("--seed", type=int, default=0)
    return parser.parse_args(argv)


# -- the part the lead finishes once the checkpoints and the scenario are settled ----------
def load_models(args, domain):
    """(dynamics, mde or None, label). dynamics.predict(states, actions) and
    mde.predict_error(states, actions, next_states), batched numpy in and out."""
    if args.analytic:
        return AnalyticRopeDynamics(), None, "analytic"
    if args.untrained:
        from focus_drake.learning.dynamics import DynamicsModel
        from focus_drake.learning.mde import ModelDeviationEstimator

        return DynamicsModel(domain), ModelDeviationEstimator(domain), "untrained"
    model_path = args.model or DEFAULT_MODEL
    if not model_path.exists():
        raise BenchmarkError(
            f"no pre-trained dynamics model at {model_path} (train one with `focus-drake "
            "pretrain`, pass --model PATH, or run with --analytic / --untrained)")
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.learning.mde import ModelDeviationEstimator

    try:
        dynamics = load_dynamics(model_path, domain)
        mde = ModelDeviationEstimator.load(args.mde, domain) if args.mde else None
    except (OSError, ValueError) as err:
        raise BenchmarkError(str(err)) from err
    return dynamics, mde, f"trained ({model_path.name}{', ' + args.mde.name if args.mde else ''})"


def load_problem(args, dynamics, domain, mde=None):
    """(starts (G, S), goals (G, 3), feasible, sampler, kwargs for plan()).

    With ``--scenario`` (default for learned models: the engine bay, diagrams/target_rope.yaml)
    the starts are the settled rope states of the scenario's tasks, the goals their goal
    points, and feasibility (workspace, stretch, obstacles, robot reachability) the scene's
    own; a voxel MDE gets the scene's occupancy grid. Otherwise a built-in free-space problem.
    """
    if args.scenario is not None:
        import os

        os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")
        from focus_drake.collect import make_environment

        try:
            env = make_environment(str(args.scenario))
        except Exception as err:  # noqa: BLE001 - any scenario problem stops the benchmark
            raise BenchmarkError(f"cannot build {args.scenario}: {err}") from err
        tasks = env.tasks()[: args.goals]
        if not tasks:
            raise BenchmarkError(f"{args.scenario} lists no tasks")
        starts = np.array([env.reset_to_task(t) for t in tasks])
        goals = np.array([t.goal for t in tasks], dtype=float)
        problem = env.planning_problem()
        if mde is not None and hasattr(mde, "set_scene"):
            mde.set_scene(env.scene_voxels())
        kwargs = dict(projection=problem.projection, sample_target=problem.sample_target,
                      action_norm=problem.action_norm)
        return starts, goals, problem.feasible, problem.sample_actions, kwargs
    # The built-in problem: a rope hanging between two grippers in free space, goals around its
    # middle.
    start = rope_start_state(AnalyticRopeDynamics())
    middle = start[:75].reshape(25, 3)[12]
    rng = np.random.default_rng(args.seed)
    directions = rng.standard_normal((args.goals, 3))
    directions[:, 2] = np.abs(directions[:, 2])  # goals level with or above the hanging middle
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    goals = middle + directions * rng.uniform(0.2, 0.4, size=(args.goals, 1))
    feasible = make_rope_feasibility(WORKSPACE_LOWER, WORKSPACE_UPPER, MAX_GRIPPER_DISTANCE)
    starts = np.repeat(start[None], len(goals), axis=0)
    sampler = make_displacement_sampler(domain, max_displacement=0.10)
    return starts, goals, feasible, sampler, dict(action_norm=per_point_max_norm)


class TimedDynamics:
    def __init__(self, inner, batch1=False):
        self.inner, self.batch1, self.seconds = inner, batch1, 0.0

    def predict(self, states, actions):
        t0 = time.perf_counter()
        if self.batch1:
            out = np.concatenate([self.inner.predict(states[i:i + 1], actions[i:i + 1])
                                  for i in range(len(states))], axis=0)
        else:
            out = self.inner.predict(states, actions)
        self.seconds += time.perf_counter() - t0
        return out


class TimedMDE:
    def __init__(self, inner, batch1=False):
        self.inner, self.batch1, self.seconds = inner, batch1, 0.0

    def predict_error(self, states, actions, next_states):
        t0 = time.perf_counter()
        if self.batch1:
            out = np.concatenate([
                np.asarray(self.inner.predict_error(states[i:i + 1], actions[i:i + 1],
                                                    next_states[i:i + 1])).reshape(1)
                for i in range(len(states))])
        else:
            out = np.asarray(self.inner.predict_error(states, actions, next_states))
        self.seconds += time.perf_counter() - t0
        return out


def run(args) -> int:
    domain = get_domain("rope")
    if args.threads and not args.analytic:
        import torch

        torch.set_num_threads(args.threads)
    try:
        dynamics, mde, label = load_models(args, domain)
        if args.scenario is None and label.startswith("trained"):
            args.scenario = Path("target_rope")  # learned models: the engine-bay goals
        starts, goals, feasible, sampler, plan_kwargs = load_problem(args, dynamics, domain, mde)
        start = starts[0]
    except BenchmarkError as err:
        print(f"planner_speed: cannot run: {err}", file=sys.stderr)
        return 2
    if mde is None and label == "analytic":
        # A stand-in MDE with an untrusted ball beside the start, so the constraint does work.
        middle = start[:75].reshape(25, 3)[12]
        mde = SphereRegionMDE(center=middle + np.array([0.0, 0.0, 0.2]), radius=0.08)
    # An untrained model never reaches a goal: cap its budget, it is timed, not judged.
    config = PlannerConfig(num_candidates=args.candidates, time_limit_s=args.plan_time_limit,
                           max_extensions=20 if label == "untrained" else 1600)
    batch1_extensions = min(args.batch1_extensions, 4) if label == "untrained" else \
        args.batch1_extensions
    if label == "untrained":
        goals = goals[:3]
    print(f"models: {label}; {len(goals)} goals; K = {args.candidates}; "
          f"torch threads {_torch_threads()}")
    if label == "analytic":
        print("NOTE: analytic rope model and sphere-region MDE, not the learned models: these "
              "figures measure the planner with a cheap stand-in model")
    if label == "untrained":
        print("NOTE: default learned architectures with untrained weights: speed figures only; "
              "no median_plan_seconds (an untrained model's plans are meaningless)")

    batched_dyn = TimedDynamics(dynamics)
    batched_mde = TimedMDE(mde) if mde is not None else None
    props, grow_seconds, plan_seconds, mde_edges, reached = 0, 0.0, [], 0, 0
    for g, goal in enumerate(goals):
        t0 = time.perf_counter()
        result = plan(starts[g], goal, batched_dyn, batched_mde, feasible, sampler, domain, config,
                      np.random.default_rng((args.seed, g)), **plan_kwargs)
        plan_seconds.append(time.perf_counter() - t0)
        props += result.stats.propagations
        grow_seconds += result.stats.planning_seconds
        mde_edges += result.stats.mde_edges
        reached += result.reached_goal
        print(f"goal {g}: reached {result.reached_goal} distance {result.goal_distance:.3f} m, "
              f"{result.stats.extensions} extensions, {result.num_actions} actions, "
              f"{plan_seconds[-1]:.2f} s ({result.stats.stop_reason})")

    # Batch-1 loop as the original ran it: one candidate per extension, so every model call
    # (and every MDE call) is for one transition and the planner's per-extension work is paid
    # per transition.
    k1_dyn = TimedDynamics(dynamics)
    k1_mde = TimedMDE(mde) if mde is not None else None
    k1_config = PlannerConfig(num_candidates=1, smoothing_tries=0, time_limit_s=30.0,
                              max_extensions=batch1_extensions * args.candidates // 8)
    k1_props, k1_seconds = _grow_only(starts, goals, k1_dyn, k1_mde, feasible, sampler, domain,
                                      k1_config, args.seed, plan_kwargs)
    # Stricter variant: the batched planner's K candidates, each sent to the model on its own;
    # it isolates what batching the model calls alone is worth.
    b1_dyn = TimedDynamics(dynamics, batch1=True)
    b1_mde = TimedMDE(mde, batch1=True) if mde is not None else None
    b1_config = PlannerConfig(num_candidates=args.candidates, smoothing_tries=0,
                              max_extensions=batch1_extensions, time_limit_s=30.0)
    b1_props, b1_seconds = _grow_only(starts, goals, b1_dyn, b1_mde, feasible, sampler, domain,
                                      b1_config, args.seed, plan_kwargs)

    if mde is None:
        print("planner_speed: no MDE given (--mde PATH): mde_edges_per_s not measured",
              file=sys.stderr)
    if min(grow_seconds, k1_seconds, b1_seconds) <= 0 or (
            mde is not None and batched_mde.seconds <= 0):
        print("planner_speed: nothing was measured", file=sys.stderr)
        return 3
    batched_rate = props / grow_seconds
    k1_rate = k1_props / k1_seconds
    b1_rate = b1_props / b1_seconds
    print(f"reached {reached}/{len(goals)} goals")
    print(f"model-only throughput: batched {props / batched_dyn.seconds:.0f}/s, "
          f"batch-1 {b1_props / b1_dyn.seconds:.0f}/s")
    print(f"same planner with K = {args.candidates} candidates sent one by one: "
          f"{b1_rate:.1f} propagations/s (batched is {batched_rate / b1_rate:.2f}x)")
    print("batch-1 loop below: one candidate per extension, one transition per model call")
    print(f"batched_propagations_per_s {batched_rate:.1f}")
    print(f"batch1_propagations_per_s {k1_rate:.1f}")
    print(f"batched_vs_batch1_ratio {batched_rate / k1_rate:.2f}")
    if mde is not None and mde_edges > 0:
        print(f"mde_edges_per_s {mde_edges / batched_mde.seconds:.1f}")
    if label != "untrained":
        print(f"median_plan_seconds {float(np.median(plan_seconds)):.3f}")
    return 0


def _grow_only(starts, goals, dynamics, mde, feasible, sampler, domain, config, seed, plan_kwargs):
    """(propagations, seconds of tree growth) over all goals."""
    props, seconds = 0, 0.0
    for g, goal in enumerate(goals):
        result = plan(starts[g], goal, dynamics, mde, feasible, sampler, domain, config,
                      np.random.default_rng((seed, g)), **plan_kwargs)
        props += result.stats.propagations
        seconds += result.stats.planning_seconds
    return props, seconds


def _torch_threads():
    if "torch" not in sys.modules:
        return "n/a"
    return sys.modules["torch"].get_num_threads()


def main(argv=None) -> int:
    return run(parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
