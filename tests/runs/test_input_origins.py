"""A message names where a bad value came from, and a run records what it used: the flag only
when the command line gave it; else the online.yaml field, OnlineConfig's default or the
command's default model; validate's scenario is the one its data was collected in."""

from __future__ import annotations

import json

import pytest

from focus_drake.cli import build_parser, main
from focus_drake.domains import get_domain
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
    from focus_drake.validate_inputs import online_names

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


@pytest.mark.parametrize("domain, scenario", [("rope", "target_rope_soft"),
                                              ("water", "target_watering")])
def test_validate_records_the_scenario_its_data_was_collected_in(tmp_path, domain, scenario):
    """No --target-scenario: config.json's target_scenario (and the domain's defaults) are
    those of the scenario the target data records, not the rope's target_rope."""
    from focus_drake.commands.validate import build_config

    train = _dataset(tmp_path / "train", domain=domain, scenario_name=scenario)
    val = _dataset(tmp_path / "val", domain=domain, scenario_name=scenario)
    source = _dataset(tmp_path / "source", domain=domain, scenario_name=f"source_{domain}")
    args = build_parser().parse_args(["validate", "--target-train-data", str(train),
                                      "--target-validation-data", str(val),
                                      "--source-data", str(source)])
    config = build_config(args)
    assert config.target_scenario == scenario
    assert config.source_scenario == f"source_{domain}"
    by_domain = build_config(build_parser().parse_args(["validate", "--domain", domain]))
    assert (config.phi, config.hidden) == (by_domain.phi, by_domain.hidden)
    # A flag still wins, and data that records no scenario leaves the domain's default.
    flagged = build_config(build_parser().parse_args(
        ["validate", "--target-train-data", str(train), "--target-scenario", "target_rope"]))
    assert flagged.target_scenario == "target_rope"
    silent = _dataset(tmp_path / "silent")
    assert build_config(build_parser().parse_args(
        ["validate", "--target-train-data", str(silent)])).target_scenario == "target_rope"
