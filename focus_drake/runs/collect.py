"""Random-action data collection (``focus-drake collect``).

Each trajectory starts from the scene's reset state and executes random actions (see
``RopeEnvironment.sample_random_action``); a refused action is resampled (up to
``random_actions.max_resamples`` times, then the trajectory ends early). Trajectory k uses the
random generator ``default_rng([seed, k])``, so a resumed collection produces exactly the
files an uninterrupted one would.

Each finished trajectory and the manifest that counts it are one step, written by the
collecting process alone (focus_drake.data.staged_writes): both go to temporary names and are
replaced together, the manifest last, or, on an OS error (a full disk), neither. With
``workers`` > 1 the workers only simulate: each returns its trajectory's arrays (tens of kB)
and the parent writes the file and the manifest, so no two processes write the folder and a
worker killed mid-write leaves nothing. A kill between the two renames leaves a trajectory
file the manifest does not count yet; that file is whole (written and synced before its
rename) and fingerprinted, and a resume recounts the manifest from the files on disk
(``_scan_counts``) after checking every file's fingerprint and shapes, so it is kept, not
collected again: a count in the manifest is never trusted over the files.
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import numpy as np

from focus_drake.data import (
    atomic_write_bytes,
    atomic_write_json,
    check_folder_kind,
    file_sha256,
    list_trajectories,
    package_versions,
    pending_file,
    read_manifest,
    save_trajectory,
    staged_writes,
    trajectory_path,
)
from focus_drake.errors import DataError, ExistingOutputError, warn
from focus_drake.checks.integrity import check_shapes, fingerprint_mismatch, read_fingerprint, scenario_fingerprint
from focus_drake.locks import FolderLock
from focus_drake.domains.registry import load_any_scenario, make_environment
from focus_drake.checks.scenarios import scenario_to_yaml


def _domain_of(text: str) -> str:
    import yaml

    from focus_drake.checks.fields import load_yaml

    try:
        return (load_yaml(text) or {}).get("domain", "rope")
    except yaml.YAMLError:
        return "rope"


def collect_trajectory(env, rng: np.random.Generator, num_actions: int, max_resamples: int,
                       on_step=None):
    """Execute ``num_actions`` random actions; returns the trajectory arrays.
    ``on_step(i, transition)`` is called after each executed action."""
    state = env.reset_random(rng)
    states, actions, contact, tracking, settle, capped = [state], [], [], [], [], []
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
        settle.append(tr.info.get("settle_seconds", np.nan))
        capped.append(bool(tr.info.get("settle_capped", False)))
        if on_step is not None:
            on_step(len(actions) - 1, tr)
    out = {
        "states": np.array(states),
        "actions": np.array(actions).reshape(-1, env.domain.action_dim),
        "contact": np.array(contact, dtype=bool),
        "tracking_error": np.array(tracking, dtype=float),
    }
    if env.settles:  # scenes with quasi-static settling (rope)
        out["settle_seconds"] = np.array(settle, dtype=float)
        out["settle_capped"] = np.array(capped, dtype=bool)
    return out


def collect_dataset(scenario, n_trajectories: int, out_dir, seed: int | None = None,
                    actions_per_trajectory: int | None = None, progress: bool = True,
                    resume: bool = False, record: str | None = None, record_actions: int = 20,
                    env=None, workers: int = 1, on_recorded=None) -> dict:
    """Collect ``n_trajectories`` random-action trajectories into ``out_dir``.

    Args:
        scenario: a scenario path, shipped scenario name ("source_rope") or Scenario object.
        seed: defaults to the scenario's seed.
        resume: continue a collection in ``out_dir`` (same scenario and seed), keeping every
            finished trajectory; without it, a non-empty ``out_dir`` is an error.
        record: write an HTML replay (Meshcat) of the first ``record_actions`` actions of the
            first trajectory collected in this call to this path (none when this call collects
            nothing: a resumed collection that was complete).
        on_recorded: called as ``on_recorded(path, seconds)`` once that replay is written
            (``seconds``: how long it plays, simulated time).
        workers: processes collecting in parallel (each builds its own scene); the dataset
            does not depend on it.
    Returns the manifest.
    """
    out = Path(out_dir)
    scenario_name = str(scenario) if isinstance(scenario, (str, Path)) else scenario.name
    loaded = None
    if env is None and isinstance(scenario, (str, Path)):
        # Checked in full (ScenarioError: one line naming the file and field) before --out exists.
        loaded = load_any_scenario(scenario)
    check_folder_kind(out, "dataset", "out_dir")  # before the lock file: not into a run's folder
    lock = FolderLock(out, "collect").acquire()  # one writer per dataset folder
    try:
        return _collect_locked(scenario, scenario_name, n_trajectories, out, seed,
                               actions_per_trajectory, progress, resume, record, record_actions,
                               env, workers, loaded, on_recorded)
    finally:
        lock.release()


def _collect_locked(scenario, scenario_name, n_trajectories, out, seed, actions_per_trajectory,
                    progress, resume, record, record_actions, env, workers, loaded=None,
                    on_recorded=None) -> dict:
    meshcat = None
    if env is None:
        if record:
            from focus_drake.viz import start_meshcat

            meshcat = start_meshcat()
        env = make_environment(scenario if loaded is None else loaded, meshcat=meshcat)
    scenario_obj = getattr(env, "scenario", None)
    seed = int(seed if seed is not None else getattr(scenario_obj, "seed", 0))
    ra = scenario_obj.random_actions
    n_actions = int(actions_per_trajectory or ra.actions_per_trajectory)
    scenario_yaml = scenario_to_yaml(scenario_obj)
    fingerprint = scenario_fingerprint(scenario_obj, seed)

    from focus_drake.data import remove_stale_temporaries

    existing = list_trajectories(out) if out.is_dir() else []
    # A killed collection's half-written files (we hold the lock): any in a dataset's folder,
    # else only those of collect's own files (a kill before the first manifest was in place).
    if existing or (out / "manifest.json").is_file():
        remove_stale_temporaries(out)
    elif out.is_dir():
        remove_stale_temporaries(out, targets=lambda name: name in ("manifest.json", "scenario.yaml")
                                 or _TRAJ_NAME.match(name) is not None)
    manifest = read_manifest(out) if out.is_dir() else {}
    if existing or manifest:
        if not resume:
            raise ExistingOutputError(f"{out} already holds a dataset ({len(existing)} trajectories); "
                                  f"pass --resume to continue it or choose another --out")
        if manifest:
            differs = _resume_differences(manifest, seed, scenario_yaml, n_actions)
            if manifest.get("scenario_hash") and manifest["scenario_hash"] != fingerprint["scenario_hash"]:
                differs.append(f"scenario_hash {manifest['scenario_hash']} != {fingerprint['scenario_hash']}")
            if differs:
                raise DataError(f"{out}/manifest.json was collected with another scenario, seed or "
                                 f"actions_per_trajectory ({'; '.join(differs)}): cannot resume it "
                                 f"with these settings")
        _check_existing(out, existing, fingerprint, env.domain)
    out.mkdir(parents=True, exist_ok=True)
    done = {int(p.stem.split("_")[1]) for p in existing}
    manifest = {
        "scenario": scenario_name, "scenario_name": scenario_obj.name, "domain": env.domain.name,
        # the domain's parameters (rope: num_points; water: distance weights), for pre-training
        "domain_parameters": env.domain.parameters(),
        "scenario_yaml": scenario_yaml, "scenario_hash": fingerprint["scenario_hash"], "seed": seed, "actions_per_trajectory": n_actions,
        "requested_trajectories": int(n_trajectories), "versions": package_versions(),
        "format": "one npz per trajectory: states (T+1,S), actions (T,A), contact (T,), "
                  "tracking_error (T,); rope scenes also settle_seconds (T,), settle_capped (T,)",
    }
    counts = _scan_counts(out)  # from the files (a count is never trusted over them)
    with staged_writes():  # the scenario and the manifest that names it, together
        atomic_write_bytes(out / "scenario.yaml", scenario_yaml.encode())
        _write_manifest(out, manifest, counts)
    todo = [k for k in range(n_trajectories) if k not in done]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_trajectories, initial=n_trajectories - len(todo), desc="collect", unit="traj")
    t0 = time.time()

    def finished(k, traj):
        """Trajectory k's file and the manifest counting it: replaced together, or neither."""
        added = {"trajectories": counts["trajectories"] + 1,
                 "transitions": counts["transitions"] + int(traj["actions"].shape[0]),
                 "contact_transitions": counts["contact_transitions"] + int(traj["contact"].sum())}
        with staged_writes():
            _save(out, k, traj, fingerprint)
            _write_manifest(out, manifest, added)
        counts.update(added)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(transitions=counts["transitions"])

    if todo and record is not None and env.station.visualizer is not None:
        # The first trajectory of this call is recorded (its first record_actions actions).
        from focus_drake.viz import save_recording

        k = todo.pop(0)
        env.station.visualizer.StartRecording(False)

        seen = []  # states recorded, for the camera (the domain's replay points)
        saved = False

        def save():
            nonlocal saved
            save_recording(env.station, record, frame_points=_frame_points(env, seen))
            saved = True
            if on_recorded is not None:
                on_recorded(record, env.context.get_time())

        def on_step(i, tr):
            seen.extend([tr.state, tr.next_state])
            if i == record_actions - 1:
                save()
        finished(k, _collect_one(env, seed, k, n_actions, ra.max_resamples, on_step))
        if not saved:  # the trajectory ended before record_actions (a file already there is replaced)
            save()
    if workers > 1 and len(todo) > 1:
        import multiprocessing as mp

        # Each worker builds its own scene; trajectory k's random stream does not depend on
        # which worker runs it, so the dataset is the same for any number of workers.
        spec = scenario if isinstance(scenario, (str, Path)) else ("yaml", scenario_yaml)
        from focus_drake.interrupts import children_ignore_ctrl_c

        ctx = mp.get_context("spawn")
        with children_ignore_ctrl_c():  # a Ctrl-C during the workers' start-up is this process's
            pool = ctx.Pool(min(workers, len(todo)), initializer=_worker_init, initargs=(spec, os.getpid()))
        with pool:
            # The workers return their arrays; this process writes every file.
            for k, traj in pool.imap_unordered(
                    _worker_collect, [(seed, k, n_actions, ra.max_resamples) for k in todo]):
                finished(k, traj)
    else:
        for k in todo:
            finished(k, _collect_one(env, seed, k, n_actions, ra.max_resamples))
    if bar is not None:
        bar.close()
    manifest["seconds_this_call"] = round(time.time() - t0, 2)
    _write_manifest(out, manifest, _scan_counts(out))  # what is on disk, not what was counted
    if not manifest["complete"]:
        on_disk = {p.name for p in list_trajectories(out)}
        gone = [k for k in range(n_trajectories) if trajectory_path(out, k).name not in on_disk]
        raise DataError(f"{out}: {len(gone)} trajectory files vanished during the collection (first "
                        f"{trajectory_path(out, gone[0]).name}; deleted by another process?); the "
                        "manifest says complete false: collect --resume collects them again")
    return manifest


_TRAJ_NAME = re.compile(r"^traj_\d{6}\.npz$")


def _frame_points(env, states):
    """World points to frame a replay on: those of the domain's replays (the rope and grippers;
    the container and the target's box), None without states."""
    from focus_drake.runs.episode_replay import replay_style

    if not states:
        return None
    return replay_style(env).state_points(env, np.asarray(states, float))


def _resume_differences(manifest, seed, scenario_yaml, n_actions) -> list[str]:
    from focus_drake.checks.fields import load_yaml

    out = []
    if manifest.get("seed") != seed:
        out.append(f"seed {manifest.get('seed')} != {seed}")
    if manifest.get("actions_per_trajectory") != n_actions:
        out.append(f"actions_per_trajectory {manifest.get('actions_per_trajectory')} != {n_actions}")
    old = load_yaml(manifest.get("scenario_yaml") or "") or {}
    new = load_yaml(scenario_yaml) or {}
    for key in sorted(set(old) | set(new)):
        if old.get(key) != new.get(key):
            out.append(f"scenario field '{key}' changed")
    return out


def _check_existing(out, paths, fingerprint, domain) -> None:
    """Every trajectory already in ``out`` is of this scenario, seed and domain (named if not)."""
    legacy = 0
    for p in paths:
        fp = read_fingerprint(p)
        if fp is None:
            legacy += 1
        else:
            err = fingerprint_mismatch(p, fp, fingerprint, "this collection")
            if err is not None:
                raise err
        with np.load(p) as z:
            check_shapes(p, {"states": z["states"], "actions": z["actions"]}, domain.state_dim,
                         domain.action_dim)
    if legacy:
        warn(f"{legacy} trajectory files in {out} carry no scenario fingerprint (written before "
             f"fingerprints): cannot check that they are of this scenario and seed")


def _collect_one(env, seed, k, n_actions, max_resamples, on_step=None) -> dict:
    """Collect trajectory k (its random stream [seed, k]); returns its arrays (written by the
    collecting process, :func:`_save`)."""
    return collect_trajectory(env, np.random.default_rng([seed, k]), n_actions, max_resamples, on_step)


def _save(out, k, traj, fingerprint) -> None:
    extra = {key: v for key, v in traj.items() if key not in ("states", "actions", "contact")}
    save_trajectory(out, k, traj["states"], traj["actions"], traj["contact"], fingerprint=fingerprint,
                    **extra)


_WORKER_ENV = None
_PARENT_PID = None


def _worker_init(spec, parent_pid=None):
    from focus_drake.locks import exit_with_parent
    from focus_drake.threads import use_thread_policy

    global _WORKER_ENV, _PARENT_PID
    exit_with_parent(parent_pid)  # a worker dies with the collecting process (kill -9 included)
    _PARENT_PID = os.getppid()
    use_thread_policy(1)
    if isinstance(spec, tuple):  # a scenario object, passed as its YAML
        spec = load_any_scenario("scenario.yaml", text=spec[1])
    _WORKER_ENV = make_environment(spec)


def _worker_collect(job):
    if os.getppid() != _PARENT_PID:  # the collecting process was killed: stop, do not linger
        os._exit(1)
    seed, k, n_actions, max_resamples = job
    return k, _collect_one(_WORKER_ENV, seed, k, n_actions, max_resamples)


def _scan_counts(out: Path) -> dict:
    paths = list_trajectories(out)
    transitions, contacts = 0, 0
    for p in paths:
        with np.load(p) as z:
            transitions += int(z["actions"].shape[0])
            contacts += int(z["contact"].sum())
    return {"trajectories": len(paths), "transitions": transitions, "contact_transitions": contacts}


def _write_manifest(out: Path, manifest: dict, counts: dict) -> None:
    """The manifest with ``counts``; ``complete`` when every requested trajectory file is on
    disk (not merely counted: a file deleted meanwhile makes it incomplete), and then ``files``,
    the sha256 of each, which training verifies (focus_drake.data.verify_dataset). A trajectory
    staged with the manifest (replaced with it) counts as on disk, hashed from its temporary
    file."""
    manifest.update(counts)
    on_disk = {p.name: p for p in list_trajectories(out)}
    wanted = [trajectory_path(out, k) for k in range(manifest["requested_trajectories"])]
    for path in wanted:
        staged = pending_file(path)
        if staged is not None:
            on_disk[path.name] = staged
    manifest["complete"] = all(path.name in on_disk for path in wanted)
    if manifest["complete"]:
        manifest["files"] = {name: file_sha256(on_disk[name]) for name in sorted(on_disk)}
    else:
        manifest.pop("files", None)
    atomic_write_json(out / "manifest.json", manifest)
