"""One validation style for both domains' scenario files (focus_drake.config_checks): an unknown
field, a wrong type and a value out of range each give ONE line ``<file>: <field>: <what>``,
the same for the rope and the watering scenarios, from the loader and from the command line."""

from __future__ import annotations

import re

import pytest

from focus_drake.cli import main
from focus_drake.errors import ScenarioError
from focus_drake.runs.registry import load_any_scenario

WATER = "domain: water\n"
CASES = [
    # (domain, kind, YAML, the exact line after "<file>: ")
    ("rope", "unknown field", "rope: {lenght: 0.8}\n",
     "rope.lenght: unknown field (known fields: num_points, length, radius, mass, joint_damping, "
     "bending_stiffness, friction, collision_filter_neighbours)"),
    ("water", "unknown field", WATER + "container: {widht: 0.1}\n",
     "container.widht: unknown field (known fields: width, depth, height, wall_thickness, mass, "
     "initial_position, initial_angle, initial_jitter_xy)"),
    ("rope", "wrong type", "rope: {length: long}\n", "rope.length: expected float, got str 'long'"),
    ("water", "wrong type", WATER + "container: {width: wide}\n", "container.width: expected float, got str 'wide'"),
    ("rope", "wrong type", "rope: {num_points: 2.5}\n", "rope.num_points: expected int, got float 2.5"),
    ("water", "wrong type", WATER + "control: {ticks_per_action: 2.5}\n",
     "control.ticks_per_action: expected int, got float 2.5"),
    ("rope", "out of range", "rope: {length: -0.8}\n", "rope.length: must be > 0, got -0.8"),
    ("water", "out of range", WATER + "container: {width: -0.1}\n", "container.width: must be > 0, got -0.1"),
    ("rope", "out of range", "random_actions: {repeat_probability: 1.5}\n",
     "random_actions.repeat_probability: must be in [0, 1], got 1.5"),
    ("water", "out of range", WATER + "random_actions: {repeat_probability: 1.5}\n",
     "random_actions.repeat_probability: must be in [0, 1], got 1.5"),
    ("water", "out of range", WATER + "water: {splash_fraction: 2.0}\n",
     "water.splash_fraction: must be in [0, 1], got 2.0"),
    ("rope", "out of range", "random_actions: {actions_per_trajectory: 0}\n",
     "random_actions.actions_per_trajectory: must be in [1, 100000], got 0"),
    ("water", "out of range", WATER + "random_actions: {actions_per_trajectory: 0}\n",
     "random_actions.actions_per_trajectory: must be in [1, 100000], got 0"),
    ("rope", "out of range", "rope: {mass: 1e30}\n", "rope.mass: 1e+30 is out of range (|value| <= 1e+06)"),
    ("water", "out of range", WATER + "container: {mass: 1e30}\n",
     "container.mass: 1e+30 is out of range (|value| <= 1e+06)"),
    ("rope", "count", "grippers: {left_initial: [0, 1]}\n",
     "grippers.left_initial: expected 3 numbers [x, y, z], got [0.0, 1.0]"),
    ("water", "count", WATER + "target: {position: [0, 1]}\n",
     "target.position: expected 3 numbers [x, y, z], got [0.0, 1.0]"),
]


@pytest.mark.parametrize("domain, kind, text, line", CASES, ids=[f"{c[0]}-{c[1]}-{i}" for i, c in enumerate(CASES)])
def test_one_line_naming_the_file_and_field(tmp_path, capsys, domain, kind, text, line):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_any_scenario(path)
    assert str(info.value) == f"{path}: {line}"
    # The command line prints that line, and only it, with exit code 2.
    assert main(["view", "--scenario", str(path), "--record", str(tmp_path / "x.html")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.endswith(f"{path}: {line}\n"), err
    assert not (tmp_path / "x.html").exists()


def test_both_domains_use_the_same_checks():
    """The shape of every case: ``<file>: <dotted.field>: <what>`` (no "field '...'" wording)."""
    shape = re.compile(r"^[a-z_]+(\[\d+\])?(\.[a-z_]+(\[\d+\])?)*: (unknown field|expected|must be|\S+ is out of range)")
    for domain in ("rope", "water"):
        kinds = {c[1] for c in CASES if c[0] == domain}
        assert kinds == {"unknown field", "wrong type", "out of range", "count"}, domain
    for _, _, _, line in CASES:
        assert shape.match(line), line


def test_the_old_import_path_is_the_rope_scenario_module():
    import focus_drake.rope.scenario as new
    import focus_drake.scenario as old

    assert old is new and old.load_scenario("source_rope").rope.num_points == 25
