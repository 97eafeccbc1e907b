"""Data integrity: scenario fingerprints, finite arrays, consistent shapes.

Every trajectory file written by ``collect`` and by the online loop carries its scenario's
fingerprint and seed as three 0-d arrays::

    scenario_name   the scenario's ``name`` field
    scenario_hash   sha256 (first 16 hex digits) of the canonical scenario content: the typed
                    scenario dumped by Drake's yaml_dump_typed, parsed, and serialised as JSON
                    with sorted keys (so comments, key order, "2e-3" vs "0.002" do not matter)
    seed            the collection's (or run's) seed

Loading refuses a file whose fingerprint differs from its folder's manifest (or, without a
manifest, from the folder's other files), naming the file and the field. Files written before
fingerprints existed load with one warning line per folder.

Every floating-point array of a trajectory must be finite (NaN or Inf is refused naming the
file, the array and the index), except ``tracking_error`` and ``settle_seconds``, where NaN
means "not measured" (collect writes NaN for a transition whose environment did not report it,
e.g. ``settle_seconds`` in the watering scene, which has no settle).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from focus_drake.errors import DataError, warn

FINGERPRINT_FIELDS = ("scenario_name", "scenario_hash", "seed")
# Arrays in which NaN is a legitimate "not measured" marker.
NAN_ALLOWED = frozenset({"tracking_error", "settle_seconds"})
_WARNED: set = set()  # folders whose files without fingerprints were reported in this process


def scenario_hash(scenario) -> str:
    """Hash of the canonical content of a typed scenario (rope or watering)."""
    from focus_drake.checks.fields import load_yaml
    from focus_drake.checks.scenarios import scenario_to_yaml

    content = load_yaml(scenario_to_yaml(scenario))
    blob = json.dumps(content, sort_keys=True, separators=(",", ":"), default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def scenario_fingerprint(scenario, seed: int) -> dict:
    return {"scenario_name": str(scenario.name), "scenario_hash": scenario_hash(scenario),
            "seed": int(seed)}


def fingerprint_arrays(fingerprint: dict | None) -> dict:
    """The 0-d arrays stored in a trajectory file for ``fingerprint`` (None: none)."""
    if not fingerprint:
        return {}
    return {"scenario_name": np.array(str(fingerprint["scenario_name"])),
            "scenario_hash": np.array(str(fingerprint["scenario_hash"])),
            "seed": np.array(int(fingerprint["seed"]), dtype=np.int64)}


def fingerprint_of(traj: dict) -> dict | None:
    """The fingerprint stored in a loaded trajectory (None for files written before them)."""
    if not all(k in traj for k in FINGERPRINT_FIELDS):
        return None
    return {"scenario_name": str(traj["scenario_name"]), "scenario_hash": str(traj["scenario_hash"]),
            "seed": int(traj["seed"])}


def read_fingerprint(path) -> dict | None:
    """The fingerprint of a trajectory file, reading only those entries."""
    try:
        with np.load(path) as z:
            if not all(k in z.files for k in FINGERPRINT_FIELDS):
                return None
            return fingerprint_of({k: z[k] for k in FINGERPRINT_FIELDS})
    except Exception as exc:  # noqa: BLE001 - name the file whatever numpy raised
        raise DataError(f"cannot read trajectory file {path}: {exc}") from exc


def fingerprint_mismatch(path, got: dict, expected: dict, expected_from: str,
                         fields=FINGERPRINT_FIELDS) -> DataError | None:
    """A DataError naming the first differing field, or None."""
    for key in fields:
        if key in expected and got.get(key) != expected[key]:
            extra = ""
            if key == "scenario_hash":
                extra = (f" (scenario '{got.get('scenario_name')}' with other content than "
                         f"'{expected.get('scenario_name')}')")
            return DataError(f"{path}: field '{key}' is {got.get(key)!r} but {expected_from} says "
                             f"{expected[key]!r}{extra}; it belongs to another dataset")
    return None


def check_finite(path, arrays: dict) -> None:
    """Refuse NaN/Inf in any floating-point array, naming the file, array and index."""
    for key, value in arrays.items():
        value = np.asarray(value)
        if value.dtype.kind not in "fc" or key in NAN_ALLOWED:
            continue
        bad = ~np.isfinite(value)
        if bad.any():
            index = tuple(int(i) for i in np.argwhere(bad)[0])
            where = ", ".join(map(str, index))
            raise DataError(f"{path}: array '{key}' has a non-finite value ({value[index]}) at "
                            f"index [{where}] ({int(bad.sum())} non-finite in all)")


def check_shapes(path, traj: dict, state_dim: int | None = None, action_dim: int | None = None) -> None:
    """2-D states/actions of the expected widths (None: any), naming the file and array."""
    for key, width in (("states", state_dim), ("actions", action_dim)):
        shape = np.shape(traj[key])
        if len(shape) != 2 or (width is not None and shape[1] != width):
            need = f"(N, {width})" if width is not None else "2-D"
            raise DataError(f"{path}: array '{key}' has shape {shape}, expected {need}"
                            f"{' (a trajectory of another domain or scene?)' if width else ''}")


def check_folder(folder, paths, trajs: list[dict], manifest: dict) -> None:
    """Every trajectory of a dataset folder belongs to it: same fingerprint as the manifest (or,
    without one, as the folder's first fingerprinted file) and the same state/action widths."""
    folder = Path(folder)
    expected, expected_from = None, None
    if manifest.get("scenario_hash"):
        expected = {k: manifest.get(k) for k in FINGERPRINT_FIELDS}
        expected_from = f"{folder / 'manifest.json'}"
    widths = None
    legacy = 0
    for path, traj in zip(paths, trajs):
        check_shapes(path, traj)
        w = (np.shape(traj["states"])[1], np.shape(traj["actions"])[1])
        if widths is None:
            widths = (w, path)
        elif w != widths[0]:
            raise DataError(f"{path}: arrays 'states'/'actions' are {w[0]}/{w[1]} wide but "
                            f"{widths[1].name} has {widths[0][0]}/{widths[0][1]} (files of another "
                            f"domain or scene in one folder)")
        fp = fingerprint_of(traj)
        if fp is None:
            legacy += 1
            continue
        if expected is None:
            expected, expected_from = fp, f"{path.name} (the folder's first trajectory)"
            continue
        err = fingerprint_mismatch(path, fp, expected, expected_from)
        if err is not None:
            raise err
    if legacy and folder.resolve() not in _WARNED:  # once per folder (checked, then loaded)
        _WARNED.add(folder.resolve())
        warn(f"{legacy} of {len(paths)} trajectory files in {folder} carry no scenario fingerprint "
             f"(written before fingerprints); they are assumed to belong to this dataset")
