"""Transition datasets on disk: one ``.npz`` file per trajectory (or episode) plus a manifest.

Layout of a dataset folder::

    manifest.json              scenario, seed, package versions, counts (rewritten atomically)
    traj_000000.npz            one trajectory: see TRAJECTORY_FIELDS
    traj_000001.npz
    ...

Each trajectory file is readable with numpy alone (``np.load(path)``) and holds

* ``states``   (T+1, S) float64: the state before each action and after the last one,
* ``actions``  (T, A) float64: the actions executed,
* ``contact``  (T,) bool: the rope (or container) touched something other than its holders
  at any time during the transition (the "distracting" label; False = free space, D_ST),
* optionally more per-transition arrays of length T (for example ``feasible``, ``error``);
  rope datasets have ``tracking_error`` (m), ``settle_seconds`` (simulated seconds of the
  settle after each motion, see docs/physics.md) and ``settle_capped`` (bool: the settle hit
  ``settle_time_max`` before the rope was at rest).

Files are written to a temporary name and renamed, so a crash never leaves a half-written
trajectory; an interrupted collection keeps every finished file and can resume after it.

A dataset is verified before anything trains on it: refused, in one line, are a folder another process holds (a running ``collect``: its lock), a manifest that
says ``complete: false``, trajectory files that are not exactly ``traj_000000`` to
``traj_{n-1}`` for the manifest's count ``n`` (one missing, one copied in), a file whose sha256
differs from the one the manifest recorded when the collection completed (``files``), and two
trajectories of the same content (states and actions; a copied-and-renamed file, or one folder
given twice). A folder without a manifest (trajectories saved from Python) is checked for
duplicates only; a manifest written before ``files`` existed is not checked for hashes. The
lock, ``complete`` and the count (:func:`verify_dataset`) are checked by the command-line checks
of ``pretrain``, ``adapt`` and ``validate`` before any work; everything when the files are
loaded, before training (:func:`load_dataset`, :func:`load_transitions`).
"""

from __future__ import annotations

import json
import os
import re
import tempfile
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from focus_drake.checks.fields import load_json
from focus_drake.errors import DataError, MissingInputError, OutputPathError, UserError
from focus_drake.checks.integrity import check_finite, check_folder, fingerprint_arrays, read_fingerprint

TRAJECTORY_FIELDS = ("states", "actions", "contact")
# mkstemp creates 0600 files; datasets are meant to be shared like any other file.
_UMASK = os.umask(0)
os.umask(_UMASK)
_FILE_MODE = 0o666 & ~_UMASK
_TRAJ_RE = re.compile(r"^traj_(\d{6})\.npz$")


# The writes of a step that replace their files together (staged_writes); None: at once.
_STAGE = threading.local()


@contextmanager
def staged_writes():
    """Every atomic write inside the block goes to its temporary file, and the files are
    replaced together when the block ends without an error; on an error none is, and the
    temporary files are removed. So a command that fails (a full disk while writing the last
    figure) has not replaced any of its outputs: pretrain's checkpoint, history and loss
    figure are one step, and so are an online episode's trajectory, plans and record, a
    fine-tune's checkpoints and iteration record, and a collected trajectory with the manifest
    that counts it.

    The files are replaced in the order they were written, so the step's last write is the
    last to become visible: each step writes its marker last (pretrain its checkpoint, an
    episode its record, a fine-tune its iteration record, collect the manifest), and a kill
    between two renames leaves some new files without their marker, which the step's resume
    does not trust (it rolls them back or redoes them). A rename that fails (an OS error) is
    one line naming its file; the files after it are not replaced and their temporary files
    are removed (also on Ctrl-C; a kill leaves them to the next run's
    :func:`remove_stale_temporaries`). Nested blocks join the outer one."""
    outer = getattr(_STAGE, "pending", None)
    if outer is not None:
        yield
        return
    _STAGE.pending = pending = []
    try:
        yield
    except BaseException:
        for tmp, _ in pending:
            _remove(tmp)
        raise
    finally:
        _STAGE.pending = None
    for i, (tmp, path) in enumerate(pending):
        try:
            _rename(tmp, path)
        except BaseException as exc:  # (a Ctrl-C too: the rest is not replaced, nothing left)
            for later, _ in pending[i:]:
                _remove(later)
            if isinstance(exc, OSError) and not isinstance(exc, UserError):
                raise write_error(path, exc) from exc
            raise


@contextmanager
def outside_stage():
    """Writes inside the block are not part of the current :func:`staged_writes` step: each is
    replaced at once, as without a stage. For caches written while a step runs (the scene's
    voxel grid, the kernels' warm stamps): not an output of the step, valid whether or not the
    step ends well."""
    outer = getattr(_STAGE, "pending", None)
    _STAGE.pending = None
    try:
        yield
    finally:
        _STAGE.pending = outer


def pending_file(path) -> Path | None:
    """The temporary file that holds ``path``'s new content in the current
    :func:`staged_writes` block (None: no write of ``path`` is pending): what the file will be
    when the block ends, to read before it is replaced (collect hashes a trajectory for the
    manifest that is replaced with it)."""
    for tmp, target in getattr(_STAGE, "pending", None) or []:
        if Path(target) == Path(path):
            return Path(tmp)
    return None


# The names mkstemp gives the temporary files of the atomic writes: ``.NAME.XXXXXXXX.tmp``
# (atomic_write_bytes) and ``.STEM.XXXXXXXX.npz`` (atomic_save_npz).
_TEMPORARY_RE = re.compile(r"^\.(.+)\.[A-Za-z0-9_]{8}\.(tmp|npz)$")


def is_temporary_name(name: str) -> bool:
    """``name`` is that of an atomic write's temporary file."""
    return bool(_TEMPORARY_RE.match(name))


def temporary_target(name: str) -> str | None:
    """The name of the file an atomic write's temporary file ``name`` was to replace
    (``.manifest.json.ab12cd34.tmp`` -> ``manifest.json``, ``.traj_000003.ab12cd34.npz`` ->
    ``traj_000003.npz``); None if ``name`` is not one."""
    m = _TEMPORARY_RE.match(name)
    if m is None:
        return None
    return m.group(1) if m.group(2) == "tmp" else f"{m.group(1)}.npz"


def remove_stale_temporaries(folder, subfolders=(".",), targets=None) -> list[Path]:
    """Remove the temporary files of atomic writes that a kill -9, an OOM kill or a power cut
    left behind in ``folder`` (and its ``subfolders``); returns them. Only while holding the
    folder's lock (focus_drake.locks.FolderLock): no other process writes there then, so every
    such file is a dead write's (issue 30: they were never cleaned). ``targets(name) -> bool``
    limits it to the temporary files of those names (:func:`temporary_target`)."""
    removed = []
    for sub in subfolders:
        d = Path(folder) / sub
        if not d.is_dir():
            continue
        for path in d.iterdir():
            target = temporary_target(path.name)
            if target is None or (targets is not None and not targets(target)):
                continue
            if path.is_file() and not path.is_symlink():
                _remove(path)
                removed.append(path)
    return removed


def _remove(tmp) -> None:
    try:
        os.unlink(tmp)
    except OSError:
        pass


def write_error(path, exc: OSError) -> OutputPathError:
    """One line for an OS error while writing ``path``: the file, the errno's meaning and name
    (``No space left on device (ENOSPC)``), and that the file was not replaced."""
    import errno as errnos

    code = getattr(exc, "errno", None)
    meaning = os.strerror(code) if code else str(exc)
    name = errnos.errorcode.get(code, "") if code else ""
    err = OutputPathError(f"cannot write {path}: {meaning}{f' ({name})' if name else ''}; it was "
                          "not replaced (every write is whole or not at all)")
    err.errno = code
    return err


def _rename(tmp, path) -> None:
    os.replace(tmp, path)


def _finish(tmp: str, path: Path) -> None:
    os.chmod(tmp, _FILE_MODE)
    pending = getattr(_STAGE, "pending", None)
    if pending is None:
        _rename(tmp, path)
    else:
        pending.append((tmp, path))


def _write_temporary(path: Path, fill, npz: bool = False) -> str:
    """The one low-level writer of the atomic writes: a temporary file next to ``path``
    (``.NAME.XXXXXXXX.tmp``, or ``.STEM.XXXXXXXX.npz`` for ``np.savez``) that ``fill(fd, tmp)``
    fills (and closes), synced to disk; returns its name. An error leaves no temporary file.
    (The fault tests make it fail at the k-th write of a step.)"""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem if npz else path.name}.",
                               suffix=".npz" if npz else ".tmp")
    try:
        fill(fd, tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
    except BaseException:
        _remove(tmp)
        raise
    return tmp


def _atomic_write(path, fill, npz: bool = False) -> None:
    """Write ``path`` through :func:`_write_temporary`, then rename it into place (or stage the
    rename); an OS error is one line naming ``path`` (:func:`write_error`)."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = _write_temporary(path, fill, npz)
        try:
            _finish(tmp, path)
        except BaseException:
            if not _staged(tmp):
                _remove(tmp)
            raise
    except OSError as exc:
        if isinstance(exc, UserError):
            raise
        raise write_error(path, exc) from exc


def atomic_write_bytes(path: Path, data: bytes) -> None:
    def fill(fd, _tmp):
        with os.fdopen(fd, "wb") as f:
            f.write(data)

    _atomic_write(path, fill)


def _staged(tmp) -> bool:
    return any(t == tmp for t, _ in (getattr(_STAGE, "pending", None) or []))


def atomic_write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n").encode())


def atomic_save_npz(path: Path, **arrays) -> None:
    """``np.savez`` to a temporary file in the same folder, then an atomic rename."""
    def fill(fd, tmp):
        os.close(fd)
        np.savez(tmp, **arrays)

    _atomic_write(path, fill, npz=True)


def save_figure(fig, path, dpi: int) -> Path:
    """A matplotlib figure written atomically (and staged with the step's other outputs)."""
    import io

    buffer = io.BytesIO()
    fig.savefig(buffer, dpi=dpi, format=Path(path).suffix.lstrip(".") or "png")
    atomic_write_bytes(Path(path), buffer.getvalue())
    return Path(path)


def trajectory_path(folder: Path, index: int) -> Path:
    return Path(folder) / f"traj_{index:06d}.npz"


def list_trajectories(folder: Path) -> list[Path]:
    """The finished trajectory files of a dataset, in index order."""
    folder = Path(folder)
    if not folder.is_dir():
        raise MissingInputError(f"dataset folder not found: {folder}")
    found = sorted((int(m.group(1)), p) for p in folder.iterdir() if (m := _TRAJ_RE.match(p.name)))
    return [p for _, p in found]


def save_trajectory(folder: Path, index: int, states, actions, contact, fingerprint: dict | None = None,
                    **extra) -> Path:
    """Write trajectory ``index``; ``fingerprint`` (focus_drake.checks.integrity.scenario_fingerprint)
    is stored with it as the 0-d arrays scenario_name, scenario_hash and seed."""
    states = np.asarray(states, dtype=float)
    actions = np.asarray(actions, dtype=float)
    contact = np.asarray(contact, dtype=bool)
    t = actions.shape[0]
    if states.shape[0] != t + 1 or contact.shape[0] != t:
        raise ValueError(
            f"trajectory shapes disagree: states {states.shape}, actions {actions.shape}, "
            f"contact {contact.shape} (need T+1, T, T)"
        )
    for key, value in extra.items():
        if np.asarray(value).shape[:1] != (t,):
            raise ValueError(f"extra field '{key}' must have length {t}")
    path = trajectory_path(folder, index)
    atomic_save_npz(path, states=states, actions=actions, contact=contact, **extra,
                    **fingerprint_arrays(fingerprint))
    return path


def read_npz(path: Path, what: str) -> dict[str, np.ndarray]:
    """Every array of an .npz file; an unreadable file is a DataError naming it as ``what``."""
    try:
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    except Exception as exc:  # noqa: BLE001 - name the file whatever numpy raised
        raise DataError(f"cannot read {what} {path}: {exc}") from exc


def load_trajectory(path: Path) -> dict[str, np.ndarray]:
    path = Path(path)
    out = read_npz(path, "trajectory file")
    missing = [k for k in TRAJECTORY_FIELDS if k not in out]
    if missing:
        raise DataError(f"trajectory file {path} lacks {missing}")
    check_finite(path, out)
    return out


@dataclass
class Transitions:
    """Flat arrays of transitions (s, a, s') gathered from trajectory files.

    ``trajectory`` and ``step`` say where each transition came from, so that contiguous
    segments can be rebuilt for multi-step (open-loop rollout) training.
    """

    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray
    contact: np.ndarray
    trajectory: np.ndarray
    step: np.ndarray
    extra: dict

    def __len__(self) -> int:
        return int(self.states.shape[0])

    def subset(self, mask_or_index) -> "Transitions":
        idx = np.asarray(mask_or_index)
        return Transitions(
            self.states[idx], self.actions[idx], self.next_states[idx], self.contact[idx],
            self.trajectory[idx], self.step[idx], {k: v[idx] for k, v in self.extra.items()},
        )

    @staticmethod
    def concatenate(parts: list["Transitions"]) -> "Transitions":
        parts = [p for p in parts if len(p)]
        if not parts:
            raise ValueError("no transitions to concatenate")
        keys = set(parts[0].extra).intersection(*[p.extra for p in parts])
        return Transitions(
            *(np.concatenate([getattr(p, f) for p in parts]) for f in
              ("states", "actions", "next_states", "contact", "trajectory", "step")),
            {k: np.concatenate([p.extra[k] for p in parts]) for k in keys},
        )


def trajectories_to_transitions(trajs: list[dict], first_index: int = 0) -> Transitions:
    parts = []
    for i, tr in enumerate(trajs):
        t = tr["actions"].shape[0]
        if t == 0:
            continue
        extra = {k: v for k, v in tr.items() if k not in TRAJECTORY_FIELDS and np.ndim(v) >= 1
                 and v.shape[0] == t}
        parts.append(Transitions(
            tr["states"][:-1], tr["actions"], tr["states"][1:], tr["contact"].astype(bool),
            np.full(t, first_index + i), np.arange(t), extra,
        ))
    return Transitions.concatenate(parts)


def load_transitions(folder: Path, seen: dict | None = None) -> Transitions:
    """Every transition of a verified dataset folder (:func:`verify_dataset`; raises naming the
    folder if it has none). ``seen``: content hashes of trajectories loaded before (other
    folders of the same training set), to refuse a trajectory given twice across folders."""
    return trajectories_to_transitions(load_dataset(folder, seen=seen))


def load_dataset(folder, label: str | None = None, seen: dict | None = None) -> list[dict]:
    """The trajectories of a dataset folder, every check of the module docstring passed, in this
    order: :func:`verify_dataset` (lock, completeness, count), each file's arrays (required,
    finite), the folder's fingerprints and widths, the files' hashes, copies. Content checks
    come before the hash and the copy checks, since their lines name the array, the index or the
    field (a hash only says that a file changed). ``label``: how lines name the folder."""
    paths = verify_dataset(folder, label)
    if not paths:
        raise MissingInputError(f"no trajectory files (traj_*.npz) in {folder}")
    trajs = [load_trajectory(p) for p in paths]
    manifest = read_manifest(folder)
    check_folder(folder, paths, trajs, manifest)
    check_hashes(folder, paths, manifest)
    refuse_duplicates(paths, trajs, {} if seen is None else seen)
    return trajs


def file_sha256(path) -> str:
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def content_hash(traj: dict) -> str:
    """What a trajectory is: its states and actions (not the file's bytes, which hold the zip
    entries' times)."""
    import hashlib

    digest = hashlib.sha256()
    for key in ("states", "actions"):
        value = np.ascontiguousarray(traj[key], dtype=np.float64)
        digest.update(str(value.shape).encode())
        digest.update(value.tobytes())
    return digest.hexdigest()


def refuse_duplicates(paths, trajs, seen: dict) -> None:
    """DataError naming both files when two trajectories have the same content (``seen``:
    hash -> path of those before, updated)."""
    for path, traj in zip(paths, trajs):
        if np.ndim(traj["actions"]) < 1 or np.shape(traj["actions"])[0] == 0:
            continue  # (an empty or mistyped trajectory: nothing to train on twice)
        key = content_hash(traj)
        if key in seen:
            raise DataError(f"{path}: the same trajectory as {seen[key]} (equal states and actions: a "
                            "copy); remove it, or give each dataset folder once")
        seen[key] = path


def verify_dataset(folder, label: str | None = None) -> list[Path]:
    """The trajectory files of a dataset that is whole and nobody is writing (module docstring;
    DataError or FolderLockedError naming ``label``, default the folder); the files' hashes are
    :func:`check_hashes`'s, after their content is checked."""
    from focus_drake.locks import FolderLockedError, lock_holder

    folder = Path(folder)
    label = label or str(folder)
    paths = list_trajectories(folder)
    holder = lock_holder(folder)
    if holder is not None:
        who = f"PID {holder}" if holder > 0 else "another process"
        raise FolderLockedError(f"{label}: is being written by {who} (a collection in progress); wait "
                                "for it to finish: a dataset is read once it is complete")
    manifest = read_manifest(folder)
    if not manifest:
        return paths
    where = folder / "manifest.json"
    if manifest.get("complete") is False:
        raise DataError(f"{label}: an incomplete collection ({where}: complete false, "
                        f"{manifest.get('trajectories')} of {manifest.get('requested_trajectories')} "
                        f"trajectories); finish it with focus-drake collect --out {folder} --resume "
                        "(its settings)")
    count = manifest.get("trajectories")
    if isinstance(count, int) and not isinstance(count, bool):
        names = {p.name for p in paths}
        expected = {trajectory_path(folder, k).name for k in range(count)}
        missing, extra = sorted(expected - names), sorted(names - expected)
        if missing:
            raise DataError(f"{label}: {missing[0]} is missing ({len(missing)} of the {count} "
                            f"trajectories {where} counts); the dataset is not whole")
        if extra:
            raise DataError(f"{label}: {extra[0]} is not one of the {count} trajectories {where} counts "
                            f"(traj_000000 to {trajectory_path(folder, count - 1).stem}); a file "
                            "copied in? remove it")
    return paths


def check_hashes(folder, paths, manifest: dict) -> None:
    """Each file's sha256 the one its manifest recorded when the collection completed
    (``files``; a manifest without it: not checked)."""
    recorded = manifest.get("files")
    if isinstance(recorded, dict):
        for path in paths:
            if path.name in recorded and file_sha256(path) != recorded[path.name]:
                raise DataError(f"{path}: its content is not the one collected (sha256 differs from "
                                f"{Path(folder) / 'manifest.json'} field 'files'); collect it again")


def read_manifest(folder: Path) -> dict:
    path = Path(folder) / "manifest.json"
    if not path.exists():
        return {}
    try:
        manifest = load_json(path.read_text())
    except (ValueError, OSError) as exc:  # JSONDecodeError, UnicodeDecodeError
        raise DataError(f"corrupt manifest {path}: {exc}") from exc
    if not isinstance(manifest, dict):
        raise DataError(f"corrupt manifest {path}: expected a JSON object, got {type(manifest).__name__}")
    for field, types in MANIFEST_FIELDS.items():
        value = manifest.get(field)
        if value is not None and (not isinstance(value, types) or isinstance(value, bool) and bool not in types):
            raise DataError(f"{path}: field '{field}': expected {_MANIFEST_TYPE_NAMES[types]}, got "
                            f"{type(value).__name__} {json.dumps(value)[:40]}; not the manifest "
                            "collect wrote (collect the dataset again)")
    return manifest


# The fields of manifest.json that are read back, by type (absent or null: not recorded, as
# in older manifests). A hand edit of another type was a traceback where it was read (issue 30:
# "scenario_yaml": 5 in collect --resume, "domain_parameters": "x" in pretrain).
MANIFEST_FIELDS = {
    "complete": (bool,), "domain": (str,), "domain_parameters": (dict,), "scenario": (str,),
    "scenario_name": (str,), "scenario_yaml": (str,), "scenario_hash": (str,), "seed": (int,),
    "actions_per_trajectory": (int,), "trajectories": (int,), "requested_trajectories": (int,),
    "transitions": (int,), "contact_transitions": (int,), "files": (dict,), "versions": (dict,),
}
_MANIFEST_TYPE_NAMES = {(bool,): "true or false", (str,): "a string", (dict,): "a mapping",
                        (int,): "an integer"}


def package_versions() -> dict[str, str]:
    from importlib import metadata

    out = {}
    for name in ("focus_drake", "drake", "torch", "numpy", "pin", "trimesh"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def dataset_scenario(folder) -> tuple[str | None, str]:
    """The scenario name a dataset folder was collected in and where that is recorded: its
    manifest's ``scenario_name``, else the fingerprint of its first trajectory file, else
    the ``scenario`` field of older manifests (what was typed at collection: a shipped name
    or a YAML path), resolved to the name of the scenario it loads; (None, "") when none
    records one, or when that older field no longer loads (a moved or edited file: not a
    reason to refuse the data)."""
    from focus_drake.domains.registry import load_any_scenario

    manifest = read_manifest(folder)
    if manifest.get("scenario_name"):
        return str(manifest["scenario_name"]), "manifest.json"
    files = list_trajectories(folder)
    fp = read_fingerprint(files[0]) if files else None
    if fp is not None:
        return fp["scenario_name"], Path(files[0]).name
    legacy = manifest.get("scenario")
    if legacy:
        try:
            return (str(load_any_scenario(str(legacy)).name),
                    f"manifest.json field 'scenario': {legacy}")
        except (UserError, OSError, ValueError):
            return None, ""
    return None, ""


# What a folder holds, by the files each kind always has from its start: a dataset its
# manifest.json (or trajectory files), an online run its config.json and iterations/, a demo
# its demo.json (focus_drake.commands.demo).
FOLDER_KINDS = {"dataset": "manifest.json", "online run": "config.json, iterations/", "demo": "demo.json"}


def folder_kind(folder) -> str | None:
    """``"dataset"``, ``"online run"``, ``"demo"`` or None (a new, empty or other folder)."""
    folder = Path(folder)
    if not folder.is_dir():
        return None
    if (folder / "demo.json").is_file():
        return "demo"
    if (folder / "config.json").is_file() and (folder / "iterations").is_dir():
        return "online run"
    if (folder / "manifest.json").is_file() or list_trajectories(folder):
        return "dataset"
    return None


def check_folder_kind(folder, wanted: str, name: str) -> None:
    """Refuse to write a ``wanted`` into a folder that holds another kind (ExistingOutputError,
    one line; ``name``: the flag, e.g. ``--out``). ``wanted`` is a FOLDER_KINDS key, or the name
    of a folder of neither kind ("sweep root", "validation run"), which refuses both."""
    from focus_drake.errors import ExistingOutputError

    kind = folder_kind(folder)
    if kind is not None and kind != wanted:
        raise ExistingOutputError(f"{name} {folder}: holds {_article(kind)} ({FOLDER_KINDS[kind]}), "
                                  f"not {_article(wanted)}; give the {wanted} a folder of its own")


def _article(kind: str) -> str:
    return f"{'an' if kind[0] in 'aeiou' else 'a'} {kind}"
