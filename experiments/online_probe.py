"""The iteration-0 probe of the online phase (issue 25, item 6): does the MDE let FOCUS and
AllData plan after their first fine-tune?

    .venv/bin/python experiments/online_probe.py [--scenario target_rope_bay2] [--seed 0]
        [--stage final] [--episodes 10] [--out DIR] [--json FILE]

One online iteration (``--episodes`` episodes planned with the pre-trained model and no MDE,
the same for both methods: iteration 0 has no MDE and episode k uses the random stream
[seed, k]) is run once with the real online loop (``focus_drake.runs.online.loop.OnlineRun``); its
episodes are then fine-tuned by each method with the run's own fine-tune
(``finetune_iteration``: dynamics, then the MDE on its labels). Of each method's models after
that first fine-tune it measures:

- ``labels_below_d_max``: the share of the MDE's training labels below d_max;
- ``accepted_share``: the share of the feasible candidate edges from the tasks' start states
  (``planner_num_candidates`` actions from each, drawn by the planning problem's own sampler,
  propagated by the fine-tuned model) whose predicted error is below d_max;
- ``tasks_with_accepted``: the tasks with at least one such edge (``k/n``);
- ``random_accept_nodes_per_plan``: tree nodes kept by a random accept, per plan from each
  task's start with the run's planner settings (the exploration that corrects an MDE that
  over-estimates);
- ``fine_tune_seconds``: the fine-tune's wall time (dynamics and MDE), one torch thread.

``--stage`` selects the online phase as it stood before issue 25 and after each of its items,
cumulatively (``before``, ``budget``, ``trajectory``, ``mde``, ``stop_rule``, ``final`` = the
new scenario, i.e. every default): the overrides are :data:`ITEMS` over the v2 study's phase (``V2_ONLINE_PHASE``), each a set of named
``OnlineConfig`` fields. The script ends with one ``name value`` line per figure
(``focus_accepted_share``, ``all_data_accepted_share``, ``focus_tasks_with_accepted``,
``all_data_tasks_with_accepted``, ``focus_labels_below_d_max``,
``all_data_labels_below_d_max``, ``fine_tune_seconds`` (FOCUS's), and the others).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")
os.environ.setdefault("OMP_NUM_THREADS", "1")

# The online phase before issue 25 (the v2 study's code) and after each of its items, in order;
# each stage adds its fields to the ones before. Fields not named keep OnlineConfig's defaults.
def _before() -> dict:
    from focus_drake.runs.online.config import V2_ONLINE_PHASE

    return {**V2_ONLINE_PHASE, "scenario": "target_rope_soft"}  # the v2 study's engine bay


ITEMS = {
    "budget": ("dynamics_repeat", "dynamics_epochs_per_iteration", "mde_epochs_per_iteration", "dynamics_epochs"),
    "trajectory": ("dynamics_training", "dynamics_trajectory_window"),
    "mde": ("mde_labels", "mde_crop_size", "mde_crop_resolution"),
    "stop_rule": ("planner_not_progressing", "planner_closest_node", "empty_plan", "planner_time_limit_s",
                  "episode_time_limit_s", "attempts_per_episode"),
    "final": ("scenario",),
}
STAGE_NAMES = ("before",) + tuple(ITEMS)


def stage_overrides(stage: str, scenario: str) -> dict:
    """The OnlineConfig fields of ``stage``: the v2 study's phase, less the fields of every item
    up to and including ``stage`` (those take their new defaults; ``final``'s scenario is
    ``scenario``)."""
    done = STAGE_NAMES[1:STAGE_NAMES.index(stage) + 1]
    reset = {f for item in done for f in ITEMS[item]}
    out = {k: v for k, v in _before().items() if k not in reset}
    if "scenario" in reset:
        out["scenario"] = scenario
    return out


def run_iteration_zero(folder: Path, cfg=None) -> None:
    """Iteration 0 of a new run of ``cfg`` in ``folder`` (None: resume the run there)."""
    from focus_drake.runs.online.loop import OnlineRun

    run = OnlineRun(folder, cfg) if cfg is not None else OnlineRun(folder, resume=True)
    run.run(progress=True)


def copy_episodes(src: Path, dst: Path, cfg) -> None:
    """A new run folder for ``cfg`` holding ``src``'s iteration-0 episodes (not its models):
    the run then only fine-tunes."""
    from focus_drake.runs.online.loop import OnlineRun

    OnlineRun(dst, cfg)  # writes config.json (and checks the settings)
    for sub in ("data", "episodes", "plans"):
        if (src / sub).is_dir():
            shutil.copytree(src / sub, dst / sub, dirs_exist_ok=True)


def candidate_edges(env, problem, models, d_max: float, num_candidates: int, seed: int) -> dict:
    """Of ``num_candidates`` sampled actions from each task's start: the feasible edges, and
    the share whose predicted error (previous error 0: an observed start) is below d_max."""
    import numpy as np

    rng = np.random.default_rng([seed, 4242])
    per_task = []
    for task in env.tasks():
        state = env.reset_to_task(task)
        actions, _steps = problem.sample_actions(state, num_candidates, rng)
        states = np.repeat(state[None], len(actions), axis=0)
        nxt = models.dynamics.predict(states, actions)
        ok = np.asarray(problem.feasible(states, actions, nxt), bool)
        if not ok.any():
            per_task.append((0, 0))
            continue
        err = models.mde.predict_error(states[ok], actions[ok], nxt[ok], np.zeros(int(ok.sum())))
        per_task.append((int(ok.sum()), int(np.sum(err < d_max))))
    feasible = sum(f for f, _ in per_task)
    accepted = sum(a for _, a in per_task)
    return {"feasible_edges": feasible, "accepted_edges": accepted,
            "accepted_share": accepted / feasible if feasible else float("nan"),
            "tasks_with_accepted": sum(a > 0 for _, a in per_task), "tasks": len(per_task)}


def random_accept_nodes(env, problem, models, cfg, seed: int) -> dict:
    """Plans from each task's start with the run's planner settings: random-accept nodes per
    plan, tree sizes, stop reasons and seconds."""
    import numpy as np

    from focus_drake.planning.rrt import plan
    from focus_drake.runs.online.config import planner_config

    pcfg = planner_config(cfg, False, None)
    rows = []
    for i, task in enumerate(env.tasks()):
        state = env.reset_to_task(task)
        p = plan(state, np.asarray(task.goal, float), models.dynamics, models.mde, problem.feasible,
                 problem.sample_actions, env.domain, pcfg, np.random.default_rng([seed, 977, i]),
                 projection=problem.projection, sample_target=problem.sample_target,
                 action_norm=problem.action_norm)
        rows.append({"random_accepts": int(p.stats.random_accepts), "tree_size": int(p.stats.tree_size),
                     "stop_reason": p.stats.stop_reason, "seconds": float(p.stats.planning_seconds),
                     "reached_goal": bool(p.reached_goal)})
    return {"random_accept_nodes_per_plan": float(np.mean([r["random_accepts"] for r in rows])),
            "tree_size_median": float(np.median([r["tree_size"] for r in rows])),
            "plan_seconds_mean": float(np.mean([r["seconds"] for r in rows])),
            "plans_reaching_goal": sum(r["reached_goal"] for r in rows), "plans": rows}


def probe_method(folder: Path, env, problem) -> dict:
    from focus_drake.runs.online.run_folder import frozen_models, iteration_record_path, run_config

    cfg = run_config(folder)  # gamma and d_max: the run's resolved floats
    record = json.loads(iteration_record_path(folder, 0).read_text())
    models = frozen_models(folder, cfg, 0, env.domain)
    d_max = cfg.d_max
    out = {"labels_below_d_max": record["mde"]["labels_below_d_max"], "d_max": d_max,
           "fine_tune_seconds": record["seconds"],
           "dynamics_steps": record.get("dynamics_budget", {}).get("steps"),
           "mde_calibration": record.get("mde_calibration")}
    out.update(candidate_edges(env, problem, models, d_max, cfg.planner_num_candidates, cfg.seed))
    out.update(random_accept_nodes(env, problem, models, cfg, cfg.seed))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="target_rope_bay2", help="the new scenario (stage final)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--stage", choices=STAGE_NAMES, default="final")
    parser.add_argument("--episodes", type=int, default=10, help="episodes of iteration 0 (default 10)")
    parser.add_argument("--pretrained", default="source_rope")
    parser.add_argument("--out", type=Path, default=None, help="keep the run folders here (a new folder)")
    parser.add_argument("--json", type=Path, default=None, help="write the figures as JSON")
    parser.add_argument("--episodes-from", type=Path, default=None,
                        help="the --out of an earlier probe whose iteration-0 episodes to reuse (a stage "
                             "that plans iteration 0 as that one did: before, budget, trajectory and mde "
                             "differ only in the fine-tune)")
    args = parser.parse_args(argv)

    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.episode import planning_problem
    from focus_drake.domains.registry import make_environment
    from focus_drake.threads import use_thread_policy

    use_thread_policy(1)
    if args.out is not None and args.out.exists():
        print(f"online_probe: --out {args.out} already exists; give a new folder", file=sys.stderr)
        return 2
    root = args.out or Path(tempfile.mkdtemp(prefix="online_probe_"))
    root.mkdir(parents=True, exist_ok=True)
    fields = stage_overrides(args.stage, args.scenario)
    base = dict(pretrained=args.pretrained, seed=args.seed, iterations=1, episodes_per_iteration=args.episodes,
                **fields)
    t0 = time.time()
    focus_cfg = OnlineConfig(method="focus", **base)
    print(f"stage {args.stage}: {json.dumps(fields)}", flush=True)
    if args.episodes_from is not None:
        copy_episodes(args.episodes_from / "focus", root / "focus", focus_cfg)
        run_iteration_zero(root / "focus")
    else:
        run_iteration_zero(root / "focus", focus_cfg)
    episodes_seconds = time.time() - t0
    copy_episodes(root / "focus", root / "all_data", OnlineConfig(method="all_data", **base))
    run_iteration_zero(root / "all_data")  # its episodes are there: the fine-tune alone
    env = make_environment(focus_cfg.scenario)
    problem = planning_problem(env, focus_cfg.planner_max_steps)
    results = {"stage": args.stage, "overrides": fields, "seed": args.seed, "scenario": focus_cfg.scenario,
               "episodes": args.episodes, "iteration_zero_seconds": episodes_seconds,
               "config": asdict(focus_cfg)}
    for method in ("focus", "all_data"):
        results[method] = probe_method(root / method, env, problem)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.json.with_suffix(".tmp")
        tmp.write_text(json.dumps(results, indent=2, default=str))
        tmp.replace(args.json)
    print(f"run folders: {root}")
    for method, prefix in (("focus", "focus"), ("all_data", "all_data")):
        r = results[method]
        print(f"{prefix}_accepted_share {r['accepted_share']:.4f}")
        print(f"{prefix}_tasks_with_accepted {r['tasks_with_accepted']}/{r['tasks']}")
        print(f"{prefix}_labels_below_d_max {r['labels_below_d_max']:.4f}")
        print(f"{prefix}_random_accept_nodes_per_plan {r['random_accept_nodes_per_plan']:.2f}")
        print(f"{prefix}_fine_tune_seconds {r['fine_tune_seconds']:.1f}")
    print(f"fine_tune_seconds {results['focus']['fine_tune_seconds']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
