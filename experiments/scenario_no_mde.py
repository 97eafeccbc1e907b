"""Success of AllDataNoMDE at iteration 0 in a scenario: the shipped source model planning
without an MDE, executed in the real target station.

At iteration 0 AllDataNoMDE has not fine-tuned yet, so its model is the pre-trained one and it
plans with no MDE: this is that method's first evaluation. Each episode is an online-loop
evaluation episode (``focus_drake.runs.online.episode.run_episode`` with ``evaluation=True``:
no random accepts, replan when the observed state leaves the plan by ``replan_error``) with the
OnlineConfig defaults of this checkout (attempts, actions per plan, planner budget) and the
random stream ``[seed, 7919, 0, e]`` of ``focus-drake evaluate``. Episode e runs task
``e mod #tasks``; ``--episodes-per-task k`` gives k episodes of every task.

    .venv/bin/python experiments/scenario_no_mde.py --episodes-per-task 2 --json out.json

Prints one line per episode, then ``name value`` lines (success overall and per task, contact
share of the executed transitions).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="target_rope_bay2", help="scenario with tasks (default target_rope_bay2)")
    p.add_argument("--model", default="source_rope", help="dynamics checkpoint or shipped name (default source_rope)")
    p.add_argument("--episodes-per-task", type=int, default=2, help="episodes of every task (default 2)")
    p.add_argument("--plan-time-limit", type=float, default=15.0,
                   help="planner time limit per plan, s (default 15, focus-drake evaluate's)")
    p.add_argument("--seed", type=int, default=0, help="run seed of the random streams (default 0)")
    p.add_argument("--json", default=None, help="also write the episodes' metrics here")
    args = p.parse_args(argv)
    if args.episodes_per_task < 1:
        raise SystemExit("--episodes-per-task: must be >= 1")

    import torch

    from focus_drake.data import atomic_write_json
    from focus_drake.rope.env import RopeEnvironment
    from focus_drake.rope.scenario import load_scenario
    from focus_drake.runs.online.episode import Models
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.episode import eval_episode, load_dynamics_checkpoint, planning_problem

    torch.set_num_threads(1)
    env = RopeEnvironment(load_scenario(args.scenario))
    cfg = OnlineConfig(scenario=args.scenario, method="all_data_no_mde", pretrained=args.model, seed=args.seed)
    models = Models(load_dynamics_checkpoint(args.model, env.domain), None)
    problem = planning_problem(env, max_steps=cfg.planner_max_steps)
    tasks = env.tasks()
    rows, t0 = [], time.perf_counter()
    for e in range(args.episodes_per_task * len(tasks)):
        _traj, m, _plans = eval_episode(env, models, tasks, problem, cfg, 0, e, args.plan_time_limit)
        m.pop("plan_records", None)
        rows.append(m)
        print(f"episode {e} {m['task']}: success {m['success']}, final distance {m['final_goal_distance']:.3f} m, "
              f"plans {m['plans']} ({m['plans_reaching_goal']} reaching the goal in the model), transitions "
              f"{m['transitions']} ({m['contact_transitions']} in contact), {m['episode_seconds']:.0f} s", flush=True)
    n = len(rows)
    wins = sum(r["success"] for r in rows)
    transitions = sum(r["transitions"] for r in rows)
    print(f"episodes {n}")
    print(f"success {wins}/{n}")
    for task in tasks:
        mine = [r for r in rows if r["task"] == task.name]
        print(f"success_{task.name} {sum(r['success'] for r in mine)}/{len(mine)}")
    print(f"contact_share {sum(r['contact_transitions'] for r in rows) / max(transitions, 1):.3f}")
    print(f"mean_final_distance {np.mean([r['final_goal_distance'] for r in rows]):.4f}")
    print(f"seconds {time.perf_counter() - t0:.0f}")
    if args.json:
        atomic_write_json(Path(args.json), {"scenario": args.scenario, "model": args.model, "seed": args.seed,
                                            "plan_time_limit_s": args.plan_time_limit,
                                            "episodes_per_task": args.episodes_per_task, "episodes": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
