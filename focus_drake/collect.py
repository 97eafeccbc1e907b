"""Random-action data collection (``focus-drake collect``).

Each trajectory starts from the scene's reset state and executes random actions (see
``RopeEnvironment.sample_random_action``); a refused action is resampled (up to
``random_actions.max_resamples`` times, then the trajectory ends early). Trajectory k uses the
random generator ``default_rng([seed, k])``, so a resumed collection produces exactly the
files an uninterrupted one would. Each finished trajectory is written atomically; the
manifest is rewritten after every trajectory.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from focus_drake.data import (
    atomic_write_bytes,
    atomic_write_json,
    list_trajectories,
    load_trajectory,
    package_versions,
    read_manifest,
    save_trajectory,
)
from focus_drake.scenario import load_scenario, scenario_to_yaml


def make_environment(scenario, meshcat=None):
    """The environment a scenario describes (rope or watering), by its ``domain`` field."""
    if isinstance(scenario, (str, Path)):
        from focus_drake.paths import resolve_scenario_path

        path = resolve_scenario_path(scenario)
        text = Path(path).read_text()
        if _domain_of(text) == "water":
            from focus_drake.water.env import WaterEnvironment

            return WaterEnvironment(str(path), meshcat=meshcat) if meshcat else WaterEnvironment(str(path))
        scenario = load_scenario(path)
    if getattr(scenario, "domain", "rope") == "water":
        from focus_drake.water.env import WaterEnvironment

        return WaterEnvironment(scenario)
    from focus_drake.rope_env import RopeEnvironment

    return RopeEnvironment(scenario, meshcat=meshcat)


def _domain_of(text: str) -> str:
    import yaml

    try:
        return (yaml.safe_load(text) or {}).get("domain", "rope")
    except yaml.YAMLError:
        return "rope"


def collect_trajectory(env, rng: np.random.Generator, num_actions: int, max_resamples: int,
                       on_step=None):
    """Execute ``num_actions`` random actions; returns the trajectory arrays.
    ``on_step(i, transition)`` is called after each executed action."""
    state = env.reset()
    states, actions, contact, tracking = [state], [], [], []
    previous = None
    for _ in range(num_actions):
        for _attempt in range(max_resamples):
            action, disp = env.sample_random_action(rng, previous)
            ok, _reason = env.check_action(action)
            if ok:
                break
            previous = None  # a refused repeat is replaced by a fresh random action
        else:
            break
        tr = env.step(action)
        if not tr.feasible:  # cannot happen after check_action, but never record a refusal
            break
        previous = disp
        states.append(tr.next_state)
        actions.append(tr.action)
        contact.append(tr.contact)
        tracking.append(tr.info.get("tracking_error", np.nan))
        if on_step is not None:
            on_step(len(actions) - 1, tr)
    return {
        "states": np.array(states),
        "actions": np.array(actions).reshape(-1, env.domain.action_dim),
        "contact": np.array(contact, dtype=bool),
        "tracking_error": np.array(tracking, dtype=float),
    }


def collect_dataset(scenario, n_trajectories: int, out_dir, seed: int | None = None,
                    actions_per_trajectory: int | None = None, progress: bool = True,
                    resume: bool = False, record: str | None = None, record_actions: int = 20,
                    env=None) -> dict:
    """Collect ``n_trajectories`` random-action trajectories into ``out_dir``.

    Args:
        scenario: a scenario path, shipped scenario name ("source_rope") or Scenario object.
        seed: defaults to the scenario's seed.
        resume: continue a collection in ``out_dir`` (same scenario and seed), keeping every
            finished trajectory; without it, a non-empty ``out_dir`` is an error.
        record: write an HTML replay (Meshcat) of the first ``record_actions`` actions of the
            first trajectory collected in this call to this path.
    Returns the manifest.
    """
    out = Path(out_dir)
    scenario_name = str(scenario) if isinstance(scenario, (str, Path)) else scenario.name
    meshcat = None
    if env is None:
        if record:
            from focus_drake.viz import start_meshcat

            meshcat = start_meshcat()
        env = make_environment(scenario, meshcat=meshcat)
    scenario_obj = getattr(env, "scenario", None)
    seed = int(seed if seed is not None else getattr(scenario_obj, "seed", 0))
    ra = scenario_obj.random_actions
    n_actions = int(actions_per_trajectory or ra.actions_per_trajectory)
    scenario_yaml = scenario_to_yaml(scenario_obj)

    existing = list_trajectories(out) if out.is_dir() else []
    manifest = read_manifest(out) if out.is_dir() else {}
    if existing or manifest:
        if not resume:
            raise FileExistsError(f"{out} already holds a dataset ({len(existing)} trajectories); "
                                  f"pass --resume to continue it or choose another --out")
        if manifest and (manifest.get("seed") != seed or manifest.get("scenario_yaml") != scenario_yaml
                         or manifest.get("actions_per_trajectory") != n_actions):
            raise ValueError(f"{out}/manifest.json was collected with another scenario, seed or "
                             f"actions_per_trajectory: cannot resume it with these settings")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "scenario.yaml", scenario_yaml.encode())
    done = {int(p.stem.split("_")[1]) for p in existing}
    manifest = {
        "scenario": scenario_name, "scenario_name": scenario_obj.name, "domain": env.domain.name,
        "scenario_yaml": scenario_yaml, "seed": seed, "actions_per_trajectory": n_actions,
        "requested_trajectories": int(n_trajectories), "versions": package_versions(),
        "format": "one npz per trajectory: states (T+1,S), actions (T,A), contact (T,), "
                  "tracking_error (T,)",
    }
    _update_counts(out, manifest)
    todo = [k for k in range(n_trajectories) if k not in done]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_trajectories, initial=n_trajectories - len(todo), desc="collect", unit="traj")
    t0 = time.time()
    for count, k in enumerate(todo):
        rng = np.random.default_rng([seed, k])
        on_step = None
        if record is not None and count == 0 and env.station.visualizer is not None:
            from focus_drake.viz import save_recording

            env.station.visualizer.StartRecording(False)

            def on_step(i, _tr, _path=record):
                if i == record_actions - 1:
                    save_recording(env.station, _path)
        traj = collect_trajectory(env, rng, n_actions, ra.max_resamples, on_step)
        if on_step is not None and not Path(record).exists():
            save_recording(env.station, record)  # the trajectory ended before record_actions
        save_trajectory(out, k, traj["states"], traj["actions"], traj["contact"],
                        tracking_error=traj["tracking_error"])
        _update_counts(out, manifest)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(transitions=manifest["transitions"])
    if bar is not None:
        bar.close()
    manifest["seconds_this_call"] = round(time.time() - t0, 2)
    _update_counts(out, manifest)
    return manifest


def _update_counts(out: Path, manifest: dict) -> None:
    paths = list_trajectories(out)
    transitions, contacts = 0, 0
    for p in paths:
        with np.load(p) as z:
            transitions += int(z["actions"].shape[0])
            contacts += int(z["contact"].sum())
    manifest.update(trajectories=len(paths), transitions=transitions, contact_transitions=contacts,
                    complete=len(paths) >= manifest["requested_trajectories"])
    atomic_write_json(out / "manifest.json", manifest)
