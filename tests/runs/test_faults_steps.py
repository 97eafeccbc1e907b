"""Every output of a step replaced together, or none (issue 30 item 5, the online loop and collect).

An online episode writes its trajectory (data/), its plans (plans/) and its record (episodes/);
a fine-tune its two checkpoints (models/) and its iteration record; a collected trajectory
comes with the manifest that counts it. Each step's files go to temporary names and are
replaced together, the record (the manifest) last (focus_drake.data.staged_writes). Here a
full disk (OSError ENOSPC) is injected at the k-th write of a run (of a collection), for
every k, and a kill at the renames within each step (at every rename of a collection): after
ENOSPC the folder holds none of the failed step's files; after a kill every record has all of
its step's files (the rest is rolled back, or for collect recounted, by the resume); and a
resume ends with the same files as an uninterrupted run.

The online steps run without a simulation (an episode is a slice of the session's source
trajectories, predicted by the run's model: it depends on the fine-tuned models as a real one
does), so that a run and its resume take under a second; the fine-tunes are real. The
collections' environment makes up its motion (collect's file protocol is what is tested).
"""

from __future__ import annotations

import csv
import errno
import hashlib
import json
import os
import re
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import focus_drake.data as data
from focus_drake.errors import OutputPathError
from focus_drake.locks import LOCK_NAME


class Killed(BaseException):
    """A simulated kill -9 at a rename: a BaseException that no except clause of the package
    catches, raised after the clean-up of temporary files is switched off (a kill runs none)."""


def inject_enospc(monkeypatch, k: int) -> dict:
    """The k-th call of the low-level atomic writer (data._write_temporary) raises ENOSPC."""
    calls = {"n": 0}
    original = data._write_temporary

    def writer(path, fill, npz=False):
        calls["n"] += 1
        if calls["n"] == k:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return original(path, fill, npz)

    monkeypatch.setattr(data, "_write_temporary", writer)
    return calls


def inject_kill(monkeypatch, j: int) -> dict:
    """The j-th rename of an atomic write (data._rename) is where the process dies."""
    calls = {"n": 0}
    original = data._rename

    def rename(tmp, path):
        calls["n"] += 1
        if calls["n"] == j:
            monkeypatch.setattr(data, "_remove", lambda _tmp: None)  # its temporary files stay
            raise Killed(str(path))
        original(tmp, path)

    monkeypatch.setattr(data, "_rename", rename)
    return calls


def renames(monkeypatch, action) -> list[Path]:
    """The files ``action()`` writes, in the order their renames make them visible."""
    seen = []
    original = data._rename

    def rename(tmp, path):
        seen.append(Path(path))
        original(tmp, path)

    with monkeypatch.context() as m:
        m.setattr(data, "_rename", rename)
        action()
    return seen


_TIMING = re.compile(r"(^|_)seconds(_this_call)?$")


def _plain(obj):
    """``obj`` (a record, a checkpoint's payload) without wall-clock fields, as JSON text."""
    import torch

    def strip(o):
        if isinstance(o, dict):
            return {str(k): strip(v) for k, v in o.items() if not _TIMING.search(str(k))}
        if isinstance(o, (list, tuple)):
            return [strip(v) for v in o]
        if isinstance(o, torch.Tensor):
            o = o.detach().cpu().numpy()
        if isinstance(o, np.ndarray):  # exactly equal arrays (NaN included): equal bytes
            return f"{o.dtype}{o.shape}:{hashlib.sha256(np.ascontiguousarray(o).tobytes()).hexdigest()}"
        return o

    return json.dumps(strip(obj), sort_keys=True, default=repr)


def folder_content(root: Path, skip=("versions", "files")) -> dict:
    """{relative path: content} of every file under ``root``: arrays of npz files (a zip entry
    holds its write time), JSON and checkpoints without timings (and the manifest's package
    versions and file hashes, which hash those zip entries), CSV rows without their timing
    columns, other files as text."""
    import torch

    out = {}
    for p in sorted(Path(root).rglob("*")):
        if not p.is_file() or p.name == LOCK_NAME:
            continue
        rel = str(p.relative_to(root))
        if p.suffix == ".npz":
            with np.load(p) as z:
                out[rel] = _plain({name: z[name] for name in z.files})
        elif p.suffix == ".json":
            record = json.loads(p.read_text())
            out[rel] = _plain({k: v for k, v in record.items() if k not in skip})
        elif p.suffix == ".pt":
            out[rel] = _plain(torch.load(p, weights_only=False))
        elif p.suffix == ".csv":
            with open(p, newline="") as f:
                out[rel] = _plain([{k: v for k, v in row.items() if not _TIMING.search(k)}
                                   for row in csv.DictReader(f)])
        else:
            out[rel] = p.read_text()
    return out


def temporaries(root: Path) -> list[str]:
    return [str(p) for p in Path(root).rglob("*") if data.is_temporary_name(p.name)]


def assert_one_enospc_line(exc: OutputPathError, root: Path) -> None:
    line = str(exc)
    assert "\n" not in line
    assert re.fullmatch(rf"cannot write {re.escape(str(root))}/\S+: No space left on device \(ENOSPC\); "
                        r"it was not replaced \(every write is whole or not at all\)", line), line


# ---------------------------------------------------------------------------------------
# The online loop: episodes and fine-tunes
# ---------------------------------------------------------------------------------------
class StepsEnvironment:
    """What OnlineRun asks of an environment when its episodes are the fake ones below."""

    def __init__(self, domain):
        self.domain = domain

    def tasks(self):
        return [SimpleNamespace(name="slice")]

    def planning_problem(self, max_steps=1):
        return None


@pytest.fixture(scope="module")
def online(small_rope_model, tmp_path_factory):
    """A new tiny run (2 iterations of 1 episode, FOCUS with its MDE), before its first episode;
    its uninterrupted result (the content of its files); the files run() writes, in order."""
    import functools

    import focus_drake.checks.integrity as integrity
    import focus_drake.domains.registry as registry
    import focus_drake.runs.domain_configs as domain_configs
    import focus_drake.runs.online.finetune as finetune
    import focus_drake.runs.online.loop as loop
    from focus_drake.data import load_trajectory, list_trajectories
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.episode import load_dynamics_checkpoint
    from focus_drake.runs.online.loop import OnlineRun

    source = [load_trajectory(p) for p in list_trajectories(small_rope_model.parent / "source")]
    domain = load_dynamics_checkpoint(small_rope_model, None).domain

    def episode(env, models, tasks, problem, cfg, k):
        src = source[k % len(source)]
        n = 3 + k % 2
        states, actions = src["states"][k:k + n + 1], src["actions"][k:k + n]
        predicted = np.asarray(models.predict(states[:-1], actions), float)
        error = domain.distance(predicted, states[1:])
        contact = np.asarray(src["contact"][k:k + n], bool)
        traj = {"states": states, "actions": actions, "contact": contact, "planned_next": predicted,
                "model_next": predicted, "plan_error": error, "attempt": np.zeros(n, np.int64)}
        metrics = {"task": "slice", "success": False, "plans": 1, "plans_reaching_goal": 0,
                   "final_goal_distance": float(error[-1]), "transitions": n,
                   "contact_transitions": int(contact.sum()), "model_error": float(error.mean()),
                   "planning_seconds": 0.0, "sim_seconds": 0.0, "episode_seconds": 0.0,
                   "plan_records": []}
        return traj, metrics, []

    cfg = OnlineConfig(method="focus", scenario="source_rope", pretrained=str(small_rope_model),
                       iterations=2, episodes_per_iteration=1, dynamics_epochs=1, mde_epochs_initial=1,
                       mde_epochs=1, mde_crop_size=16, mde_crop_resolution=0.05, seed=5)
    root = tmp_path_factory.mktemp("steps")
    env = StepsEnvironment(domain)
    new = root / "new"
    OnlineRun(new, cfg, env=env)  # config.json written; no episode yet
    mp = pytest.MonkeyPatch()
    mp.setattr(loop, "online_episode", episode)
    mp.setitem(finetune._SCENE_GRIDS, "source_rope", None)  # the MDE without the scene's voxels
    # The scenario read and fingerprinted once (each run and resume does it several times,
    # here always of the same file): a run and its resume take about a second, not two.
    mp.setattr(registry, "load_any_scenario", functools.lru_cache(registry.load_any_scenario))
    fingerprints = {}
    original_fingerprint = integrity.scenario_fingerprint

    def fingerprint(scenario, seed):  # (the scenario object is the cached one)
        key = (id(scenario), seed)
        if key not in fingerprints:
            fingerprints[key] = original_fingerprint(scenario, seed)
        return dict(fingerprints[key])

    mp.setattr(integrity, "scenario_fingerprint", fingerprint)
    mp.setattr(domain_configs, "scenario_domain", functools.lru_cache(domain_configs.scenario_domain))
    reference = root / "reference"
    shutil.copytree(new, reference)

    def run(folder):
        return OnlineRun(folder, resume=True, env=env).run(progress=False)

    written = [p.relative_to(reference) for p in renames(mp, lambda: run(reference))]
    yield SimpleNamespace(new=new, reference=folder_content(reference), written=written, run=run,
                          root=root)
    mp.undo()


def assert_each_record_has_its_files(run_dir: Path) -> None:
    from focus_drake.runs.online.run_folder import (dynamics_path, episode_record_path, iteration_done,
                                                    mde_path)

    for k in range(2):
        if episode_record_path(run_dir, k).exists():
            assert (run_dir / "data" / f"traj_{k:06d}.npz").is_file(), k
            assert (run_dir / "plans" / f"plans_{k:06d}.npz").is_file(), k
    for it in range(2):
        if iteration_done(run_dir, it):
            assert dynamics_path(run_dir, it).is_file() and mde_path(run_dir, it).is_file(), it


def test_online_full_disk_at_every_write(online, monkeypatch):
    """ENOSPC at the k-th write of a run, every k: one line naming the file; no file of the
    failed step visible (none has its record: a record means all of its step's files), no
    temporary file; the resume ends with the uninterrupted run's files."""
    from focus_drake.runs.online.run_folder import unrecorded_outputs

    steps = [str(p) for p in online.written]
    assert steps[:6] == ["data/traj_000000.npz", "plans/plans_000000.npz", "episodes/episode_000000.json",
                         "models/dynamics_000.pt", "models/mde_000.pt", "iterations/iteration_000.json"]
    assert len(steps) == 2 * 3 + 2 * 3 + 3 * 3  # episodes, fine-tunes, tables (twice at the end)
    for k in range(1, len(steps) + 1):
        run_dir = online.root / f"enospc_{k}"
        shutil.copytree(online.new, run_dir)
        with monkeypatch.context() as m:
            inject_enospc(m, k)
            with pytest.raises(OutputPathError) as failed:
                online.run(run_dir)
        assert_one_enospc_line(failed.value, run_dir)
        assert f"cannot write {run_dir / steps[k - 1]}:" in str(failed.value)
        assert unrecorded_outputs(run_dir) == [] and temporaries(run_dir) == [], k
        assert_each_record_has_its_files(run_dir)
        online.run(run_dir)
        assert folder_content(run_dir) == online.reference, f"ENOSPC at write {k} ({steps[k - 1]})"
        shutil.rmtree(run_dir)


def test_online_kill_within_every_step(online, monkeypatch):
    """A kill at each rename that leaves an episode's or a fine-tune's step part-visible (after
    its first file, after its second: some of its files new, its record not): each record has
    all of its step's files; the resume rolls the rest back, redoes the step and ends with the
    uninterrupted run's files, no temporary file left."""
    import focus_drake.runs.online.loop as loop
    from focus_drake.runs.online.run_folder import unrecorded_outputs

    within = [j for j, p in enumerate(online.written, 1)
              if p.parts[0] in ("plans", "episodes", "iterations") or p.name.startswith("mde_")]
    assert len(within) == 2 * 2 + 2 * 2
    for j in within:
        run_dir = online.root / f"kill_{j}"
        shutil.copytree(online.new, run_dir)
        with monkeypatch.context() as m:
            inject_kill(m, j)
            with pytest.raises(Killed):
                online.run(run_dir)
        assert_each_record_has_its_files(run_dir)
        assert unrecorded_outputs(run_dir), j  # the step's first files, without its record
        assert temporaries(run_dir), j  # and the temporary files of the rest
        with monkeypatch.context() as m:  # when the resume redoes a step, they are gone
            seen = []
            for name in ("online_episode", "finetune_iteration"):
                def first_step(*args, _step=getattr(loop, name), **kwargs):
                    seen.append(unrecorded_outputs(run_dir))
                    return _step(*args, **kwargs)

                m.setattr(loop, name, first_step)
            online.run(run_dir)
        assert seen and seen[0] == [], (j, seen[0])
        assert temporaries(run_dir) == [] and unrecorded_outputs(run_dir) == [], j
        assert folder_content(run_dir) == online.reference, f"killed at rename {j} ({online.written[j - 1]})"
        shutil.rmtree(run_dir)


# ---------------------------------------------------------------------------------------
# collect: a trajectory and the manifest that counts it
# ---------------------------------------------------------------------------------------
class CollectEnvironment:
    """source_rope's scenario and domain with made-up motion (no simulation): what
    collect_dataset asks of an environment; deterministic in the random stream it is given."""

    settles = False

    def __init__(self):
        from focus_drake.domains.base import get_domain
        from focus_drake.domains.registry import load_any_scenario

        self.scenario = load_any_scenario("source_rope")
        self.domain = get_domain("rope")
        self.state = None

    def reset_random(self, rng):
        self.state = rng.normal(size=self.domain.state_dim)
        return self.state

    def sample_random_action(self, rng, previous=None):
        action = rng.normal(size=self.domain.action_dim) * 0.01
        return action, action

    def check_action(self, action):
        return True, ""

    def step(self, action):
        from focus_drake.env import Transition

        next_state = self.state + np.resize(action, self.domain.state_dim)
        tr = Transition(state=self.state, action=action, next_state=next_state,
                        contact=bool(action[0] > 0), feasible=True, reason="",
                        info={"tracking_error": float(abs(action[1]))})
        self.state = next_state
        return tr


# The manifest's fields that differ between two collections of the same data: package
# versions, the file hashes (of zip entries with their write times), the call's seconds.
COLLECT_SKIP = ("versions", "files", "seconds_this_call")


@pytest.fixture(scope="module")
def collecting(tmp_path_factory):
    """Three trajectories of two actions collected uninterrupted, and the files it wrote."""
    from focus_drake.runs.collect import collect_dataset

    env = CollectEnvironment()
    root = tmp_path_factory.mktemp("collect_steps")

    def collect(out, resume=False):
        return collect_dataset("source_rope", 3, out, seed=4, actions_per_trajectory=2, progress=False,
                               resume=resume, env=env)

    mp = pytest.MonkeyPatch()
    written = [p.relative_to(root / "reference") for p in renames(mp, lambda: collect(root / "reference"))]
    return SimpleNamespace(collect=collect, root=root, written=written, env=env,
                           reference=folder_content(root / "reference", skip=COLLECT_SKIP))


def assert_manifest_counts_the_files(out: Path, exactly: bool) -> None:
    """The manifest never counts a file that is not there; ``exactly``: it counts each one
    (after ENOSPC: a trajectory and its manifest replaced together, or neither)."""
    from focus_drake.data import list_trajectories, load_trajectory

    files = list_trajectories(out) if out.is_dir() else []
    for p in files:
        load_trajectory(p)  # whole, finite, of its shapes
    if (out / "manifest.json").exists():
        counted = json.loads((out / "manifest.json").read_text())["trajectories"]
        assert counted == len(files) if exactly else counted <= len(files), (counted, files)
    else:
        assert files == []


def assert_resumed_like_the_reference(collecting, out: Path) -> None:
    from focus_drake.data import load_dataset

    manifest = collecting.collect(out, resume=True)
    assert manifest["complete"] and manifest["trajectories"] == 3
    assert folder_content(out, skip=COLLECT_SKIP) == collecting.reference
    assert len(load_dataset(out)) == 3  # and the hashes in the manifest are those of the files
    assert temporaries(out) == []


def test_collect_full_disk_at_every_write(collecting, monkeypatch):
    """ENOSPC at the k-th write, every k: one line; the manifest counts exactly the trajectory
    files there (the failed one and its manifest update: neither); the resume ends with the
    uninterrupted collection's files."""
    steps = [str(p) for p in collecting.written]
    assert steps == ["scenario.yaml", "manifest.json", "traj_000000.npz", "manifest.json", "traj_000001.npz",
                     "manifest.json", "traj_000002.npz", "manifest.json", "manifest.json"]
    for k in range(1, len(steps) + 1):
        out = collecting.root / f"enospc_{k}"
        with monkeypatch.context() as m:
            inject_enospc(m, k)
            with pytest.raises(OutputPathError) as failed:
                collecting.collect(out)
        assert_one_enospc_line(failed.value, out)
        assert f"cannot write {out / steps[k - 1]}:" in str(failed.value)
        assert temporaries(out) == []
        assert_manifest_counts_the_files(out, exactly=True)
        assert_resumed_like_the_reference(collecting, out)


def test_collect_kill_at_every_rename(collecting, monkeypatch):
    """A kill at the j-th rename, every j: a trajectory may be there before the manifest
    counts it, never the other way round; the resume keeps that file (whole and of this
    collection's fingerprint: recounted from the files, not collected again: the same file,
    untouched) and ends with the uninterrupted collection's files."""
    for j in range(1, len(collecting.written) + 1):
        out = collecting.root / f"kill_{j}"
        with monkeypatch.context() as m:
            inject_kill(m, j)
            with pytest.raises(Killed):
                collecting.collect(out)
        assert_manifest_counts_the_files(out, exactly=False)
        # killed at a manifest's rename: the trajectory before it is there, not yet counted
        uncounted = collecting.written[j - 2] if j >= 2 and collecting.written[j - 1].name == "manifest.json" \
            else None
        # (a file written again is a new inode: the rename of another temporary file)
        kept = (out / uncounted).stat() if uncounted and uncounted.suffix == ".npz" else None
        assert_resumed_like_the_reference(collecting, out)
        if kept is not None:
            now = (out / uncounted).stat()
            assert (now.st_ino, now.st_mtime_ns) == (kept.st_ino, kept.st_mtime_ns), f"{uncounted} written again"


def test_collect_workers_only_simulate(collecting, monkeypatch):
    """With workers, each worker returns its trajectory's arrays and the parent writes the file
    and the manifest (one writer of the folder): a worker's job names no folder."""
    import focus_drake.runs.collect as collect

    monkeypatch.setattr(collect, "_WORKER_ENV", collecting.env)
    monkeypatch.setattr(collect, "_PARENT_PID", os.getppid())
    k, traj = collect._worker_collect((4, 1, 2, 5))
    assert k == 1
    with np.load(collecting.root / "reference" / "traj_000001.npz") as z:
        for name in ("states", "actions", "contact", "tracking_error"):
            np.testing.assert_array_equal(traj[name], z[name])


# ---------------------------------------------------------------------------------------
# data.staged_writes itself
# ---------------------------------------------------------------------------------------
def test_a_failed_rename_is_one_line_and_replaces_nothing_after_it(tmp_path, monkeypatch):
    """Renames in the order of the writes; an OS error at one is one line naming its file, the
    files after it keep their old content and no temporary file is left. Inside the block,
    pending_file gives a staged file's new content (collect hashes a trajectory from it)."""
    for name in "abc":
        (tmp_path / name).write_text("old")
    original = data._rename

    def rename(tmp, path):
        if Path(path).name == "b":
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        original(tmp, path)

    monkeypatch.setattr(data, "_rename", rename)
    with pytest.raises(OutputPathError) as failed:
        with data.staged_writes():
            for name in "abc":
                data.atomic_write_bytes(tmp_path / name, b"new")
            assert data.pending_file(tmp_path / "c").read_bytes() == b"new"
            assert (tmp_path / "c").read_text() == "old" and data.pending_file(tmp_path / "d") is None
    assert str(failed.value) == (f"cannot write {tmp_path / 'b'}: Input/output error (EIO); it was not replaced "
                                 "(every write is whole or not at all)")
    assert [(tmp_path / name).read_text() for name in "abc"] == ["new", "old", "old"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b", "c"]
    assert data.pending_file(tmp_path / "c") is None


def test_a_cache_written_during_a_step_is_not_part_of_it(tmp_path):
    """outside_stage: a cache (the voxel grid of a scene, built by the first fine-tune) is
    written at once and stays when the step fails."""
    from focus_drake.voxels.grid import VoxelGrid

    with pytest.raises(RuntimeError, match="the step failed"):
        with data.staged_writes():
            data.atomic_write_bytes(tmp_path / "output", b"new")
            VoxelGrid(np.zeros(3), 0.1, np.zeros((2, 2, 2), bool), "key").save(tmp_path / "cache.npz")
            assert (tmp_path / "cache.npz").is_file() and not (tmp_path / "output").exists()
            raise RuntimeError("the step failed")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache.npz"]
