"""The shared YAML checks (focus_drake.checks.fields) without Drake: one line per error naming
the file and the dotted field, for an unknown field, a wrong type and a value out of range."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import pytest

from focus_drake.checks.fields import check_count, check_range, check_rule, check_types, yaml_number
from focus_drake.errors import InputError, ScenarioError


@dataclass
class Inner:
    size: float = 1.0
    count: int = 2


@dataclass
class Outer:
    name: str = "x"
    inner: Inner = field(default_factory=Inner)
    sizes: list[float] = field(default_factory=list)
    limit: Optional[float] = None
    extra: int | None = None
    flag: bool = False


@pytest.mark.parametrize("data, line", [
    ({"inner": {"sise": 1}}, "f.yaml: inner.sise: unknown field (known fields: size, count)"),
    ({"inner": {"size": "big"}}, "f.yaml: inner.size: expected float, got str 'big'"),
    ({"inner": {"count": 1.5}}, "f.yaml: inner.count: expected int, got float 1.5"),
    ({"inner": {"count": True}}, "f.yaml: inner.count: expected int, got bool True"),
    ({"flag": 1}, "f.yaml: flag: expected bool, got int 1"),
    ({"sizes": [1, "a"]}, "f.yaml: sizes[1]: expected float, got str 'a'"),
    ({"sizes": 3}, "f.yaml: sizes: expected a list, got 3"),
    ({"limit": float("nan")}, "f.yaml: limit: must be a finite number, got nan"),
    ({"extra": "3"}, "f.yaml: extra: expected int, got str '3'"),
    ({"inner": 3}, "f.yaml: inner: expected a mapping, got 3"),
])
def test_type_walk_names_the_field(data, line):
    with pytest.raises(ScenarioError) as info:
        check_types(Outer, data, "f.yaml")
    assert str(info.value) == line


def test_valid_data_passes_and_numbers_read_as_drake_does():
    check_types(Outer, {"inner": {"size": "2e-3", "count": 3}, "sizes": [1, 2.5], "limit": None, "extra": 4}, "f")
    assert yaml_number("2e-3") == 0.002 and yaml_number(True) is None and yaml_number("x") is None


@pytest.mark.parametrize("call, line", [
    (lambda: check_range(-0.8, "f", "a.b", low=0, low_open=True), "f: a.b: must be > 0, got -0.8"),
    (lambda: check_range(0, "f", "a", low=1), "f: a: must be >= 1, got 0"),
    (lambda: check_range(1.5, "f", "p", low=0, high=1), "f: p: must be in [0, 1], got 1.5"),
    (lambda: check_range(0, "f", "r", low=0, high=1.2, low_open=True), "f: r: must be in (0, 1.2], got 0"),
    (lambda: check_range(5, "f", "u", high=5, high_open=True), "f: u: must be < 5, got 5"),
    (lambda: check_rule(1.0, "f", "v", (0, True, 1, False), error=InputError), "f: v: must be in [0, 1), got 1.0"),
    (lambda: check_count([0.0, 1.0], 3, "f", "xyz", "numbers [x, y, z]"),
     "f: xyz: expected 3 numbers [x, y, z], got [0.0, 1.0]"),
])
def test_range_and_count_lines(call, line):
    with pytest.raises((ScenarioError, InputError)) as info:
        call()
    assert str(info.value) == line


def test_in_range_passes_and_the_error_class_is_the_callers():
    check_range(0.5, "f", "p", low=0, high=1)
    check_rule(None, "f", "p", (1, True, None))
    with pytest.raises(InputError):
        check_rule(0, "f", "n", (1, True, None), error=InputError)


def test_check_choice_is_one_line_naming_the_field_and_the_choices():
    from focus_drake.checks.fields import check_choice

    check_choice("inference_backend", "numba", ("numba", "numpy"))
    for value, shown in (("fast", "'fast'"), (["numba"], "['numba']"), (None, "None")):
        with pytest.raises(ValueError) as error:
            check_choice("inference_backend", value, ("numba", "numpy"))
        assert str(error.value) == f"inference_backend: {shown} is not one of numba, numpy"
    import numpy as np

    with pytest.raises(ValueError, match="is not one of"):  # no elementwise comparison
        check_choice("backend", np.array(["numba", "numpy"]), ("numba", "numpy"))
    with pytest.raises(ValueError, match="True is not one of 0, 1"):
        check_choice("level", True, (0, 1))
    with pytest.raises(InputError) as error:
        check_choice("executor", "slurm", ("local", "ray"), source="sweep.yaml", error=InputError)
    assert str(error.value) == "sweep.yaml: executor: 'slurm' is not one of local, ray"


def test_load_yaml_refuses_duplicate_keys_and_reads_the_rest_as_safe_load():
    import yaml

    from focus_drake.checks.fields import DuplicateKeyError, load_yaml

    text = "a: 1\nb: {c: [1, 2], d: x}\nbase: &r {k: 1}\nmerged: {<<: *r, j: 2}\n"
    assert load_yaml(text) == yaml.safe_load(text)
    for bad, line in (("a: 1\nb: 2\na: 3\n", "line 3: key 'a' given twice in one mapping (first on line 1)"),
                      ("r:\n  l: 1\n  l: 2\n", "line 3: key 'l' given twice in one mapping (first on line 2)"),
                      ("{a: 1, a: 2}", "line 1: key 'a' given twice in one mapping (first on line 1)")):
        with pytest.raises(DuplicateKeyError) as info:
            load_yaml(bad)
        assert str(info.value) == line and isinstance(info.value, yaml.YAMLError)
