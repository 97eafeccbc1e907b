"""A run's JSON records read back, checked: each a JSON object of UTF-8 text whose fields the
program reads back are of their type, else one ``RunError`` line naming the file and the field.

A run folder's records are the program's own files, but a hand edit, a truncated copy or a
foreign file there used to surface as a traceback wherever a field was read (issue 30: a
truncated ``iterations/iteration_001.json``, an episode file that is binary, a list or of a
mistyped field, a config.json that is not UTF-8), sometimes only after another episode had run
and ``metrics.csv`` had been rewritten. ``runs.online.run_folder.check_run_records`` reads
every record of a run (and checks that each recorded episode has its trajectory) before a
command works on the run: ``online --resume``, ``evaluate``, ``view --run``.

Part of the package :mod:`focus_drake.runs.online`."""

from __future__ import annotations

import json
from pathlib import Path

from focus_drake.checks.fields import load_json
from focus_drake.runs.online.config import RunError

_NUMBER = (int, float)
_OPTIONAL_NUMBER = (int, float, type(None))
# The fields of an episode record (episodes/episode_N.json, evaluation/eval_I_E.json) that the
# tables, the report and the sweep read back; other fields are kept as they are.
EPISODE_FIELDS = {
    "iteration": int, "success": bool, "transitions": int, "plans": int,
    "plans_reaching_goal": int, "model_error": _OPTIONAL_NUMBER, "data_used": _NUMBER,
    "planning_seconds": _OPTIONAL_NUMBER, "sim_seconds": _OPTIONAL_NUMBER,
    "episode_seconds": _OPTIONAL_NUMBER, "plan_records": list,
}
# Of an iteration record (iterations/iteration_N.json).
ITERATION_FIELDS = {
    "iteration": int, "transitions": int, "seconds": _NUMBER, "phi_steps_total": int,
    "fraction_below_gamma": _OPTIONAL_NUMBER, "dynamics": dict, "mde": dict,
}
_TYPE_NAMES = {int: "an integer", bool: "true or false", list: "a list", dict: "a mapping",
               _NUMBER: "a number", _OPTIONAL_NUMBER: "a number or null"}


def read_text(path: Path, what: str) -> str:
    """The text of a file the program wrote: ``RunError`` when it is not UTF-8."""
    data = Path(path).read_bytes()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise RunError(f"{path}: not the {what} focus-drake wrote (not UTF-8 text: byte "
                       f"0x{data[exc.start]:02x} at offset {exc.start}); restore it or remove "
                       "the run") from None


def read_record(path, what: str, schema: dict | None = None) -> dict:
    """The JSON object in ``path`` (the ``what``, for messages), its ``schema`` fields (name ->
    type or tuple of types; absent fields are allowed) checked; ``RunError`` naming the file."""
    path = Path(path)
    try:
        record = load_json(read_text(path, what))
    except json.JSONDecodeError as exc:
        raise RunError(f"corrupt {what} {path}: {exc}") from None
    if not isinstance(record, dict):
        raise RunError(f"{path}: expected a JSON object (the {what}), got {_kind(record)}")
    for field, types in (schema or {}).items():
        if field in record and not _is(record[field], types):
            raise RunError(f"{path}: field '{field}': expected {_TYPE_NAMES[types]}, got "
                           f"{_kind(record[field])} {_short(record[field])}")
    return record


def read_episode(path) -> dict:
    return read_record(path, "episode record", EPISODE_FIELDS)


def read_iteration(path) -> dict:
    return read_record(path, "iteration record", ITERATION_FIELDS)


def _is(value, types) -> bool:
    types = types if isinstance(types, tuple) else (types,)
    if isinstance(value, bool):  # JSON true is not a number here
        return bool in types
    return isinstance(value, types)


def _kind(value) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean",
            type(None): "null", int: "an integer", float: "a number"}.get(type(value), type(value).__name__)


def _short(value) -> str:
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."
