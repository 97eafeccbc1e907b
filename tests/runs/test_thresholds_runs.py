"""Calibrated thresholds in the online loop and the demo (the shipped source model's gamma/d_max)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from focus_drake.domains.base import get_domain
from focus_drake.learning.checkpoint import save_dynamics
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
from focus_drake.learning.thresholds import calibrate

torch.set_num_threads(1)
ROPE = get_domain("rope")
TINY = dict(hidden=(32, 32))


def test_online_run_records_thresholds_and_defaults_to_the_shipped_model(tmp_path, monkeypatch):
    import focus_drake.paths as paths
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.loop import OnlineRun

    folder = tmp_path / "pretrained"
    folder.mkdir()
    monkeypatch.setattr(paths, "pretrained_dir", lambda: folder)
    model = DynamicsModel(ROPE, DynamicsConfig(**TINY))
    model.thresholds = calibrate(np.linspace(0.0, 0.1, 101), ROPE)
    save_dynamics(model, folder / "source_rope.pt")
    run = OnlineRun(tmp_path / "run", OnlineConfig(scenario="source_rope", iterations=1))
    assert run.config.pretrained == "source_rope" and run.config.gamma is None
    rec = json.loads((tmp_path / "run" / "config.json").read_text())["thresholds"]
    assert rec["gamma"] == pytest.approx(0.097) and rec["d_max"] == pytest.approx(0.0485)
    assert rec["gamma_source"].startswith("checkpoint source_rope")
    # the report's header names the pre-trained model once, then "its checkpoint" for both values
    assert "pre-trained model source_rope; gamma 0.097, d_max 0.0485 = gamma x 0.5 (its checkpoint: p97" in run.report()
    run2 = OnlineRun(tmp_path / "run2", OnlineConfig(scenario="source_rope", iterations=1, d_max=0.03))
    rec2 = json.loads((tmp_path / "run2" / "config.json").read_text())["thresholds"]
    assert rec2["d_max"] == 0.03 and rec2["d_max_source"] == "flag"
    # legacy run configs stored 0.0 for "the domain's": read from a config.json, 0.0 is not given
    legacy = OnlineConfig.from_dict({"gamma": 0.0, "d_max": 0.0})
    assert legacy.gamma is None and legacy.d_max is None


def test_a_run_resolves_its_thresholds_once_and_its_consumers_read_them(tmp_path, monkeypatch):
    """The episodes, fine-tunes, evaluation and replays of a run take gamma / d_max as floats
    from config.json's "thresholds" (run_config); the recorded "config" keeps None (what
    --resume compares); a folder from before "thresholds" resolves them from its pre-trained
    checkpoint by the same rule."""
    import focus_drake.paths as paths
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.episode import closed_loop_deviation
    from focus_drake.runs.online.loop import OnlineRun
    from focus_drake.runs.online.run_folder import read_config, run_config

    folder = tmp_path / "pretrained"
    folder.mkdir()
    monkeypatch.setattr(paths, "pretrained_dir", lambda: folder)
    model = DynamicsModel(ROPE, DynamicsConfig(**TINY))
    model.thresholds = calibrate(np.linspace(0.0, 0.1, 101), ROPE)
    save_dynamics(model, folder / "source_rope.pt")
    run_dir = tmp_path / "run"
    run = OnlineRun(run_dir, OnlineConfig(scenario="source_rope", iterations=1))
    cfg = run_config(run_dir)
    assert cfg.gamma == pytest.approx(0.097) and cfg.d_max == pytest.approx(0.0485)
    assert closed_loop_deviation(cfg) == cfg.gamma
    assert (run.episode_config.gamma, run.episode_config.d_max) == (cfg.gamma, cfg.d_max)
    assert read_config(run_dir).gamma is None and read_config(run_dir).d_max is None
    assert run.config == read_config(run_dir)
    # the recorded values, not the checkpoint's now (a checkpoint re-calibrated since)
    model.thresholds = calibrate(np.linspace(0.0, 0.2, 101), ROPE)
    save_dynamics(model, folder / "source_rope.pt")
    assert run_config(run_dir).gamma == pytest.approx(0.097)
    # a folder written before "thresholds" was recorded: the same rule, from its checkpoint
    record = json.loads((run_dir / "config.json").read_text())
    record.pop("thresholds")
    (run_dir / "config.json").write_text(json.dumps(record))
    assert run_config(run_dir).gamma == pytest.approx(0.194)
    resumed = OnlineRun(run_dir, resume=True)
    assert resumed.config == read_config(run_dir) and resumed.config.gamma is None
    assert resumed.episode_config.d_max == pytest.approx(0.097)
    with pytest.raises(ValueError, match="OnlineConfig.gamma"):
        closed_loop_deviation(read_config(run_dir))


def test_gamma_or_d_max_zero_is_refused_not_read_as_the_default(tmp_path, capsys):
    """None means "not given"; an explicit 0 is a value, and out of range (was: silently the
    checkpoint's value)."""
    from focus_drake.cli import main
    from focus_drake.errors import InputError
    from focus_drake.runs.online.config import OnlineConfig

    assert OnlineConfig(gamma=0.0).gamma == 0.0
    for field in ("gamma", "d_max"):
        with pytest.raises(InputError, match=rf"OnlineConfig\.{field}: must be > 0"):
            OnlineConfig(pretrained="source_rope", **{field: 0.0}).validate()
        flag = "--" + field.replace("_", "-")
        assert main(["online", "--run", str(tmp_path / field), flag, "0"]) == 2
        err = capsys.readouterr().err
        assert f"focus-drake online: {flag}: must be > 0 (or not given), got 0.0" in err  # the flag typed
        assert not (tmp_path / field).exists()


def test_demo_starts_from_the_shipped_model_or_falls_back_to_pretraining(tmp_path, monkeypatch, capsys):
    import focus_drake.runs.collect
    import focus_drake.runs.online.loop
    import focus_drake.paths as paths
    from focus_drake.cli import main

    class Stop(Exception):
        pass

    def stop(*a, **k):
        raise Stop

    monkeypatch.setattr(paths, "pretrained_dir", lambda: tmp_path / "pretrained")
    monkeypatch.setattr(focus_drake.runs.collect, "collect_dataset", stop)
    monkeypatch.setattr(focus_drake.runs.online.loop.OnlineRun, "__init__", stop)
    with pytest.raises(Stop):  # no shipped model: says so and collects (pre-trains) instead
        main(["demo", "--out", str(tmp_path / "demo")])
    out = capsys.readouterr().out
    assert "no shipped model of that name" in out and "pre-training from scratch" in out
    model = DynamicsModel(ROPE, DynamicsConfig(**TINY))
    model.thresholds = calibrate(np.linspace(0.0, 0.1, 101), ROPE)
    save_dynamics(model, tmp_path / "pretrained" / "source_rope.pt")
    with pytest.raises(Stop):  # with one: goes straight to the online part
        main(["demo", "--out", str(tmp_path / "demo2")])
    out = capsys.readouterr().out
    assert "the shipped pre-trained model 'source_rope'" in out and "(gamma 0.097 m, d_max 0.0485 m = gamma x 0.5 (its checkpoint: p97" in out  # the rope's m
    assert "collecting random-action source data" not in out


def test_the_thresholds_line_has_the_model_errors_unit():
    from focus_drake.learning.thresholds import describe

    resolved = {"gamma": 0.0511, "gamma_source": "checkpoint source_rope", "d_max": 0.02554,
                "d_max_source": "checkpoint source_rope x 0.5"}
    assert describe(resolved, "m") == "gamma 0.0511 m, d_max 0.02554 m = gamma x 0.5 (checkpoint source_rope)"
    assert describe(resolved) == "gamma 0.0511, d_max 0.02554 = gamma x 0.5 (checkpoint source_rope)"


def test_thresholds_from_one_checkpoint_name_it_once():
    from focus_drake.learning.thresholds import describe

    source = "checkpoint source_rope: p97 of 2000 held-out source transitions"
    resolved = {"gamma": 0.05108, "gamma_source": source, "d_max": 0.02554, "d_max_source": source + " x 0.5"}
    assert describe(resolved, "m") == f"gamma 0.05108 m, d_max 0.02554 m = gamma x 0.5 ({source})"
    # after "pre-trained model source_rope;" (the online report's header) it is "its checkpoint"
    assert describe(resolved, "m", named="source_rope") == (
        "gamma 0.05108 m, d_max 0.02554 m = gamma x 0.5 (its checkpoint: p97 of 2000 held-out source transitions)")
    # another checkpoint's name, a flag, or a domain default: each value keeps its own source
    assert describe(resolved, named="other") == f"gamma 0.05108, d_max 0.02554 = gamma x 0.5 ({source})"
    for d_source in ("flag", "domain default (rope); the model has no calibrated thresholds"):
        assert describe({**resolved, "d_max_source": d_source}) == f"gamma 0.05108 ({source}), d_max 0.02554 ({d_source})"
    # one from the flag: the other's checkpoint is still "its checkpoint" after the model's name
    assert describe({**resolved, "d_max": 0.03, "d_max_source": "flag"}, named="source_rope") == (
        "gamma 0.05108 (its checkpoint: p97 of 2000 held-out source transitions), d_max 0.03 (flag)")
