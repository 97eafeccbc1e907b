"""The offline validation's logic end to end, with collection replaced by the toy rope (not a
result; the real runs: docs/results/validation_*)."""

from __future__ import annotations

from pathlib import Path
import re

import numpy as np
import pytest
import torch
from toy_data import write_toy_dataset as _write_toy_dataset
from repo_scripts import load_script  # tests/support

torch.set_num_threads(1)


def test_validation_run_end_to_end_on_toy_data(tmp_path, monkeypatch):
    """Runs the experiment logic with collection replaced by the toy rope (test only)."""
    import focus_drake.runs.collect
    from focus_drake.runs.validation.config import ValidationConfig
    from focus_drake.runs.validation.run import run_validation

    calls = []

    def fake_collect(scenario, n_trajectories, out_dir, seed=None, actions_per_trajectory=None,
                     progress=True, resume=False, **kw):
        calls.append((scenario, n_trajectories, seed))
        if scenario == "source_rope":
            _write_toy_dataset(out_dir, 100 + seed, n_trajectories)
        else:
            _write_toy_dataset(out_dir, 100 + seed, n_trajectories, follow=0.85, distract_prob=0.4)
        return {}

    monkeypatch.setattr(focus_drake.runs.collect, "collect_dataset", fake_collect)
    config = ValidationConfig(source_trajectories=40, target_train_trajectories=30,
                              target_validation_trajectories=10, hidden=(64, 64), lr=3e-3,
                              pretrain_epochs=25, finetune_epochs=20, seeds=(0, 1, 2),
                              validation_transitions=100, bootstrap_samples=500)
    run = tmp_path / "run"
    results = run_validation(config, run, progress=False, log=lambda *_: None)
    assert [c[0] for c in calls] == ["source_rope", "target_rope", "target_rope"]
    assert [c[2] for c in calls] == [0, 1, 2]
    for name in ("config.json", "results.json", "report.txt", "errors.npz", "histories.json",
                 "source_model.pt", "source_model.loss.png", "fig3_validation_error.png",
                 "fig7_weights.png", "validation_error_per_epoch.png"):
        assert (run / name).exists(), name
    assert results["validation_transitions"] == 100
    available = results["validation_transitions_available"]
    assert available > 100 and \
        f"free-space validation transitions 100 (of {available}: validation_transitions 100 keeps a random subset)" \
        in (run / "report.txt").read_text()
    m = results["methods"]
    assert m["focus"]["mean_error"] < m["all_data"]["mean_error"]
    assert m["focus"]["ci95"][0] <= m["focus"]["mean_error"] <= m["focus"]["ci95"][1]
    assert results["focus_vs"]["all_data"]["p_two_sided"] < 1e-4
    assert len(m["focus"]["per_seed_mean_error"]) == 3
    groups = results["by_pretrained_error"]
    assert sum(g["transitions"] for g in groups) == 100
    assert "by the pre-trained model's error" in (run / "report.txt").read_text()
    assert len(results["focus_fraction_below_gamma_per_epoch"]) == 21
    errors = np.load(run / "errors.npz")
    assert errors["focus"].shape == (3, 100)
    assert np.isclose(errors["focus"].mean(), m["focus"]["mean_error"])
    # the config written regenerates the run
    again = ValidationConfig.from_file(run / "config.json")
    assert again == config
    assert "FOCUS vs all_data" in (run / "report.txt").read_text()
    with pytest.raises(FileExistsError):
        run_validation(config, run, progress=False, log=lambda *_: None)


def test_a_full_disk_at_the_last_figure_replaces_no_output_of_validation(tmp_path, monkeypatch):
    """The outputs of a finished validation are one step (data.staged_writes): ENOSPC at its
    last figure is one line, and none of errors.npz, histories.json, the figures, report.txt and
    results.json (the marker, last) is there."""
    import errno
    import os

    import focus_drake.data as data
    import focus_drake.runs.collect
    from focus_drake.errors import OutputPathError
    from focus_drake.runs.validation.config import ValidationConfig
    from focus_drake.runs.validation.run import run_validation

    def fake_collect(scenario, n_trajectories, out_dir, seed=None, **kw):
        _write_toy_dataset(out_dir, 100 + seed, n_trajectories,
                           **({} if scenario == "source_rope" else {"follow": 0.85, "distract_prob": 0.4}))
        return {}

    monkeypatch.setattr(focus_drake.runs.collect, "collect_dataset", fake_collect)
    config = ValidationConfig(source_trajectories=6, target_train_trajectories=4,
                              target_validation_trajectories=3, hidden=(16, 16), pretrain_epochs=2,
                              finetune_epochs=2, seeds=(0,), validation_transitions=20,
                              bootstrap_samples=50)
    original = data._write_temporary

    def writer(path, fill, npz=False):
        if Path(path).name == "validation_error_per_epoch.png":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return original(path, fill, npz)

    monkeypatch.setattr(data, "_write_temporary", writer)
    run = tmp_path / "run"
    with pytest.raises(OutputPathError) as failed:
        run_validation(config, run, progress=False, log=lambda *_: None)
    assert "\n" not in str(failed.value) and "validation_error_per_epoch.png" in str(failed.value)
    outputs = ("errors.npz", "histories.json", "fig3_validation_error.png", "fig7_weights.png",
               "validation_error_per_epoch.png", "report.txt", "results.json")
    assert [name for name in outputs if (run / name).exists()] == []
    assert not [p.name for p in run.iterdir() if p.name.endswith((".tmp", ".npz")) and p.name.startswith(".")]
    assert (run / "config.json").exists()  # written at the start: the folder is the run's


def test_a_baseline_that_diverges_is_recorded_and_the_others_are_still_compared(tmp_path, monkeypatch):
    """A baseline's fine-tune that stops (TrainingError, as AllData's trajectory fine-tune does on
    the real rope data: docs/results/validation_rope_trajectory/all_data_divergence.txt) no longer
    ends the run: it is recorded per seed, left out of the statistics, and the claim reads "not
    tested as stated" instead of HOLDS. Fault injected for all_data in seeds 0 and 2."""
    import focus_drake.learning.trainer as trainer
    import focus_drake.runs.collect
    from focus_drake.errors import TrainingError
    from focus_drake.runs.validation.config import ValidationConfig
    from focus_drake.runs.validation.run import run_validation

    def fake_collect(scenario, n_trajectories, out_dir, seed=None, **kw):
        _write_toy_dataset(out_dir, 100 + seed, n_trajectories,
                           **({} if scenario == "source_rope" else {"follow": 0.85, "distract_prob": 0.4}))
        return {}

    real = trainer.fine_tune

    def fine_tune(model, data, method, domain, cfg, **kw):
        if method == "all_data" and cfg.seed in (0, 2):
            raise TrainingError(f"training stopped: the all_data loss is inf at epoch 1, step 4 (seed {cfg.seed})")
        return real(model, data, method, domain, cfg, **kw)

    monkeypatch.setattr(focus_drake.runs.collect, "collect_dataset", fake_collect)
    monkeypatch.setattr(trainer, "fine_tune", fine_tune)
    config = ValidationConfig(source_trajectories=8, target_train_trajectories=6,
                              target_validation_trajectories=3, hidden=(16, 16), pretrain_epochs=3,
                              finetune_epochs=2, seeds=(0, 1, 2), validation_transitions=30,
                              bootstrap_samples=50)
    run = tmp_path / "run"
    results = run_validation(config, run, progress=False, log=lambda *_: None)
    d = results["diverged"]["all_data"]
    assert d["seeds"] == [0, 2] and d["finished_seeds"] == [1] and len(d["finished_mean_error"]) == 1
    assert "seed 2" in d["errors"][1]
    assert sorted(results["methods"]) == ["focus", "low_initial_error"]
    assert list(results["focus_vs"]) == ["low_initial_error"]
    assert results["claim_holds"] in (None, False)  # never True: all_data was not compared
    assert sorted(np.load(run / "errors.npz").files) == ["focus", "low_initial_error", "pretrained", "seeds"]
    report = (run / "report.txt").read_text()
    assert "all_data: the fine-tune diverged in seeds 0, 2" in report
    assert "FOCUS vs all_data" not in report and "HOLDS" not in report
    assert (run / "fig3_validation_error.png").exists()
    # experiments/validation_report.py renders the same report from the run's files; a run made
    # with fewer baselines (methods: focus, low_initial_error) reads "not run", never HOLDS
    mod = load_script("experiments/validation_report.py")
    assert mod.main([str(run), "--out", str(tmp_path / "again.txt")]) == 0
    assert (tmp_path / "again.txt").read_text() == report
    assert mod.main([str(run), "--out", str(tmp_path / "again.txt")]) == 2  # never overwritten
    import json

    fewer = tmp_path / "fewer"
    fewer.mkdir()
    res = json.loads((run / "results.json").read_text())
    res.pop("diverged")
    res["claim_holds"] = True  # as such a run recorded it before
    (fewer / "results.json").write_text(json.dumps(res))
    (fewer / "config.json").write_text((run / "config.json").read_text())
    assert mod.main([str(fewer), "--out", str(tmp_path / "fewer.txt")]) == 0
    claim = (tmp_path / "fewer.txt").read_text().splitlines()[-1]
    assert claim.endswith("not compared with all_data (not run)") or re.search(r": (NOT CONFIRMED|DOES NOT HOLD) \(", claim)


def test_the_claim_is_true_only_when_every_baseline_was_run_and_beaten():
    from focus_drake.runs.validation.report import claim_verdict, claim_words, untested_baselines

    summary = {"focus": {"mean_error": 0.05}, "all_data": {"mean_error": 0.08},
               "low_initial_error": {"mean_error": 0.09}}
    strong = {"p_two_sided": 1e-6}
    both = {"all_data": strong, "low_initial_error": strong}
    assert claim_verdict(summary, both, {}) is True
    # a baseline not run, or diverged: held where tested, not tested as stated
    only_lie = {m: s for m, s in summary.items() if m != "all_data"}
    assert claim_verdict(only_lie, {"low_initial_error": strong}, {}) is None
    assert claim_verdict(only_lie, {"low_initial_error": strong}, {"all_data": {}}) is None
    assert untested_baselines(only_lie, {"all_data": {}}) == {"all_data": "diverged"}
    assert untested_baselines(only_lie, {}) == {"all_data": "not run"}
    assert untested_baselines(summary, {}) == {}
    # a failure against any compared baseline is a failure, whatever was left out
    assert claim_verdict(only_lie, {"low_initial_error": {"p_two_sided": 0.2}}, {}) is False
    worse = {**summary, "low_initial_error": {"mean_error": 0.04}}
    assert claim_verdict(worse, both, {}) is False
    words = claim_words({"claim_holds": None, "methods": only_lie, "focus_vs": {"low_initial_error": {}},
                         "diverged": {"all_data": {}}})
    assert words == ("NOT TESTED as stated: holds against low_initial_error; not compared with "
                     "all_data (diverged)")
    no_lie = {m: s for m, s in summary.items() if m != "low_initial_error"}
    assert claim_words({"claim_holds": None, "methods": no_lie, "focus_vs": {"all_data": {}},
                        "diverged": {}}).endswith("low_initial_error (not run)")
    assert claim_words({"claim_holds": False, "focus_vs": {}}) == "NOT CONFIRMED"
    # Where the rule failed, in words: not confirmed is not refuted (a small run can miss
    # p < 1e-4 with FOCUS ahead; a new-user trial read "DOES NOT HOLD" as a refutation).
    close = {"all_data": {"p_two_sided": 1.3e-4}, "low_initial_error": strong}
    assert claim_verdict(summary, close, {}) is False
    assert claim_words({"claim_holds": False, "methods": summary, "focus_vs": close}) == \
        "NOT CONFIRMED (against all_data p = 1.30e-04, not < 1e-4)"
    # FOCUS's mean above a baseline's at p < 1e-4: the data go the other way
    assert claim_words({"claim_holds": False, "methods": worse, "focus_vs": both}) == \
        "DOES NOT HOLD (FOCUS's mean error is not below low_initial_error's, p = 1.00e-06)"
    weak = {"all_data": strong, "low_initial_error": {"p_two_sided": 0.2}}
    assert claim_words({"claim_holds": False, "methods": worse, "focus_vs": weak}) == \
        "NOT CONFIRMED (FOCUS's mean error is not below low_initial_error's, p = 0.2000)"


def test_a_run_on_given_data_says_what_it_used_and_which_settings_it_did_not(tmp_path):
    """With the data folders given, config.json still holds the collection settings (for
    --config), but results.json and the report say which went unused and what the data were (a
    new-user trial read config.json's 63 trajectories as the run's); the validation cap says it
    kept all there were."""
    import json

    from focus_drake.runs.validation.config import ValidationConfig, unused_settings
    from focus_drake.runs.validation.run import run_validation

    folders = {}
    for key, seed, n, kw in (("source", 100, 6, {}), ("train", 101, 4, {"follow": 0.85, "distract_prob": 0.4}),
                             ("val", 102, 3, {"follow": 0.85, "distract_prob": 0.4})):
        folders[key] = tmp_path / key
        folders[key].mkdir()
        _write_toy_dataset(folders[key], seed, n, **kw)
    config = ValidationConfig(source_data=str(folders["source"]), target_train_data=str(folders["train"]),
                              target_validation_data=str(folders["val"]), hidden=(16, 16), pretrain_epochs=2,
                              finetune_epochs=2, seeds=(0,), validation_transitions=10_000, bootstrap_samples=50)
    results = run_validation(config, tmp_path / "run", progress=False, log=lambda *_: None)
    unused = ["source_trajectories", "target_train_trajectories", "target_validation_trajectories",
              "actions_per_trajectory"]
    assert results["unused_settings"] == unused == unused_settings(config)
    assert results["datasets_used"]["target_train"] == {"folder": str(folders["train"]), "scenario": "toy",
                                                        "trajectories": None, "seed": None,
                                                        "actions_per_trajectory": None}
    assert results["validation_transitions_available"] == results["validation_transitions"] < 10_000
    report = (tmp_path / "run" / "report.txt").read_text()
    assert "not used by this run (data or model given; config.json keeps them for --config): " + \
        ", ".join(unused) in report
    assert f"data: source {folders['source']} (toy, ? trajectories, seed ?)" in report
    assert "(all there were; validation_transitions 10000 is a cap)" in report
    assert json.loads((tmp_path / "run" / "config.json").read_text())["target_train_trajectories"] == 63
    # a pre-trained model given: the pre-training settings and the source scene go unused too,
    # and a source folder given beside it is not read; collecting uses them all
    model = ["hidden", "pretrain_epochs", "pretrain_batch_size", "pretrain_validation_fraction", "source_scenario"]
    assert unused_settings(ValidationConfig(pretrained_model="source_rope")) == model + ["source_trajectories"]
    assert unused_settings(ValidationConfig(pretrained_model="source_rope", source_data="S")) == \
        model + ["source_data", "source_trajectories"]
    assert unused_settings(ValidationConfig()) == []
    from focus_drake.runs.validation.data import figure_scene

    assert figure_scene(results["datasets_used"]["target_validation"], config) == "toy, 1 seed"
    assert figure_scene(None, ValidationConfig(small=True, seeds=(0, 1))) == "target_rope, 2 seeds, --small run: not a result"


def test_a_model_given_beside_source_data_reads_no_source_data(tmp_path):
    """With a pre-trained model, a source folder given too is not read (datasets has no source)."""
    from focus_drake.runs.validation.config import ValidationConfig
    from focus_drake.runs.validation.data import prepare_datasets

    config = ValidationConfig(pretrained_model="source_rope", source_data=str(tmp_path / "never_read"),
                              target_train_data=str(tmp_path / "a"), target_validation_data=str(tmp_path / "b"))
    assert prepare_datasets(config, tmp_path / "run", progress=False) == {
        "source": None, "target_train": str(tmp_path / "a"), "target_validation": str(tmp_path / "b")}


def test_validate_methods_flag_chooses_the_methods(capsys):
    """``validate --methods focus,all_data`` (a subset took editing config.json before); a wrong
    name or one without focus is one line naming the flag."""
    from focus_drake.cli import build_parser, main
    from focus_drake.commands import validate as validate_cmd

    config = validate_cmd.build_config(build_parser().parse_args(["validate", "--methods", "focus,all_data"]))
    assert config.methods == ("focus", "all_data")
    assert validate_cmd.build_config(build_parser().parse_args(["validate"])).methods == \
        ("focus", "all_data", "low_initial_error")
    for bad, words in (("foucs,all_data", "unknown foucs; known: focus, all_data, low_initial_error"),
                       ("all_data", "include focus"), ("focus,focus,all_data", "focus listed twice")):
        with pytest.raises(SystemExit) as stop:
            main(["validate", "--methods", bad])
        assert stop.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert err.startswith("focus-drake validate: error: argument --methods: ") and words in err, err


def test_validate_config_and_small_together_is_one_line(tmp_path, capsys):
    """``--config X --small`` ran X's sizes and ignored --small without a word (a review)."""
    from focus_drake.cli import main

    (tmp_path / "config.json").write_text("{}")
    assert main(["validate", "--config", str(tmp_path / "config.json"), "--small"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "give --config or --small, not both" in err, err


def test_unused_settings_match_what_prepare_datasets_does_in_every_combination(tmp_path, monkeypatch):
    """For each of the 16 combinations of the three folders and the model given or not, the
    settings reported unused are exactly those prepare_datasets did not use: a dataset's
    trajectory count where it was not collected, actions_per_trajectory where nothing was, the
    pre-training settings and a source folder given where the model is given."""
    import itertools

    from focus_drake.runs.validation import data as data_module
    from focus_drake.runs.validation.config import ValidationConfig, unused_settings

    calls = []
    monkeypatch.setattr(data_module, "_collect", lambda scenario, n, out_dir, seed, actions, progress:
                        calls.append((out_dir.name, scenario, n, seed, actions)) or str(out_dir))
    count_field = {"source": "source_trajectories", "target_train": "target_train_trajectories",
                   "target_validation": "target_validation_trajectories"}
    for source, train, val, model in itertools.product((None, "S"), (None, "T"), (None, "V"), (None, "source_rope")):
        calls.clear()
        config = ValidationConfig(source_data=source, target_train_data=train, target_validation_data=val,
                                  pretrained_model=model, source_trajectories=7, target_train_trajectories=5,
                                  target_validation_trajectories=3, collect_seeds=(10, 11, 12),
                                  actions_per_trajectory=9)
        folders = data_module.prepare_datasets(config, tmp_path, progress=False)
        collected = {name for name, *_ in calls}
        assert sorted(calls) == sorted(
            (key, config.source_scenario if key == "source" else config.target_scenario,
             getattr(config, count_field[key]), 10 + i, 9)
            for i, key in enumerate(count_field) if key in collected)
        expected = []
        if model:
            assert folders["source"] is None and "source" not in collected
            expected += ["hidden", "pretrain_epochs", "pretrain_batch_size", "pretrain_validation_fraction",
                         "source_scenario"] + (["source_data"] if source else [])
        for key, given in zip(count_field, (source, train, val)):
            if key not in collected:
                expected.append(count_field[key])
                assert folders[key] == (None if key == "source" and model else given)
        if not collected:
            expected.append("actions_per_trajectory")
        assert unused_settings(config) == expected, (source, train, val, model)
