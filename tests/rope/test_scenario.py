"""Scenario files: the shipped ones load, and bad input names what is wrong."""

import pytest

from focus_drake.rope.scenario import RopeConfig, load_scenario
from focus_drake.checks.scenarios import scenario_to_yaml
from focus_drake.errors import ScenarioError
from focus_drake.checks.scenarios import load_yaml_typed


def test_shipped_source_scenario_loads():
    s = load_scenario("source_rope")
    assert s.rope.num_points == 25 and s.rope.length == 0.8 and s.rope.mass == 0.2
    assert s.rope.bending_stiffness == 0.0 and s.robot is None
    # (Drake's config classes have no ==; compare the YAML.)
    assert scenario_to_yaml(load_scenario("diagrams/source_rope.yaml")) == scenario_to_yaml(s)
    # Round trip through YAML.
    assert scenario_to_yaml(load_scenario("x", text=scenario_to_yaml(s))) == scenario_to_yaml(s)


def test_target_rope_parameters():
    target = load_yaml_typed(RopeConfig, "target_rope_parameters.yaml")
    source = load_scenario("source_rope").rope
    assert target.joint_damping == pytest.approx(10 * source.joint_damping)
    assert target.bending_stiffness > 0


@pytest.mark.parametrize("text, expected", [
    ("rope: {lenght: 0.8}", "rope.lenght: unknown field"),
    ("rope: {length: -0.8}", "rope.length: must be > 0"),
    ("rope: {length: long}", "rope.length: expected float"),
    ("rope: {num_points: 2.5}", "rope.num_points: expected int"),
    ("grippers: {left_initial: [0, 1]}", "grippers.left_initial: expected 3 numbers"),
    ("plant_config: {time_stepp: 0.01}", "plant_config.time_stepp: unknown field"),
    ("plant_config: {discrete_contact_approximation: tamsi}", "discrete_contact_approximation"),
    ("obstacles: [{shape: cone}]", "obstacles[0].shape"),
    ("workspace: {lower: [0, 0, 2], upper: [1, 1, 1]}", "workspace"),
    ("random_actions: {repeat_probability: 1.5}", "random_actions.repeat_probability"),
    ("{bad yaml", "not valid YAML"),
    ("settle_speed_threshold: -0.01", "settle_speed_threshold: must be >= 0"),
    ("settle_time_max: 0.1\nsettle_time: 0.5", "settle_time_max: must be > 0 and >= settle_time"),
    ("settle_damping: 0.05\nrope: {joint_damping: 0.1}", "settle_damping: must be 0"),
    ("settle_quiet_time: -1", "settle_quiet_time: must be >= 0"),
    ("settle_damping: fast", "settle_damping: expected float"),
])
def test_bad_scenarios_name_the_field(text, expected):
    with pytest.raises(ScenarioError) as info:
        load_scenario("bad.yaml", text=text)
    assert expected in str(info.value)
    assert "bad.yaml" in str(info.value)


def test_missing_file_is_named():
    with pytest.raises(ScenarioError, match="no_such_scenario.yaml"):
        load_scenario("no_such_scenario.yaml")
