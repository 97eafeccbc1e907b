"""Per-domain run defaults: `focus-drake online --scenario target_watering` and `validate
--domain water` start from focus_drake/water/configs/*.yaml; rope runs are unchanged."""

from __future__ import annotations

import argparse

import pytest

from focus_drake.commands import online as online_cmd
from focus_drake.commands import validate as validate_cmd
from focus_drake.domains.water import WATER_DEFAULTS
from focus_drake.errors import InputError
from focus_drake.runs.domain_configs import config_path, domain_defaults
from focus_drake.runs.online import OnlineConfig
from focus_drake.runs.validation import ValidationConfig, small_config


def parse(add, argv):
    p = argparse.ArgumentParser()
    add(p)
    return p.parse_args(argv)


def test_online_defaults_follow_the_scenarios_domain():
    water = online_cmd.config_from_args(parse(online_cmd.add_arguments, ["--run", "r", "--scenario", "target_watering"]))
    assert (water.phi, water.episodes_per_iteration, water.planner_max_extensions,
            water.planner_time_limit_s) == ("5j+3", 27, 3000, 120.0)
    for key in ("phi", "episodes_per_iteration", "planner_max_extensions", "planner_time_limit_s"):
        assert getattr(water, key) == WATER_DEFAULTS[key]
    # A flag wins over the domain's default.
    flagged = online_cmd.config_from_args(parse(online_cmd.add_arguments, [
        "--run", "r", "--scenario", "target_watering", "--phi", "0.5j"]))
    assert flagged.phi == "0.5j" and flagged.episodes_per_iteration == 27
    # The rope (and the default scenario) keep OnlineConfig's defaults.
    rope = online_cmd.config_from_args(parse(online_cmd.add_arguments, ["--run", "r"]))
    assert rope == OnlineConfig()
    # A resumed run keeps its own config (no domain defaults on top).
    base = OnlineConfig(scenario="target_watering", phi="1.0")
    resumed = online_cmd.config_from_args(parse(online_cmd.add_arguments, ["--run", "r", "--resume"]), base)
    assert resumed.phi == "1.0" and resumed.episodes_per_iteration == 10


def test_validation_defaults_follow_the_domain():
    water = validate_cmd.build_config(parse(validate_cmd.add_arguments, ["--domain", "water"]))
    assert (water.source_scenario, water.target_scenario, water.hidden, water.phi) == (
        "source_watering", "target_watering", tuple(WATER_DEFAULTS["hidden"]), WATER_DEFAULTS["phi"])
    assert water.target_train_trajectories == 43 and water.validation_transitions == 130
    by_scene = validate_cmd.build_config(parse(validate_cmd.add_arguments, ["--target-scenario", "target_watering"]))
    assert by_scene.source_scenario == "source_watering"
    small = validate_cmd.build_config(parse(validate_cmd.add_arguments, ["--domain", "water", "--small"]))
    assert small.small and small.target_scenario == "target_watering" and small.phi == "5j+3"
    assert small.hidden == small_config().hidden and small.source_trajectories == small_config().source_trajectories
    # The rope: exactly the old defaults.
    assert validate_cmd.build_config(parse(validate_cmd.add_arguments, [])) == ValidationConfig()
    assert validate_cmd.build_config(parse(validate_cmd.add_arguments, ["--small"])) == small_config()


def test_a_bad_defaults_file_names_the_file_and_field(tmp_path, monkeypatch):
    import focus_drake.runs.domain_configs as dc

    (tmp_path / "water" / "configs").mkdir(parents=True)
    (tmp_path / "water" / "configs" / "online.yaml").write_text("episodes_per_iter: 3\n")
    monkeypatch.setattr(dc, "_PACKAGE", tmp_path)
    with pytest.raises(InputError, match=r"online\.yaml: episodes_per_iter: not a OnlineConfig field"):
        domain_defaults("water", "online", OnlineConfig)
    assert config_path("water", "online") == tmp_path / "water" / "configs" / "online.yaml"
