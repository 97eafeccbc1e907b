"""The Markov floor of a rope scene: how much of a transition's outcome the positions-only
state cannot explain because the rope is still moving when the next action starts.

Over ``--transitions`` random transitions (random actions as in data collection, from states
reached by random trajectories of ``--actions-per-trajectory`` actions, the first action of each
trajectory only warming up), it measures at the end of each transition:

* ``settle_end_speed``: the largest rope-point speed (m/s) when the settle ends;
* ``hidden_velocity_effect``: the simulator context is cloned; from the same positions the next
  random action is executed once with the velocities kept and once with every plant velocity
  zeroed; the L2 distance over the 3 N rope coordinates (N: the scenario's rope points) of the two outcomes (m). This is the part
  of the next outcome no positions-only model can predict;
* ``settle_length_effect``: the L2 distance (3 N rope coordinates, m) between the state at the end
  of the settle and the state after ``--long-settle`` more seconds of plain simulation with the
  scene's own rope (no settle damping): how much the recorded state still changes;
* ``rest_distance``: the L2 distance (3 N rope coordinates, m) between the state at the end of
  the settle and the rope's rest state for the same gripper positions (the clone settled
  ``--long-settle`` s with the rope's bends damped at 0.1 N m s/rad, then 1 s with its own
  parameters: the scenes' own rope barely dissipates its swing, so a plain long settle does
  not reach rest).

It also reports ``settle_seconds`` (the settle phase's simulated length per transition) and a
restore check (the kept-velocity branch from the clone reproduces the uninterrupted run).
For a watering scenario (``--scenario source_watering``) only the hidden-velocity effect is
measured (in the domain's model-error distance) and ``end_speed`` (the container's largest joint
speed at the end of an action); that domain has no settle phase.

Headline lines come last, one ``name value`` per line::

    .venv/bin/python experiments/markov_floor.py --scenario source_rope
    .venv/bin/python experiments/markov_floor.py --scenario target_rope_soft --transitions 50 --seed 0
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from pathlib import Path

import numpy as np

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")


def _sample_feasible(env, rng, previous):
    ra = env.scenario.random_actions
    for _ in range(ra.max_resamples):
        action, disp = env.sample_random_action(rng, previous)
        if env.check_action(action)[0]:
            return action, disp
        previous = None
    return None, None


def _rope(env):
    return env.observe()[:env.domain.rope_dim].copy()


def _natural_settle(env, seconds):
    """``seconds`` of simulation with the scene's own rope parameters (no settle damping)."""
    env.simulator.AdvanceTo(env.context.get_time() + seconds)


def measure(env, n_transitions: int, rng: np.random.Generator, long_settle: float = 9.0,
            actions_per_trajectory: int = 10, progress: bool = True) -> dict:
    """Per-transition arrays of the quantities in the module docstring."""
    plant = env.station.plant
    rec = {k: [] for k in ("settle_end_speed", "hidden_velocity_effect", "settle_length_effect",
                           "rest_distance",
                           "long_settle_end_speed", "settle_seconds", "contact", "next_contact")}
    restore_check = None
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_transitions, desc=env.scenario.name, unit="tr", file=sys.stderr)
    while len(rec["settle_end_speed"]) < n_transitions:
        env.reset_random(rng)
        previous, last = None, None
        for t in range(actions_per_trajectory):
            action, disp = _sample_feasible(env, rng, previous)
            if action is None:
                break
            if last is None:  # warm-up: the transition out of the reset state is not measured
                last = env.step(action)
                previous = disp
                continue
            # The state at the end of `last`: measure it, then branch from a clone of it.
            clone = env.context.Clone()
            rec["settle_end_speed"].append(float(env.rope_point_speeds().max()))
            rec["settle_seconds"].append(float(last.info.get("settle_seconds", env.scenario.settle_time)))
            rec["contact"].append(bool(last.contact))
            x_end = _rope(env)
            _natural_settle(env, long_settle)
            rec["settle_length_effect"].append(float(np.linalg.norm(_rope(env) - x_end)))
            rec["long_settle_end_speed"].append(float(env.rope_point_speeds().max()))
            _restore(env, clone)
            rec["rest_distance"].append(float(np.linalg.norm(_reference_rest(env, long_settle) - x_end)))

            _restore(env, clone)
            pc = plant.GetMyMutableContextFromRoot(env.context)
            plant.SetVelocities(pc, np.zeros(plant.num_velocities()))
            zeroed = _rope_after(env, action)

            _restore(env, clone)
            if restore_check is None:
                # Once: the restored, velocities-kept branch equals an uninterrupted run.
                kept = env.step(action)
                after_kept = env.context.Clone()
                _restore(env, clone)
                again = env.step(action)
                restore_check = float(np.abs(again.next_state - kept.next_state).max())
                _restore(env, after_kept)
                del after_kept
            else:
                kept = env.step(action)
            rec["hidden_velocity_effect"].append(float(np.linalg.norm(kept.next_state[:env.domain.rope_dim] - zeroed)))
            rec["next_contact"].append(bool(kept.contact))
            last, previous = kept, disp
            if bar is not None:
                bar.update(1)
            if len(rec["settle_end_speed"]) >= n_transitions:
                break
    if bar is not None:
        bar.close()
    out = {k: np.asarray(v) for k, v in rec.items()}
    out["restore_check"] = restore_check
    return out


REFERENCE_DAMPING = 0.1  # N m s/rad: bends and first-link rotation, for the reference rest state


def _reference_rest(env, seconds):
    """The rope's rest state for the current gripper positions: ``seconds`` with every rope
    bending joint and the first link's rotation damped at REFERENCE_DAMPING (not overdamped,
    so no creeping), then 1 s with the scene's own rope. Returns the rope coordinates."""
    plant = env.station.plant
    pc = plant.GetMyMutableContextFromRoot(env.context)
    joints = list(env.station.rope.joints) + [env._first_link_joint()]
    saved = [(j, j.GetDampingVector(pc).copy()) for j in joints]
    for j, d in saved:
        d2 = np.full(j.num_velocities(), REFERENCE_DAMPING)
        if j.num_velocities() == 6:
            d2[3:] = d[3:]
        j.SetDampingVector(pc, d2)
    env.simulator.AdvanceTo(env.context.get_time() + seconds)
    for j, d in saved:
        j.SetDampingVector(pc, d)
    env.simulator.AdvanceTo(env.context.get_time() + 1.0)
    return _rope(env)


def _restore(env, clone):
    """Put the environment back into the cloned context (time, state, parameters) without
    running initialization events (they would re-initialise the robot controller)."""
    from pydrake.systems.analysis import InitializeParams

    env.context.SetTimeStateAndParametersFrom(clone)
    env.simulator.Initialize(InitializeParams(suppress_initialization_events=True))


def _rope_after(env, action):
    return env.step(action).next_state[:env.domain.rope_dim].copy()


def measure_water(env, n_transitions: int, rng: np.random.Generator, actions_per_trajectory: int = 10,
                  progress: bool = True) -> dict:
    """The watering scene's hidden-velocity effect: from the same state, the next random action
    once with the velocities kept and once with every plant velocity zeroed (the action
    follower's command, also not in the state, is kept in both); the distance is the domain's
    model-error distance (weighted absolute differences, the unit gamma is in) and the L2 norm
    of the state difference. Also the container's largest joint speed at the end of each action."""
    from focus_drake.domains.base import get_domain

    domain = get_domain("water")
    plant = env.scene.plant
    rec = {k: [] for k in ("hidden_velocity_effect", "hidden_velocity_effect_l2", "end_speed",
                           "contact", "next_contact")}
    restore_check = None
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_transitions, desc=env.scenario.name, unit="tr", file=sys.stderr)

    def restore(clone):
        # The pour controller's command is discrete state of the context: the clone has it.
        from pydrake.systems.analysis import InitializeParams

        env._context.SetTimeStateAndParametersFrom(clone)
        env._simulator.Initialize(InitializeParams(suppress_initialization_events=True))

    while len(rec["hidden_velocity_effect"]) < n_transitions:
        env.reset_random(rng)
        previous, last = None, None
        for _ in range(actions_per_trajectory):
            action, token = env.sample_random_action(rng, previous)
            if not env.check_action(action)[0]:
                break
            if last is None:
                last, previous = env.step(action), token
                continue
            clone = env._context.Clone()
            pc = plant.GetMyMutableContextFromRoot(env._context)
            rec["end_speed"].append(float(np.abs(plant.GetVelocities(pc)).max()))
            rec["contact"].append(bool(last.contact))
            plant.SetVelocities(pc, np.zeros(plant.num_velocities()))
            zeroed = env.step(action).next_state
            restore(clone)
            kept = env.step(action)
            if restore_check is None:
                after = env._context.Clone()
                restore(clone)
                restore_check = float(np.abs(env.step(action).next_state - kept.next_state).max())
                restore(after)
            rec["hidden_velocity_effect"].append(float(domain.distance(kept.next_state[None], zeroed[None])[0]))
            rec["hidden_velocity_effect_l2"].append(float(np.linalg.norm(kept.next_state - zeroed)))
            rec["next_contact"].append(bool(kept.contact))
            last, previous = kept, token
            if bar is not None:
                bar.update(1)
            if len(rec["hidden_velocity_effect"]) >= n_transitions:
                break
    if bar is not None:
        bar.close()
    out = {k: np.asarray(v) for k, v in rec.items()}
    out["restore_check"] = restore_check
    return out


def summarize(rec: dict) -> dict:
    s = {}
    for key in ("settle_end_speed", "hidden_velocity_effect", "settle_length_effect",
                "rest_distance", "long_settle_end_speed", "settle_seconds", "hidden_velocity_effect_l2",
                "end_speed"):
        if key not in rec:
            continue
        v = rec[key]
        s[f"{key}_mean"] = float(v.mean())
        s[f"{key}_p50"] = float(np.percentile(v, 50))
        s[f"{key}_p90"] = float(np.percentile(v, 90))
        s[f"{key}_max"] = float(v.max())
    free = ~(rec["contact"] | rec["next_contact"])
    s["transitions"] = int(len(rec["hidden_velocity_effect"]))
    s["free_space_transitions"] = int(free.sum())
    if free.any():
        s["hidden_velocity_effect_free_p90"] = float(np.percentile(rec["hidden_velocity_effect"][free], 90))
    s["restore_check_max_abs"] = rec["restore_check"]
    return s


HEADLINES = ("settle_end_speed_p90", "hidden_velocity_effect_mean", "hidden_velocity_effect_p90",
             "settle_length_effect_mean", "rest_distance_mean", "rest_distance_p90",
             "settle_seconds_mean")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", required=True, help="scenario name or YAML path (rope scenes)")
    p.add_argument("--transitions", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--actions-per-trajectory", type=int, default=10,
                   help="length of each random trajectory (its first action only warms up)")
    p.add_argument("--long-settle", type=float, default=9.0,
                   help="extra seconds of plain simulation for the settle-length effect")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a top-level number field of the scenario, e.g. "
                        "--set settle_speed_threshold=0 --set settle_time=1.0 (the old fixed 1 s "
                        "settle); repeatable")
    p.add_argument("--json", default=None, help="also write the summary (and per-transition arrays) here")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    if args.transitions < 1:
        p.error("--transitions must be >= 1")
    if args.actions_per_trajectory < 2:
        p.error("--actions-per-trajectory must be >= 2 (the first action only warms up)")
    if args.long_settle <= 0:
        p.error("--long-settle must be > 0")
    from focus_drake.errors import ScenarioError
    from focus_drake.rope.scenario import load_scenario

    try:
        from focus_drake.runs.collect import _domain_of
        from focus_drake.paths import resolve_scenario_path

        domain = _domain_of(Path(resolve_scenario_path(args.scenario)).read_text())
        if domain == "water":
            return _main_water(args)
        if domain != "rope":
            print(f"error: --scenario {args.scenario}: markov_floor measures rope and watering "
                  f"scenes, got domain '{domain}'", file=sys.stderr)
            return 2
        scenario = load_scenario(args.scenario)
    except FileNotFoundError as exc:
        print(f"error: --scenario: {exc}", file=sys.stderr)
        return 2
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for item in args.set:
        key, sep, value = item.partition("=")
        current = getattr(scenario, key, None)
        if not sep or isinstance(current, bool) or not isinstance(current, (int, float)):
            print(f"error: --set {item}: expected FIELD=NUMBER with FIELD a top-level number field "
                  f"of the scenario", file=sys.stderr)
            return 2
        try:
            setattr(scenario, key, type(current)(float(value)))
        except ValueError:
            print(f"error: --set {item}: '{value}' is not a number", file=sys.stderr)
            return 2
    try:
        from focus_drake.rope.scenario import check_scenario_values

        check_scenario_values(scenario, f"{args.scenario} with --set")
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if scenario.domain != "rope":
        print(f"error: --scenario {args.scenario}: markov_floor measures rope scenes "
              f"(domain 'rope'), got domain '{scenario.domain}'", file=sys.stderr)
        return 2
    from focus_drake.rope.env import RopeEnvironment

    env = RopeEnvironment(scenario)
    t0 = time.perf_counter()
    rec = measure(env, args.transitions, np.random.default_rng(args.seed), args.long_settle,
                  args.actions_per_trajectory, progress=not args.no_progress)
    s = summarize(rec)
    s["wall_seconds"] = round(time.perf_counter() - t0, 1)
    s["scenario"] = scenario.name
    s["seed"] = args.seed
    s["long_settle_seconds"] = args.long_settle
    s["overrides"] = " ".join(args.set) or "none"
    if args.json:
        from focus_drake.data import atomic_write_json

        atomic_write_json(Path(args.json), {"summary": s, "per_transition": {
            k: v.tolist() for k, v in rec.items() if isinstance(v, np.ndarray)}})
    for key, value in s.items():
        if key not in HEADLINES:
            print(f"{key} {value:.4f}" if isinstance(value, float) else f"{key} {value}")
    for key in HEADLINES:
        print(f"{key} {s[key]:.4f}")
    return 0


def _main_water(args) -> int:
    """The watering scene: only the hidden-velocity effect (it has no settle phase)."""
    if args.set:
        print("error: --set: only for rope scenes", file=sys.stderr)
        return 2
    from focus_drake.water.env import WaterEnvironment

    env = WaterEnvironment(args.scenario)
    t0 = time.perf_counter()
    rec = measure_water(env, args.transitions, np.random.default_rng(args.seed),
                        args.actions_per_trajectory, progress=not args.no_progress)
    s = summarize(rec)
    s.update(wall_seconds=round(time.perf_counter() - t0, 1), scenario=env.scenario.name, seed=args.seed)
    if args.json:
        from focus_drake.data import atomic_write_json

        atomic_write_json(Path(args.json), {"summary": s, "per_transition": {
            k: v.tolist() for k, v in rec.items() if isinstance(v, np.ndarray)}})
    head = ("end_speed_p90", "hidden_velocity_effect_mean", "hidden_velocity_effect_p90")
    for key, value in s.items():
        if key not in head:
            print(f"{key} {value:.4f}" if isinstance(value, float) else f"{key} {value}")
    for key in head:
        print(f"{key} {s[key]:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
