"""One validation style for both domains' scenario files (focus_drake.checks.fields): an unknown
field, a wrong type and a value out of range each give ONE line ``<file>: <field>: <what>``,
the same for the rope and the watering scenarios, from the loader and from the command line."""

from __future__ import annotations

import re

import pytest

from focus_drake.cli import main
from focus_drake.errors import ScenarioError
from focus_drake.domains.registry import load_any_scenario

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
    import focus_drake.rope.scenario as old

    assert old is new and old.load_scenario("source_rope").rope.num_points == 25


def test_a_yaml_syntax_error_is_one_line_with_its_place(tmp_path, capsys):
    """A tab where YAML allows none, or an unclosed bracket: one line naming the file, the line and
    column, and what is wrong (not PyYAML's quoted source lines and carets, which held the tab)."""
    from focus_drake.paths import scenarios_dir

    lines = (scenarios_dir() / "source_rope.yaml").read_text().splitlines()
    seed = lines.index("seed: 0")
    tabbed = lines[:seed] + ["seed:\t0"] + lines[seed + 1:]
    unclosed = lines[:seed] + ["seed: [0, 1", "other: 2"] + lines[seed + 1:]
    for text, words in (
            (tabbed, f"line {seed + 1}, column 6: found character '\\t' that cannot start any token "
                     "(while scanning for the next token)"),
            (unclosed, f"line {seed + 2}, column 6: expected ',' or ']', but got ':' "
                       f"(while parsing a flow sequence at line {seed + 1}, column 7)")):
        path = tmp_path / "bad.yaml"
        path.write_text("\n".join(text) + "\n")
        out = tmp_path / "out"
        assert main(["collect", "--scenario", str(path), "--trajectories", "1", "--out", str(out)]) == 2
        assert capsys.readouterr().err == f"focus-drake collect: {path}: not valid YAML: {words}\n"
        assert not out.exists()


def test_a_duplicate_key_is_refused_naming_file_key_and_line(tmp_path, capsys):
    """A key given twice (top level or nested) is one line naming the file, the key and both
    lines, before anything is written (PyYAML and Drake would keep the last value)."""
    from focus_drake.paths import scenarios_dir

    lines = (scenarios_dir() / "source_rope.yaml").read_text().splitlines()
    seed_line = lines.index("seed: 0") + 1
    length_line = next(i for i, t in enumerate(lines) if t.startswith("  length:")) + 1
    for text, key, first, second in (
            ("\n".join(lines + ["seed: 3"]) + "\n", "seed", seed_line, len(lines) + 1),
            ("\n".join(lines[:length_line] + ["  length: 0.5"] + lines[length_line:]) + "\n", "length",
             length_line, length_line + 1)):
        path = tmp_path / "dup.yaml"
        path.write_text(text)
        out = tmp_path / "out"
        assert main(["collect", "--scenario", str(path), "--trajectories", "1", "--out", str(out)]) == 2
        assert capsys.readouterr().err == (f"focus-drake collect: {path}: not valid YAML: line {second}: key "
                                           f"'{key}' given twice in one mapping (first on line {first})\n")
        assert not out.exists()


def test_a_duplicate_key_in_a_domain_config_is_refused(tmp_path, monkeypatch):
    from focus_drake.errors import InputError
    from focus_drake.runs import domain_configs
    from focus_drake.runs.online.config import OnlineConfig

    path = tmp_path / "online.yaml"
    path.write_text("iterations: 5\nepisodes_per_iteration: 4\niterations: 9\n")
    monkeypatch.setattr(domain_configs, "config_path", lambda domain, kind: path)
    with pytest.raises(InputError) as info:
        domain_configs.domain_defaults("rope", "online", OnlineConfig)
    assert str(info.value) == (f"{path}: cannot read the rope online defaults: line 3: key 'iterations' "
                               f"given twice in one mapping (first on line 1)")
    path.write_text("iterations: 5\nepisodes_per_iteration: 4\n")
    assert domain_configs.domain_defaults("rope", "online", OnlineConfig) == {"iterations": 5,
                                                                            "episodes_per_iteration": 4}


def test_only_loadable_scenarios_are_offered(tmp_path, capsys):
    """The not-found message lists the shipped scenarios, each of which loads; a shipped block
    that is not a scenario (target_rope_parameters.yaml) is not offered, and naming it is one
    line saying what it is, with nothing written."""
    from focus_drake.paths import scenarios_dir, shipped_scenarios

    names = shipped_scenarios()
    # every shipped YAML is listed or is a block (none hidden because it fails to parse)
    from focus_drake.checks.fields import load_yaml

    files = sorted(scenarios_dir().glob("*.yaml"))
    assert {p.stem for p in files} == set(names) | {p.stem for p in files if "domain" not in load_yaml(p.read_text())}
    assert "target_rope_parameters" not in names and (scenarios_dir() / "target_rope_parameters.yaml").is_file()
    assert {"source_rope", "target_rope", "target_rope_soft", "target_rope_bay2", "source_watering",
            "target_watering"} <= set(names)
    for name in names:
        assert load_any_scenario(name).name == name
    out = tmp_path / "out"
    assert main(["collect", "--scenario", "no_such_scene", "--trajectories", "1", "--out", str(out)]) == 2
    assert capsys.readouterr().err == (f"focus-drake collect: scenario file not found: no_such_scene (a path, "
                                       f"or a shipped name: {', '.join(names)})\n")
    assert main(["collect", "--scenario", "target_rope_parameters", "--trajectories", "1", "--out", str(out)]) == 2
    block = scenarios_dir() / "target_rope_parameters.yaml"
    assert capsys.readouterr().err == (f"focus-drake collect: {block}: not a scenario but a block of fields that "
                                       f"scenario files reuse; the shipped scenarios: {', '.join(names)}\n")
    assert not out.exists()
