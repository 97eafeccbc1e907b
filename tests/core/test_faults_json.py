"""JSON the project wrote is read back with a key given twice refused (issue 30 item 4).

``json.loads`` keeps the last value of a duplicated key: a hand-edited manifest.json or
config.json with a second ``"seed"`` silently changed what a resumed command did. Every reader
of the package's JSON files goes through focus_drake.checks.fields.load_json.
"""

from __future__ import annotations

import ast
import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from focus_drake.checks.fields import DuplicateJSONKeyError, load_json
from focus_drake.data import load_transitions, read_manifest, save_trajectory
from focus_drake.errors import DataError

PACKAGE = Path(__file__).resolve().parents[2] / "focus_drake"


def test_a_key_given_twice_is_refused_at_any_depth():
    assert load_json('{"a": 1, "b": {"c": [1, {"d": 2}]}}') == {"a": 1, "b": {"c": [1, {"d": 2}]}}
    for text, key in (('{"seed": 0, "seed": 5}', "seed"), ('{"config": {"lr": 1, "lr": 2}}', "lr"),
                      ('[{"x": 1}, {"y": 1, "y": 1}]', "y")):
        with pytest.raises(DuplicateJSONKeyError, match=f"key '{key}' given twice in one object"):
            load_json(text)
    # A JSONDecodeError, as every reader's "corrupt file" handling expects; it survives pickling
    # (errors of worker processes cross a pipe).
    err = pytest.raises(json.JSONDecodeError, load_json, '{"a": 1, "a": 1}').value
    again = pickle.loads(pickle.dumps(err))
    assert str(again) == str(err) == "key 'a' given twice in one object"


def test_a_manifest_with_a_key_given_twice_is_refused_naming_it(tmp_path):
    save_trajectory(tmp_path, 0, np.zeros((3, 2)), np.zeros((2, 1)), np.zeros(2, bool))
    (tmp_path / "manifest.json").write_text('{"seed": 0, "domain": "rope", "seed": 7}')
    for read in (read_manifest, load_transitions):
        with pytest.raises(DataError, match=r"manifest.json: key 'seed' given twice in one object"):
            read(tmp_path)


def test_no_module_reads_json_with_json_loads():
    """Every json.loads / json.load of the package is checks.fields.load_json's own."""
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr in ("loads", "load") and isinstance(node.func.value, ast.Name)
                    and node.func.value.id == "json"):
                arg = node.args[0] if node.args else None
                # json.loads(json.dumps(x)): a round trip of the program's own object, not a file
                dumps = (isinstance(arg, ast.Call) and isinstance(arg.func, ast.Attribute)
                         and arg.func.attr == "dumps")
                if not dumps:
                    found.append(f"{path.relative_to(PACKAGE.parent)}:{node.lineno}")
    others = [f for f in found if not f.startswith("focus_drake/checks/fields.py:")]
    assert others == [] and len(found) == 1, found
