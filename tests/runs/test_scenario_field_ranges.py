"""Every numeric field of both domains' scenario schemas has its range checked before any work:
the table of each domain (``FIELD_RULES``) names every numeric field the schema has, and a value
outside the range is ONE line ``<file>: <field>: must be ...`` from ``collect``, exit code 2,
with nothing written (no --out folder, no lock file)."""

from __future__ import annotations

import dataclasses
import typing

import pytest
import yaml

from focus_drake.cli import main
from focus_drake.paths import scenarios_dir
from focus_drake.rope.scenario import FIELD_RULES as ROPE_RULES
from focus_drake.rope.scenario import Scenario
from focus_drake.water.scenario import WateringScenario, _field_rules

WATER_RULES = _field_rules()
# The shipped scene each domain's cases start from: the one with every optional block (the
# rope's robot and tasks, the watering plant and tasks); the rope case adds an obstacle.
BASES = {"rope": "target_rope", "water": "target_watering"}


def numeric_fields(schema, prefix: str = "") -> dict:
    """``{dotted field: "int" | "float" | "list"}`` of a dataclass (or Drake config class),
    lists of blocks as ``name[].field``."""
    if dataclasses.is_dataclass(schema):
        hints = typing.get_type_hints(schema)
        items = [(f.name, hints[f.name]) for f in dataclasses.fields(schema)]
    else:
        items = [(f.name, f.type) for f in schema.__fields__]
    out = {}
    for name, hint in items:
        path = prefix + name
        if typing.get_origin(hint) in (typing.Union, getattr(__import__("types"), "UnionType", None)):
            hint = next(a for a in typing.get_args(hint) if a is not type(None))
        if typing.get_origin(hint) is list:
            item = typing.get_args(hint)[0]
            if dataclasses.is_dataclass(item):
                out.update(numeric_fields(item, f"{path}[]."))
            elif item in (int, float):
                out[path] = "list"
        elif dataclasses.is_dataclass(hint) or hasattr(hint, "__fields__"):
            out.update(numeric_fields(hint, f"{path}."))
        elif hint in (int, float):
            out[path] = hint.__name__
    return out


@pytest.mark.parametrize("schema, rules", [(Scenario, ROPE_RULES), (WateringScenario, WATER_RULES)],
                         ids=["rope", "water"])
def test_every_numeric_field_has_a_rule(schema, rules):
    fields = numeric_fields(schema)
    assert "plant_config.penetration_allowance" in fields or "water.viscosity" in fields
    assert sorted(set(fields) - set(rules)) == [], "numeric fields without a rule"
    assert sorted(set(rules) - set(fields)) == [], "rules of no field"


def _bad_value(rule, kind):
    """A value just outside ``rule`` (below its lower bound), or 1e30 for a field without a
    rule (only finite, bounded numbers are accepted)."""
    if rule is None:
        return 1e30
    low, inclusive = rule[0], rule[1]
    value = low - 1 if inclusive else low
    return float(value) if kind != "int" else int(value)


def _cases():
    out = []
    for domain, rules in (("rope", ROPE_RULES), ("water", WATER_RULES)):
        kinds = numeric_fields(Scenario if domain == "rope" else WateringScenario)
        out += [(domain, field, rules[field], kinds[field]) for field in sorted(rules)]
    return out


def _set(data: dict, field: str, value, kind: str) -> str:
    """Put ``value`` at ``field`` of the parsed YAML; returns the dotted path the error names."""
    parts = field.split(".")
    node, named = data, []
    for part in parts[:-1]:
        if part.endswith("[]"):
            items = node.setdefault(part[:-2], [])
            if not items:
                items.append({})
            node = items[0]
            named.append(f"{part[:-2]}[0]")
        else:
            node = node.setdefault(part, {})
            named.append(part)
    last = parts[-1]
    named.append(last)
    if kind == "list":
        items = list(node.get(last) or [0.0])
        items[0] = value
        node[last] = items
        return ".".join(named) + "[0]"
    node[last] = value
    return ".".join(named)


CASES = _cases()


@pytest.mark.parametrize("domain, field, rule, kind", CASES, ids=[f"{c[0]}-{c[1]}" for c in CASES])
def test_out_of_range_is_one_line_before_anything_is_written(tmp_path, capsys, domain, field, rule, kind):
    data = yaml.safe_load((scenarios_dir() / f"{BASES[domain]}.yaml").read_text())
    if domain == "rope":
        data["obstacles"] = [{"name": "box", "size": [0.1, 0.1, 0.1], "xyz": [2.0, 0.0, 0.0]}]
    value = _bad_value(rule, kind)
    named = _set(data, field, value, kind)
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "out"
    code = main(["collect", "--scenario", str(path), "--trajectories", "1", "--out", str(out)])
    err = capsys.readouterr().err
    if rule is None:
        what = "1e+30 is out of range (|value| <= 1e+06)"
    else:
        what = f"must be {_expected_bound(rule)}, got {value}"
    assert (code, err) == (2, f"focus-drake collect: {path}: {named}: {what}\n")
    assert not out.exists()


def _expected_bound(rule) -> str:
    low, low_inclusive, high = rule[:3]
    high_inclusive = rule[3] if len(rule) > 3 else True
    text = lambda v: str(v) if isinstance(v, int) else f"{v:g}"  # noqa: E731
    if high is None:
        return f"{'>=' if low_inclusive else '>'} {text(low)}"
    return f"in {'[' if low_inclusive else '('}{text(low)}, {text(high)}{']' if high_inclusive else ')'}"


def test_the_trial_cases(tmp_path, capsys):
    """The four the new-user trial hit (collect, plan and view): one line naming the field, no
    --out folder, no lock file, no manifest."""
    rope = (scenarios_dir() / "source_rope.yaml").read_text()
    robot = (scenarios_dir() / "target_rope.yaml").read_text()
    water = (scenarios_dir() / "source_watering.yaml").read_text()
    cases = [
        (rope.replace("contact_model: point", "contact_model: pointy"),
         "plant_config.contact_model: 'pointy' is not one of point, hydroelastic, hydroelastic_with_fallback"),
        (rope.replace("penetration_allowance: 0.002", "penetration_allowance: -1"),
         "plant_config.penetration_allowance: must be > 0, got -1.0"),
        (robot.replace("  speed: 0.1 ", "  speed: -0.1 "), "robot.speed: must be > 0, got -0.1"),
        (rope.replace("\nseed: 0\n", "\nseed: -1\n"), "seed: must be in [0, 4294967295], got -1"),
        (water.replace("\nseed: 0\n", "\nseed: -2\n"), "seed: must be in [0, 4294967295], got -2"),
    ]
    for i, (text, line) in enumerate(cases):
        assert text not in (rope, robot, water)  # the edit took
        path = tmp_path / f"s{i}.yaml"
        path.write_text(text)
        out = tmp_path / f"out{i}"
        for argv in (["collect", "--scenario", str(path), "--trajectories", "1", "--out", str(out)],
                     ["plan", "--scenario", str(path), "--record", str(out / "plan.html")],
                     ["view", "--scenario", str(path), "--record", str(out / "view.html")]):
            assert main(argv) == 2
            assert capsys.readouterr().err == f"focus-drake {argv[0]}: {path}: {line}\n"
            assert not out.exists()


def test_the_library_collect_refuses_before_creating_the_folder(tmp_path):
    from focus_drake.errors import ScenarioError
    from focus_drake.runs.collect import collect_dataset

    path = tmp_path / "s.yaml"
    path.write_text((scenarios_dir() / "source_rope.yaml").read_text().replace("\nseed: 0\n", "\nseed: -1\n"))
    with pytest.raises(ScenarioError, match=r"s.yaml: seed: must be in \[0, 4294967295\], got -1$"):
        collect_dataset(path, 1, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()
