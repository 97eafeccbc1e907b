"""The offline validation's logic end to end, with collection replaced by the toy rope (not a
result; the real runs: docs/results/validation_*)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from toy_data import write_toy_dataset as _write_toy_dataset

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
