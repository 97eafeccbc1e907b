"""Plan times, tree sizes, goals reached and random accepts under the planner's stop rules.

    .venv/bin/python benchmarks/planner_stop_rule.py [--tasks N] [--scenario target_rope]
        --run LABEL:mde=focus_it7,rule=in_a_row,time_limit=5 [--run ...]

    keys of a --run: mde (none|reject_all|focus_it7|phi_const_it7|PATH), rule
    (first_extensions|in_a_row), closest_node (tree|with_root), time_limit (s),
    max_extensions, candidates (K), random_candidates (of an extension toward a random
    target), extensions_per_round (E), max_steps

Plans every task of the scenario (default ``target_rope``: its starts and goals) once from its
start with the shipped ``source_rope`` dynamics (``--model``), the scenario's feasibility (the
robot's inverse kinematics included) and one torch thread, under one planner setting, and
prints ``name value`` lines prefixed by the run's LABEL (the scene is built once for all runs):

  * ``median_plan_seconds`` / ``max_plan_seconds``: wall time of a whole ``plan`` call;
  * ``median_tree_size``, ``goals_reached`` (``k/n``), ``median_extensions``;
  * ``random_accepts_per_plan``: tree nodes whose edge the MDE rejected but a random accept let
    in (mean over the tasks);
  * ``stop_reasons``: how many plans ended by each reason.

``mde``: ``none`` (AllDataNoMDE), ``reject_all`` (an MDE that predicts an infinite error for
every edge, so only random accepts grow the tree: the count the issue compares with the
original's), a model pair's MDE of ``models/benchmark/`` (``focus_it7``: one that rejects almost
every candidate; ``phi_const_it7``: one that lets plans through; both trained in the issue-13
study on ``target_rope_soft``, whose geometry ``target_rope`` shares), or an MDE checkpoint.
Everything else is the planner's default (the online run's settings), d_max the dynamics
checkpoint's calibrated one.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


class RejectAll:
    """An MDE that trusts no edge (predicted error +inf): only random accepts add nodes."""

    def predict_error(self, states, actions, next_states):
        return np.full(len(states), np.inf)


def load_mde(name, domain, env):
    if name == "none":
        return None
    if name == "reject_all":
        return RejectAll()
    from focus_drake.learning.mde.estimator import ModelDeviationEstimator
    from focus_drake.paths import models_dir

    path = Path(models_dir()) / "benchmark" / f"{name}_mde.pt"
    path = path if path.exists() else Path(name)
    if not path.exists():
        raise SystemExit(f"planner_stop_rule: --mde {name}: no such MDE checkpoint ({path})")
    mde = ModelDeviationEstimator.load(path, domain)
    mde.set_scene(env.scene_voxels())
    return mde


SPEC_KEYS = {"mde": str, "rule": str, "closest_node": str, "time_limit": float, "max_extensions": int,
             "candidates": int, "random_candidates": int, "extensions_per_round": int, "max_steps": int}


def parse_spec(text: str) -> tuple[str, dict]:
    """``LABEL:key=value,key=value`` (keys: SPEC_KEYS) -> (label, settings)."""
    label, _, rest = text.partition(":")
    settings = {}
    for item in filter(None, rest.split(",")):
        key, _, value = item.partition("=")
        if key not in SPEC_KEYS:
            raise SystemExit(f"planner_stop_rule: --run {text}: unknown key '{key}'; known: "
                             f"{', '.join(SPEC_KEYS)}")
        settings[key] = SPEC_KEYS[key](value)
    return label, settings


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="source_rope")
    parser.add_argument("--scenario", default="target_rope")
    parser.add_argument("--tasks", type=int, default=12)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--run", action="append", default=None, metavar="LABEL:key=value,...",
                        help="one planner setting to measure (repeatable); keys: "
                             + ", ".join(SPEC_KEYS) + " (default: plan:mde=none)")
    args = parser.parse_args(argv)
    specs = [parse_spec(t) for t in (args.run or ["plan:mde=none"])]

    os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")
    from focus_drake.domains.registry import make_environment
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.paths import resolve_model_path
    from focus_drake.threads import use_thread_policy

    use_thread_policy(1)
    env = make_environment(args.scenario)
    dynamics = load_dynamics(resolve_model_path(args.model), env.domain)
    for label, settings in specs:
        measure(env, dynamics, label, settings, args)
    return 0


def measure(env, dynamics, label, settings, args) -> None:
    from focus_drake.planning.rrt import PlannerConfig, plan

    domain = env.domain
    mde_name = settings.get("mde", "none")
    mde = load_mde(mde_name, domain, env)
    problem = env.planning_problem(max_steps=settings.get("max_steps", 1))
    tasks = env.tasks()[: args.tasks]
    names = {"rule": "not_progressing", "time_limit": "time_limit_s", "closest_node": "closest_node",
             "max_extensions": "max_extensions", "candidates": "num_candidates",
             "random_candidates": "random_target_candidates",
             "extensions_per_round": "extensions_per_round"}
    config = replace(PlannerConfig(), **{names[k]: v for k, v in settings.items() if k in names})
    if mde is not None:  # the dynamics checkpoint's calibrated d_max (else the domain's), resolved here
        from focus_drake.learning.thresholds import model_d_max

        config = replace(config, d_max=model_d_max(dynamics, domain))
    load = os.getloadavg()
    print(f"# {label}: {args.scenario}, {len(tasks)} tasks, model {args.model}, MDE {mde_name}, "
          f"max_steps {settings.get('max_steps', 1)}, {config}; load average {load[0]:.2f} "
          f"{load[1]:.2f} {load[2]:.2f}", flush=True)
    seconds, sizes, reached, accepts, extensions, reasons = [], [], 0, [], [], {}
    for k, task in enumerate(tasks):
        start = env.reset_to_task(task)
        t0 = time.perf_counter()
        p = plan(start, np.asarray(task.goal, float), dynamics, mde, problem.feasible, problem.sample_actions,
                 domain, config, np.random.default_rng((args.seed, k)), projection=problem.projection,
                 sample_target=problem.sample_target, action_norm=problem.action_norm)
        seconds.append(time.perf_counter() - t0)
        sizes.append(p.stats.tree_size)
        reached += int(p.reached_goal)
        accepts.append(p.stats.random_accepts)
        extensions.append(p.stats.extensions)
        reasons[p.stats.stop_reason] = reasons.get(p.stats.stop_reason, 0) + 1
        print(f"# task {k}: {seconds[-1]:.2f} s, tree {p.stats.tree_size}, {p.stats.extensions} extensions, "
              f"{p.stats.random_accepts} random accepts, {p.stats.stop_reason}, reached {p.reached_goal}, "
              f"plan length {p.num_actions}", flush=True)
    load = os.getloadavg()
    print(f"{label}_median_plan_seconds {np.median(seconds):.3f}")
    print(f"{label}_max_plan_seconds {np.max(seconds):.3f}")
    print(f"{label}_median_tree_size {np.median(sizes):.0f}")
    print(f"{label}_median_extensions {np.median(extensions):.0f}")
    print(f"{label}_goals_reached {reached}/{len(tasks)}")
    print(f"{label}_random_accepts_per_plan {np.mean(accepts):.2f}")
    print(f"{label}_stop_reasons " + ",".join(f"{k}:{v}" for k, v in sorted(reasons.items())))
    print(f"{label}_load_average_end {load[0]:.2f}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
