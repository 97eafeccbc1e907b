"""A message names where a bad value came from, and a run records what it used: the flag only
when the command line gave it; else the online.yaml field, OnlineConfig's default or the
command's default model; validate's scenario is the one its data was collected in."""

from __future__ import annotations

import json

import pytest

from focus_drake.cli import build_parser, main
from focus_drake.domains.base import get_domain
from focus_drake.errors import InputError
from focus_drake.learning.checkpoint import save_dynamics
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel


def run_cli(argv, capsys):
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr()


@pytest.fixture()
def model(tmp_path):
    return save_dynamics(DynamicsModel(get_domain("rope"), DynamicsConfig(hidden=(8,))),
                         tmp_path / "model.pt")


@pytest.fixture()
def rope_online_yaml(tmp_path, monkeypatch):
    """The rope domain's online.yaml replaced by a file of the test's (written by it)."""
    from focus_drake.runs import domain_configs

    path = tmp_path / "rope_online.yaml"
    real = domain_configs.config_path

    def config_path(domain, kind):
        return path if (domain, kind) == ("rope", "online") else real(domain, kind)

    monkeypatch.setattr(domain_configs, "config_path", config_path)
    return path


def test_an_online_value_from_the_flag_names_the_flag(model, tmp_path, capsys):
    rc, out = run_cli(["online", "--scenario", "source_rope", "--pretrained", model,
                       "--run", tmp_path / "r", "--execution", "sometimes"], capsys)
    assert rc == 2
    assert out.err.strip() == ("focus-drake online: --execution: unknown 'sometimes'; known: "
                               "open_loop, closed_loop")


def test_an_online_value_from_online_yaml_names_the_file_and_field(model, tmp_path,
                                                                    rope_online_yaml, capsys):
    rope_online_yaml.write_text("execution: sometimes\n")
    rc, out = run_cli(["online", "--scenario", "source_rope", "--pretrained", model,
                       "--run", tmp_path / "r"], capsys)
    assert rc == 2
    assert out.err.strip() == (f"focus-drake online: {rope_online_yaml}: field 'execution': "
                               f"unknown 'sometimes'; known: open_loop, closed_loop")
    assert not (tmp_path / "r").exists()
    # The flag overrides the file, and is what a bad flag value is named by.
    rc, out = run_cli(["online", "--scenario", "source_rope", "--pretrained", model,
                       "--run", tmp_path / "r", "--execution", "never"], capsys)
    assert rc == 2 and out.err.startswith("focus-drake online: --execution: unknown 'never'")


def test_online_names_by_origin(tmp_path, rope_online_yaml):
    from focus_drake.commands.arguments import online_names

    rope_online_yaml.write_text("episodes_per_iteration: 3\n")
    parse = build_parser().parse_args
    name = online_names(parse(["online", "--run", str(tmp_path / "r"), "--scenario",
                               "source_rope", "--seed", "4"]))
    assert name("seed") == "--seed"  # given
    assert name("episodes_per_iteration") == f"{rope_online_yaml}: field 'episodes_per_iteration'"
    assert name("planner_max_steps") == "OnlineConfig.planner_max_steps"  # the default
    assert name("pretrained") == "the scenario's default model"
    resumed = online_names(parse(["online", "--run", str(tmp_path / "r"), "--resume"]),
                           tmp_path / "r" / "config.json")
    assert resumed("episodes_per_iteration") == (f"{tmp_path / 'r' / 'config.json'}: field "
                                                 f"'episodes_per_iteration'")


def test_plan_names_its_default_model_as_the_default_not_a_flag(tmp_path, monkeypatch, capsys):
    """Without --model the message (and what plan prints) says the default model was used."""
    import focus_drake.paths

    notes = tmp_path / "notes.txt"
    notes.write_text("not a checkpoint\n")
    monkeypatch.setattr(focus_drake.paths, "default_pretrained", lambda domain: str(notes))
    rc, out = run_cli(["plan", "--scenario", "source_rope", "--record", tmp_path / "r.html"],
                      capsys)
    assert rc == 2
    assert out.err.strip() == (f"focus-drake plan: default model {notes} (the shipped model of "
                               f"the scenario's rope domain; --model to choose another): not a "
                               f"focus-drake checkpoint (not a file written by torch.save)")


def test_demo_names_its_default_model_as_plan_does(tmp_path, monkeypatch, capsys):
    """One wording for a default model (checks.inputs.default_model_label), demo's too."""
    import focus_drake.runs.online.config

    notes = tmp_path / "notes.txt"
    notes.write_text("not a checkpoint\n")
    monkeypatch.setattr(focus_drake.runs.online.config, "default_pretrained_for", lambda scenario: str(notes))
    rc, out = run_cli(["demo", "--scenario", "target_rope", "--out", tmp_path / "demo"], capsys)
    assert rc == 2
    assert out.err.strip() == (f"focus-drake demo: default model {notes} (the shipped model of "
                               f"the scenario's rope domain; --model to choose another): not a "
                               f"focus-drake checkpoint (not a file written by torch.save)")


def test_plan_prints_the_default_model_it_uses(tmp_path, monkeypatch, capsys):
    import focus_drake.viz

    class Stop(Exception):
        pass

    def stop(*args, **kwargs):
        raise Stop

    monkeypatch.setattr(focus_drake.viz, "start_meshcat", stop)
    capsys.readouterr()
    with pytest.raises(Stop):
        main(["plan", "--scenario", "source_rope", "--record", str(tmp_path / "r.html")])
    assert capsys.readouterr().out.splitlines()[0] == (
        "dynamics model: the default model source_rope (the shipped model of the scenario's rope "
        "domain; --model to choose another)")


def _dataset(folder, **manifest):
    folder.mkdir(parents=True)
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return folder


def _water_defaults():
    from focus_drake.runs.domain_configs import validation_start
    from focus_drake.runs.validation.config import ValidationConfig

    return validation_start("water", ValidationConfig)


@pytest.mark.parametrize("domain, scenario, source", [("rope", "target_rope_soft", "source_rope"),
                                                      ("water", "target_watering", "source_watering")])
def test_validate_records_the_scenario_its_data_was_collected_in(tmp_path, domain, scenario, source):
    """No --target-scenario: config.json's target_scenario and source_scenario are those the
    data records, not the rope's target_rope (a recorded scenario is checked: it must load)."""
    from focus_drake.commands.validate import build_config

    train = _dataset(tmp_path / "train", domain=domain, scenario_name=scenario)
    val = _dataset(tmp_path / "val", domain=domain, scenario_name=scenario)
    source_data = _dataset(tmp_path / "source", domain=domain, scenario_name=source)
    args = build_parser().parse_args(["validate", "--target-train-data", str(train),
                                      "--target-validation-data", str(val),
                                      "--source-data", str(source_data)])
    config = build_config(args)
    assert config.target_scenario == scenario
    assert config.source_scenario == source
    # A flag still wins, and data that records no scenario leaves the domain's default.
    flagged = build_config(build_parser().parse_args(
        ["validate", "--target-train-data", str(train), "--target-scenario", "target_rope"]))
    assert flagged.target_scenario == "target_rope"
    silent = _dataset(tmp_path / "silent")
    assert build_config(build_parser().parse_args(
        ["validate", "--target-train-data", str(silent)])).target_scenario == "target_rope"


def test_validate_takes_the_domain_from_the_recorded_scenario_or_else_the_manifest(tmp_path):
    """The water defaults (3 x 128 MLP, phi 5j+3) come from the data's recorded scenario even
    when its manifests name no domain, and from the manifests' domain when they record no
    scenario: each route alone decides (rope would be the default of neither)."""
    from focus_drake.commands.validate import build_config

    water = _water_defaults()
    assert water["hidden"] != build_config(build_parser().parse_args(["validate"])).hidden
    by_scenario = _dataset(tmp_path / "by_scenario", scenario_name="target_watering")
    config = build_config(build_parser().parse_args(["validate", "--target-train-data",
                                                     str(by_scenario)]))
    assert (config.hidden, config.phi, config.target_scenario) == (
        water["hidden"], water["phi"], "target_watering")
    by_domain = _dataset(tmp_path / "by_domain", domain="water")
    config = build_config(build_parser().parse_args(["validate", "--target-train-data",
                                                     str(by_domain)]))
    assert (config.hidden, config.phi, config.target_scenario) == (
        water["hidden"], water["phi"], "target_watering")


def _trajectory_folder(folder, **manifest):
    """A dataset folder the checks accept (a trajectory file; the manifest says the rest)."""
    import numpy as np

    _dataset(folder, domain="rope", **manifest)
    np.savez(folder / "traj_000000.npz", states=np.zeros((2, 81)))
    return folder


def test_validate_checks_a_scenario_taken_from_the_data_before_any_work(tmp_path, capsys):
    """Data collected from a scenario file records a name that is not shipped: without the
    folder's scenario.yaml, one line naming the data flag, and no run folder (review 8, #2)."""
    train = _trajectory_folder(tmp_path / "train", scenario_name="my_custom_scene")
    out = tmp_path / "out"
    rc, got = run_cli(["validate", "--target-train-data", train, "--small", "--out", out], capsys)
    assert rc == 2
    assert got.err.strip() == (
        f"focus-drake validate: --target-train-data {train}: records scenario 'my_custom_scene' "
        f"(its manifest.json), which is not a shipped scenario, and the folder has no "
        f"scenario.yaml of it; give --target-scenario (the scenario's name or YAML file)")
    assert not out.exists()
    source = _trajectory_folder(tmp_path / "source", scenario_name="source_water")
    rc, got = run_cli(["validate", "--source-data", source, "--small", "--out", out], capsys)
    assert rc == 2 and got.err.startswith(f"focus-drake validate: --source-data {source}: records "
                                          f"scenario 'source_water'") and "--source-scenario" in got.err
    assert not out.exists()


def test_validate_uses_the_data_folders_scenario_yaml_for_a_scenario_file(tmp_path):
    """collect writes the scenario into the data folder (scenario.yaml): a scenario collected
    from a file is that file's copy, checked and recorded as what the run uses."""
    from focus_drake.commands.validate import build_config
    from focus_drake.paths import resolve_scenario_path
    from focus_drake.commands.arguments import check_args

    train = _trajectory_folder(tmp_path / "train", scenario_name="my_custom_scene")
    text = resolve_scenario_path("target_rope_soft").read_text()
    assert "name: target_rope_soft\n" in text
    (train / "scenario.yaml").write_text(text.replace("name: target_rope_soft\n",
                                                      "name: my_custom_scene\n"))
    args = build_parser().parse_args(["validate", "--target-train-data", str(train), "--small",
                                      "--out", str(tmp_path / "out")])
    check_args(args)
    assert build_config(args).target_scenario == str(train / "scenario.yaml")
    # A copy of another scenario (its name differs from the recorded one) is not taken.
    (train / "scenario.yaml").write_text(text)
    with pytest.raises(InputError, match="records scenario 'my_custom_scene'"):
        check_args(args)
