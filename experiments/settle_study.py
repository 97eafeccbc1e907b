"""How to bring the rope to rest after a motion: settle damping and speed threshold against
settle time and distance to the true rest state (docs/physics.md, "Choosing the settle").

From ``--starts`` states at the end of a random motion (before any settling; random actions as
in data collection, each start following the previous one's settle), every variant settles with
the rule of ``RopeEnvironment.settle`` (at least ``settle_time``, then until the largest
rope-point speed stays below the threshold for ``settle_quiet_time``, at most
``settle_time_max``), and is compared with the reference rest state for the same gripper
positions (``markov_floor._reference_rest``: 15 s with the bends damped at 0.1, then 1 s with the
rope's own parameters). Variant ``0`` is plain settling with the rope's own damping.

    .venv/bin/python experiments/settle_study.py --scenario source_rope --starts 10 --seed 1

Prints one line per variant: damping, threshold, settle seconds (mean, p90), how many hit the
cap, and the L2 distance (3 N rope coordinates, N the scenario's rope points; m) to the reference rest (mean, p90, max).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")
sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="source_rope")
    p.add_argument("--starts", type=int, default=10)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--dampings", default="0,0.03,0.1,0.3,1.0",
                   help="settle_damping values (N m s/rad, 0 = the rope's own)")
    p.add_argument("--thresholds", default="0.003,0.001", help="settle_speed_threshold values (m/s)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    from markov_floor import _reference_rest, _restore

    from focus_drake.rope.env import RopeEnvironment
    from focus_drake.rope.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    env = RopeEnvironment(scenario)
    dampings = [float(x) for x in args.dampings.split(",")]
    # Settle damping below the rope's own would lower it (the scenario check refuses that).
    dampings = [d for d in dampings if d == 0 or d >= scenario.rope.joint_damping]
    thresholds = [float(x) for x in args.thresholds.split(",")]
    rng = np.random.default_rng(args.seed)
    env.reset()
    previous, starts = None, []
    while len(starts) < args.starts:
        for _ in range(scenario.random_actions.max_resamples):
            action, disp = env.sample_random_action(rng, previous)
            if env.check_action(action)[0]:
                break
            previous = None
        previous = disp
        g = env.gripper_positions
        move = max(np.linalg.norm(action[:3] - g[:3]), np.linalg.norm(action[3:] - g[3:])) / env._speed()
        env._action_port.FixValue(env.context, action)
        env._advance(move + 2 * scenario.plant_config.time_step, watch_contact=True)
        starts.append((env.context.Clone(), action))
        env.settle()
    results = {}
    for k, (clone, action) in enumerate(starts):
        _restore(env, clone)
        env._action_port.FixValue(env.context, action)
        reference = _reference_rest(env, 15.0)
        for damping in dampings:
            for threshold in thresholds:
                scenario.settle_damping, scenario.settle_speed_threshold = damping, threshold
                _restore(env, clone)
                env._action_port.FixValue(env.context, action)
                _, info = env.settle()
                distance = float(np.linalg.norm(env.observe()[:env.domain.rope_dim] - reference))
                results.setdefault((damping, threshold), []).append(
                    (info["settle_seconds"], bool(info["settle_capped"]), distance))
        print(f"start {k + 1}/{len(starts)} done", file=sys.stderr, flush=True)
    rows = []
    for (damping, threshold), v in results.items():
        t = np.array([x[0] for x in v])
        d = np.array([x[2] for x in v])
        rows.append({"settle_damping": damping, "settle_speed_threshold": threshold,
                     "settle_seconds_mean": float(t.mean()), "settle_seconds_p90": float(np.percentile(t, 90)),
                     "capped": int(sum(x[1] for x in v)), "rest_distance_mean": float(d.mean()),
                     "rest_distance_p90": float(np.percentile(d, 90)), "rest_distance_max": float(d.max())})
        r = rows[-1]
        print(f"damping {damping:<5} threshold {threshold:<6} settle_s mean {r['settle_seconds_mean']:.2f} "
              f"p90 {r['settle_seconds_p90']:.2f} capped {r['capped']}/{len(v)} | rest_distance mean "
              f"{r['rest_distance_mean']:.4f} p90 {r['rest_distance_p90']:.4f} max {r['rest_distance_max']:.4f}")
    if args.json:
        from focus_drake.data import atomic_write_json

        atomic_write_json(Path(args.json), {"scenario": scenario.name, "starts": args.starts,
                                            "seed": args.seed, "settle_time_max": scenario.settle_time_max,
                                            "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
