"""Per-task clearance table of a rope scenario, from the simulator, not the learned model.

For every task of the scenario: the settled start rope's clearance to the scene, the goal
point's clearance, and one witness path (gripper waypoints from
``experiments/clearance_paths/<scenario>.yaml``) executed in the real Drake target station in
steps of at most the planner's displacement, with the rope's clearance measured by SceneGraph's
signed-distance queries every second plant step of the motion and of every settle
(:mod:`focus_drake.rope.clearance`). "can snag on" names the snag feature (collision geometry
``snag_*``) the rope passes closest to on that path: where a path that cut closer would touch
it. The check passes when every start is >= --start-clearance, every path >= --path-clearance
and every path ends at the goal.

    .venv/bin/python experiments/scenario_clearance.py                      # target_rope_bay2
    .venv/bin/python experiments/scenario_clearance.py --tasks front_slot --json out.json

Prints a Markdown table (docs/scenarios.md holds the committed one), then ``name value`` lines;
the exit code is 1 if any task fails the check.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np


os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")
REPO = Path(__file__).resolve().parent.parent
PATHS_DIR = REPO / "experiments" / "clearance_paths"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="target_rope_bay2", help="rope scenario with a robot (default target_rope_bay2)")
    p.add_argument("--paths", default=None, help="witness-path YAML (default experiments/clearance_paths/<scenario>.yaml)")
    p.add_argument("--tasks", default=None, help="comma-separated task names (default: all)")
    p.add_argument("--start-clearance", type=float, default=0.10, help="required start clearance, m (default 0.10)")
    p.add_argument("--path-clearance", type=float, default=0.05,
                   help="required path clearance, m (default 0.05: one 5 cm MDE voxel; the task asks 0.03)")
    p.add_argument("--json", default=None, help="also write the rows here")
    p.add_argument("--snags", type=int, default=1, choices=(0, 1),
                   help="also run the file's snag checks (contact paths; default 1)")
    args = p.parse_args(argv)

    from focus_drake.data import atomic_write_json
    from focus_drake.rope.clearance import SceneClearance, load_snag_checks, load_witness_paths, path_actions, run_path
    from focus_drake.rope.env import RopeEnvironment
    from focus_drake.rope.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    paths_file = args.paths or PATHS_DIR / f"{scenario.name}.yaml"
    try:
        paths = load_witness_paths(paths_file, scenario.name)
        snag_checks = load_snag_checks(paths_file, scenario.name) if args.snags else {}
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    env = RopeEnvironment(scenario)
    clearance = SceneClearance(env.station)
    wanted = None if args.tasks is None else set(args.tasks.split(","))
    tasks = [t for t in env.tasks() if wanted is None or t.name in wanted]
    missing = [t.name for t in tasks if t.name not in paths]
    if missing:
        raise SystemExit(f"no witness path for task(s) {', '.join(missing)}")
    rows, t0 = [], time.perf_counter()
    for task in tasks:
        t1 = time.perf_counter()
        goal_clearance = float(clearance.point_clearance(env.context, [task.goal])[0]) - clearance.rope_radius
        r = run_path(env, task, paths[task.name])
        snag, snag_distance = min(r.path_clearance.snags.items(), key=lambda kv: kv[1])
        ok = (r.start_clearance.distance >= args.start_clearance
              and r.path_clearance.distance >= args.path_clearance and r.reached and not r.refused)
        rows.append({
            "task": task.name, "start_clearance": r.start_clearance.distance,
            "start_nearest": r.start_clearance.geometry, "goal_clearance": goal_clearance,
            "path_clearance": r.path_clearance.distance, "path_nearest": r.path_clearance.geometry,
            "snag": snag, "snag_distance": snag_distance, "goal_distance": r.goal_distance,
            "reached": r.reached, "actions": r.actions, "refused": len(r.refused),
            "contact": r.contact, "ok": ok, "seconds": round(time.perf_counter() - t1, 1)})
        print(f"{task.name}: done in {rows[-1]['seconds']} s", file=sys.stderr, flush=True)

    print(f"\nScenario `{scenario.name}`: clearances in cm (surface to surface, Drake signed distance); "
          f"required: start >= {100 * args.start_clearance:.0f}, path >= {100 * args.path_clearance:.0f}.\n")
    print("| task | start clearance (nearest) | goal point clearance | min path clearance (nearest) "
          "| can snag on (closest approach) | actions | rope contact | final goal distance | ok |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['task']} | {100 * r['start_clearance']:.1f} ({r['start_nearest']}) | "
              f"{100 * r['goal_clearance']:.1f} | {100 * r['path_clearance']:.1f} ({r['path_nearest']}) | "
              f"{r['snag'][len('snag_'):]} ({100 * r['snag_distance']:.1f}) | {r['actions']} | "
              f"{'yes' if r['contact'] else 'no'} | {100 * r['goal_distance']:.1f} | {'yes' if r['ok'] else 'NO'} |")
    snag_rows = []
    for name, check in snag_checks.items():
        task = next(t for t in env.tasks() if t.name == check["task"])
        run_path(env, task, check["drop"])
        dropped = clearance.rope_clearance(env.context).snags[check["feature"]]
        before = env.observe()
        for a in path_actions(before[-6:], check["pull"], scenario.random_actions.max_displacement):
            env.step(a)
        after = env.observe()
        held = clearance.rope_clearance(env.context).snags[check["feature"]]
        middle = env.station.rope.num_points // 2
        grippers_moved = float(np.linalg.norm(after[-6:].reshape(2, 3).mean(0) - before[-6:].reshape(2, 3).mean(0)))
        middle_moved = float(np.linalg.norm(after[3 * middle:3 * middle + 3] - before[3 * middle:3 * middle + 3]))
        goal = np.asarray(task.goal)
        points = after[list(env.domain.goal_indices)].reshape(-1, 3)
        snag_rows.append({"check": name, "task": task.name, "feature": check["feature"],
                          "clearance_after_drop": float(dropped), "clearance_after_pull": float(held),
                          "grippers_moved": grippers_moved, "middle_moved": middle_moved,
                          "goal_distance": float(np.linalg.norm(points - goal, axis=1).min()),
                          "snagged": bool(held < 0.01 and middle_moved < 0.5 * grippers_moved)})
    if snag_rows:
        print("\nSnag checks (a contact path): the rope dropped onto the feature, then the grippers pulled on.\n")
        print("| check | task | feature | clearance after drop | after pull | grippers moved | rope middle moved "
              "| goal distance after | snagged |")
        print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for r in snag_rows:
            print(f"| {r['check']} | {r['task']} | {r['feature']} | {100 * r['clearance_after_drop']:.1f} | "
                  f"{100 * r['clearance_after_pull']:.1f} | {100 * r['grippers_moved']:.1f} | "
                  f"{100 * r['middle_moved']:.1f} | {100 * r['goal_distance']:.1f} | {'yes' if r['snagged'] else 'no'} |")
    print()
    print(f"tasks {len(rows)}")
    print(f"tasks_ok {sum(r['ok'] for r in rows)}/{len(rows)}")
    print(f"min_start_clearance {min(r['start_clearance'] for r in rows):.4f}")
    print(f"min_path_clearance {min(r['path_clearance'] for r in rows):.4f}")
    if snag_rows:
        print(f"snag_checks_snagged {sum(r['snagged'] for r in snag_rows)}/{len(snag_rows)}")
    print(f"seconds {time.perf_counter() - t0:.0f}")
    if args.json:
        atomic_write_json(Path(args.json), {"scenario": scenario.name, "start_clearance_required": args.start_clearance,
                                            "path_clearance_required": args.path_clearance, "rows": rows,
                                            "snag_checks": snag_rows})
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
