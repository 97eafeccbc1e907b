"""What a longer plant time step does to a target-scene transition, against the chaos floor
(docs/speed.md, "What was weighed and not done").

Three environments of the scenario: ``base`` (its own time step), ``candidate`` (``--time-step``)
and ``floor`` (the base time step, one velocity of the plant perturbed by ``--perturbation``
rad/s or m/s before each action). Before every action the candidate and the floor get the base
environment's whole plant state and controller state, then all three execute the action, so
each difference is one transition's, not an accumulated drift. The actions: ``--descend``
moves of both tools by (+0.03, 0, -0.08) m, which lower the rope into the engine bay, then
random actions (as in data collection, seed ``--seed``) until ``--actions`` in all.

    .venv/bin/python experiments/time_step_effect.py [--scenario target_rope_bay2]
        [--time-step 0.02] [--actions 25] [--descend 5] [--seed 1]

Prints one line per transition, then ``name value`` lines, L2 over the state's coordinates in
mm: ``{contact,free}_transitions``, ``{contact,free}_candidate_l2_{median,max}_mm``,
``{contact,free}_floor_l2_{median,max}_mm``, and ``wall_ratio`` (base over candidate wall
seconds for the same transitions).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")
os.environ.setdefault("OMP_NUM_THREADS", "1")


def copy_state(src, dst, perturbation=0.0):
    """The plant state, the controller's supervisor state and the action of ``src`` into
    ``dst`` (each keeps its own clock: its periodic events stay on its own grid)."""
    sp, dp = src.station.plant, dst.station.plant
    x = sp.GetPositionsAndVelocities(sp.GetMyContextFromRoot(src.context)).copy()
    x[-1] += perturbation
    dp.SetPositionsAndVelocities(dp.GetMyMutableContextFromRoot(dst.context), x)
    s_sup, d_sup = src.station.controller.supervisor, dst.station.controller.supervisor
    s_ctx = s_sup.GetMyContextFromRoot(src.context)
    d_ctx = d_sup.GetMyMutableContextFromRoot(dst.context)
    d_ctx.get_mutable_discrete_state_vector().SetFromVector(
        s_ctx.get_discrete_state_vector().CopyToVector())
    status = int(s_sup._status)
    d_ctx.get_mutable_abstract_state(status).set_value(s_ctx.get_abstract_state(status).get_value())
    dst._action_port.FixValue(dst.context, src._action_port.Eval(src.context))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="target_rope_bay2")
    p.add_argument("--time-step", type=float, default=0.02)
    p.add_argument("--actions", type=int, default=25)
    p.add_argument("--descend", type=int, default=5)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--perturbation", type=float, default=1e-9)
    args = p.parse_args()
    from focus_drake.rope.env import RopeEnvironment
    from focus_drake.rope.scenario import load_scenario

    if not args.time_step > 0:
        print(f"--time-step: must be positive, got {args.time_step}", file=sys.stderr)
        return 2
    envs = {}
    for name in ("base", "candidate", "floor"):
        scenario = load_scenario(args.scenario)
        if scenario.robot is None:
            print(f"{args.scenario}: not a target scene (no robot)", file=sys.stderr)
            return 1
        if name == "candidate":
            scenario.plant_config.time_step = args.time_step
        envs[name] = RopeEnvironment(scenario)
    base = envs["base"]
    print(f"base time step {base.scenario.plant_config.time_step} s, candidate {args.time_step} s")
    rng = np.random.default_rng(args.seed)
    descend = np.array([0.03, 0.0, -0.08] * 2)
    rows, wall = [], {"base": 0.0, "candidate": 0.0}
    for k in range(args.actions):
        copy_state(base, envs["candidate"])
        copy_state(base, envs["floor"], args.perturbation)
        if k < args.descend:
            action = base.gripper_positions + descend
        else:
            action, _ = base.sample_random_action(rng, None)
        out = {}
        for name, env in envs.items():
            t = time.perf_counter()
            out[name] = env.step(action)
            if name in wall:
                wall[name] += time.perf_counter() - t
        if not out["base"].feasible:
            continue
        b = out["base"].next_state
        d_candidate = float(np.linalg.norm(out["candidate"].next_state - b))
        d_floor = float(np.linalg.norm(out["floor"].next_state - b))
        rows.append((out["base"].contact, d_candidate, d_floor))
        print(f"{k}: contact {out['base'].contact}, settle {out['base'].info['settle_seconds']:.2f} s "
              f"(candidate {out['candidate'].info.get('settle_seconds', float('nan')):.2f} s); "
              f"L2 to base: candidate {1e3 * d_candidate:.3f} mm, floor {1e3 * d_floor:.3f} mm",
              flush=True)
    if not rows:
        print("no feasible action", file=sys.stderr)
        return 1
    r = np.array(rows, dtype=float)
    for label, mask in (("contact", r[:, 0] == 1), ("free", r[:, 0] == 0)):
        print(f"{label}_transitions {int(mask.sum())}")
        if mask.any():
            for column, what in ((1, "candidate"), (2, "floor")):
                print(f"{label}_{what}_l2_median_mm {1e3 * np.median(r[mask, column]):.3f}")
                print(f"{label}_{what}_l2_max_mm {1e3 * r[mask, column].max():.3f}")
    print(f"wall_ratio {wall['base'] / wall['candidate']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
