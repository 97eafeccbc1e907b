"""Per-domain run defaults: `focus-drake online --scenario target_watering` and `validate
--domain water` start from focus_drake/water/configs/*.yaml; rope runs are unchanged.

The YAML replaced ``WATER_DEFAULTS`` (focus_drake/water/domain.py) and the wrapper scripts
``experiments/water_online.py`` / ``water_validate.py``; the constants below are what those passed,
copied from their last version (commit 05c16e2), so that the YAML-derived configs are checked
against them and not against themselves."""

from __future__ import annotations

import argparse
from pathlib import Path
from dataclasses import replace

import pytest

from focus_drake.cli import build_parser
from focus_drake.commands import online as online_cmd
from focus_drake.commands import validate as validate_cmd
from focus_drake.errors import InputError
from focus_drake.runs.domain_configs import config_path, domain_defaults, small_run_defaults
from focus_drake.runs.online.config import OnlineConfig
from focus_drake.runs.validation.config import ValidationConfig, small_config

# experiments/water_online.py: the flags it added to `focus-drake online` (WATER_DEFAULTS).
WRAPPER_ONLINE = {"scenario": "target_watering", "phi": "5j+3", "episodes_per_iteration": 27,
                  "planner_max_extensions": 3000, "planner_time_limit_s": 120.0}
# experiments/water_validate.py: water_validation_config(data=None, seeds=5[, small=True]).
WRAPPER_VALIDATE = dict(
    source_scenario="source_watering", target_scenario="target_watering",
    actions_per_trajectory=20, source_trajectories=100, target_train_trajectories=43,
    target_validation_trajectories=10, validation_transitions=130, hidden=(128, 128, 128), phi="5j+3",
    gamma=None, pretrain_epochs=100, finetune_epochs=20, seeds=(0, 1, 2, 3, 4))
WRAPPER_VALIDATE_SMALL = {**WRAPPER_VALIDATE, **dict(
    source_trajectories=10, target_train_trajectories=5, target_validation_trajectories=2,
    actions_per_trajectory=12, validation_transitions=None, hidden=(64, 64), pretrain_epochs=20,
    finetune_epochs=3, bootstrap_samples=1000, small=True)}


def parse(add, argv):
    p = argparse.ArgumentParser()
    add(p)
    return p.parse_args(argv)


def test_the_yaml_gives_exactly_what_the_removed_wrappers_passed():
    from focus_drake.domains.base import get_domain

    argv = ["online", "--run", "r", "--pretrained", "source_watering", "--scenario", "target_watering"]
    online = online_cmd.config_from_args(build_parser().parse_args(argv))
    assert online == replace(OnlineConfig(pretrained="source_watering"), **WRAPPER_ONLINE)
    # The whole config (every field), not only the ones the YAML lists.
    validate = validate_cmd.build_config(build_parser().parse_args(["validate", "--domain", "water"]))
    assert validate == ValidationConfig(**WRAPPER_VALIDATE)
    small = validate_cmd.build_config(build_parser().parse_args(["validate", "--domain", "water", "--small"]))
    assert small == ValidationConfig(**WRAPPER_VALIDATE_SMALL)
    # water_validate.py --seeds N / --phi / --model / --gamma are the same flags of validate.
    flagged = validate_cmd.build_config(build_parser().parse_args(
        ["validate", "--domain", "water", "--seeds", "10", "--phi", "3j+5", "--model", "m.pt", "--gamma", "0.2"]))
    assert flagged == ValidationConfig(**{**WRAPPER_VALIDATE, "seeds": tuple(range(10)), "phi": "3j+5",
                                          "pretrained_model": "m.pt", "gamma": 0.2})
    # WATER_DEFAULTS' gamma 0.10 and d_max 0.07 (which no wrapper passed): the domain's own, used
    # for a checkpoint without calibrated values (gamma / d_max None in both configs).
    water = get_domain("water")
    assert (water.gamma, water.d_max) == (0.10, 0.07)
    assert online.gamma is None and online.d_max is None and validate.gamma is None


def test_online_defaults_follow_the_scenarios_domain():
    water = online_cmd.config_from_args(parse(online_cmd.add_arguments, ["--run", "r", "--scenario", "target_watering"]))
    assert (water.phi, water.episodes_per_iteration, water.planner_max_extensions,
            water.planner_time_limit_s) == ("5j+3", 27, 3000, 120.0)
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
        "source_watering", "target_watering", (128, 128, 128), "5j+3")
    assert water.target_train_trajectories == 43 and water.validation_transitions == 130
    by_scene = validate_cmd.build_config(parse(validate_cmd.add_arguments, ["--target-scenario", "target_watering"]))
    assert by_scene == water
    small = validate_cmd.build_config(parse(validate_cmd.add_arguments, ["--domain", "water", "--small"]))
    assert small.small and small.target_scenario == "target_watering" and small.phi == "5j+3"
    # --small: the domain's small_run sizes, a flag still on top.
    assert small.hidden == (64, 64) and small.actions_per_trajectory == 12
    assert small_run_defaults("rope", ValidationConfig) == {}
    two = validate_cmd.build_config(parse(validate_cmd.add_arguments, ["--domain", "water", "--small", "--seeds", "2"]))
    assert two.seeds == (0, 1) and two.hidden == (64, 64)
    # The rope: exactly the old defaults.
    assert validate_cmd.build_config(parse(validate_cmd.add_arguments, [])) == ValidationConfig()
    assert validate_cmd.build_config(parse(validate_cmd.add_arguments, ["--small"])) == small_config()


@pytest.mark.parametrize("kind, schema, text, line", [
    ("online", OnlineConfig, "episodes_per_iter: 3\n",
     "online.yaml: episodes_per_iter: unknown field (known fields: method, scenario, "),
    ("online", OnlineConfig, "episodes_per_iteration: many\n",
     "online.yaml: episodes_per_iteration: expected int, got str 'many'"),
    ("online", OnlineConfig, "episodes_per_iteration: 0\n",
     "online.yaml: episodes_per_iteration: must be >= 1, got 0"),
    ("online", OnlineConfig, "planner_time_limit_s: -5\n", "online.yaml: planner_time_limit_s: must be > 0, got -5"),
    ("online", OnlineConfig, "- phi\n", "online.yaml: top level: expected a mapping"),
    ("validation", ValidationConfig, "hidden: [128, 0]\n", "validation.yaml: hidden[1]: must be in [1, 8192], got 0"),
    ("validation", ValidationConfig, "small_run: {hiden: [64]}\n", "validation.yaml: small_run.hiden: unknown field"),
    ("validation", ValidationConfig, "small_run: {seeds: 3}\n", "validation.yaml: small_run.seeds: expected a list"),
    ("validation", ValidationConfig, "small_run: {finetune_epochs: 0}\n",
     "validation.yaml: small_run.finetune_epochs: must be >= 1, got 0"),
])
def test_a_bad_defaults_file_gives_one_line_naming_the_file_and_field(tmp_path, monkeypatch, kind, schema,
                                                                        text, line):
    import focus_drake.runs.domain_configs as dc

    (tmp_path / "water" / "configs").mkdir(parents=True)
    path = tmp_path / "water" / "configs" / f"{kind}.yaml"
    path.write_text(text)
    monkeypatch.setattr(dc, "_PACKAGE", tmp_path)
    with pytest.raises(InputError) as info:
        domain_defaults("water", kind, schema)
    message = str(info.value)
    assert message.startswith(f"{path.parent}/{line}") and "\n" not in message
    assert config_path("water", kind) == path


# What the datasets a results README names recorded (the scenario they were collected in).
RECORDED_SCENARIOS = {"target_train": "target_watering", "target_validation": "target_watering"}


@pytest.mark.parametrize("folder, command", [
    ("validation_water_quasistatic",
     "validate --domain water --pretrained source_watering --target-train-data D/target_train "
     "--target-validation-data D/target_validation --seeds 5 --out runs/x"),
    ("validation_water", "validate --domain water --seeds 10 --gamma 0.10 --out runs/water/validate2"),
])
def test_the_results_readmes_commands_give_the_recorded_configs(folder, command, tmp_path):
    """The regenerate commands that replaced `python experiments/water_validate.py ...` in the
    results READMEs (``D`` stands for the README's data folder) build exactly the config.json
    recorded there. That data folder lives on the machine that ran the study, not in the
    checkout: the command runs here on stand-ins in a temporary folder that record what those
    datasets recorded (the scenario they were collected in, the only thing ``build_config``
    reads of them), and the built config then names the recorded folders for the comparison."""
    import json

    from focus_drake.paths import scenarios_dir

    results = scenarios_dir().parent / "docs" / "results" / folder
    readme = (results / "README.md").read_text().replace("\\\n    ", "").replace("  ", " ")
    assert command.split(" --out")[0] in readme
    recorded = json.loads((results / "config.json").read_text())
    for name, scenario in RECORDED_SCENARIOS.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "manifest.json").write_text(json.dumps({"scenario_name": scenario}))
    built = validate_cmd.build_config(build_parser().parse_args(command.replace("D/", f"{tmp_path}/").split()))
    data_root = {str(Path(recorded[k]).parent) for k in ("target_train_data", "target_validation_data")
                 if recorded.get(k)}
    assert len(data_root) <= 1
    built = {k: v.replace(str(tmp_path), *data_root) if data_root and isinstance(v, str) else v
             for k, v in built.to_dict().items()}
    from focus_drake.runs.validation.config import ValidationConfig

    # the recorded config as it loads today (fields added since at their defaults)
    assert built == ValidationConfig.from_dict(recorded).to_dict()
