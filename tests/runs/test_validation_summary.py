"""experiments/validation_summary.py on a real (toy-data) validation run: the per-epoch record
agrees with the run's own results, and a folder that is not a finished run is one line, exit 2."""

import json
from pathlib import Path

import numpy as np

from focus_drake.data import save_trajectory

from toy_data import toy_trajectories
from repo_scripts import load_script  # tests/support


def _load():
    return load_script("experiments/validation_summary.py")


def _toy(folder: Path, seed: int, n: int, **kw) -> str:
    folder.mkdir(parents=True)
    for k, tr in enumerate(toy_trajectories(seed, n_traj=n, steps=10, **kw)):
        save_trajectory(folder, k, tr["states"], tr["actions"], tr["contact"])
    (folder / "manifest.json").write_text(json.dumps({"domain": "rope", "scenario": "toy"}))
    return str(folder)


def test_summary_of_a_validation_run(tmp_path, capsys):
    from focus_drake.runs.validation.config import ValidationConfig
    from focus_drake.runs.validation.run import run_validation

    config = ValidationConfig(
        source_data=_toy(tmp_path / "src", 1, 12),
        target_train_data=_toy(tmp_path / "tt", 2, 8, follow=0.85, distract_prob=0.4),
        target_validation_data=_toy(tmp_path / "tv", 3, 4, follow=0.85, distract_prob=0.4),
        hidden=(32, 32), pretrain_epochs=3, finetune_epochs=3, seeds=(0, 1),
        validation_transitions=None, bootstrap_samples=200)
    run = tmp_path / "run"
    results = run_validation(config, run, progress=False, log=lambda *_: None)
    mod = _load()
    out = tmp_path / "summary"
    assert mod.main([str(run), str(run), "--per-epoch-into", str(out), str(tmp_path / "b"),
                     "--figure", str(tmp_path / "s.png"), "--json", str(tmp_path / "s.json"),
                     "--labels", "a,b"]) == 0
    per_epoch = json.loads((out / "per_epoch.json").read_text())
    focus = per_epoch["methods"]["focus"]["fraction_below_gamma_per_epoch"]
    assert np.allclose(focus["mean"], results["focus_fraction_below_gamma_per_epoch"], atol=1e-4)
    assert len(focus["per_seed"]) == 2 and len(focus["mean"]) == 4  # epochs 0..3
    assert all(lo <= m <= hi for lo, m, hi in zip(focus["min"], focus["mean"], focus["max"]))
    hist = np.array(per_epoch["focus_weights"]["histogram_per_epoch_mean_over_seeds"])
    assert hist.shape == (4, 20) and np.allclose(hist.sum(axis=1), results["train_transitions"], atol=0.5)
    assert per_epoch["gamma"] == results["gamma"]
    summary = json.loads((tmp_path / "s.json").read_text())["runs"]
    assert summary["a"]["methods"]["focus"]["mean_error"] == results["methods"]["focus"]["mean_error"]
    assert summary["a"]["claim_holds"] == results["claim_holds"]
    assert (tmp_path / "s.png").stat().st_size > 1000
    # not a finished run: one line naming the folder and the missing file
    capsys.readouterr()
    assert mod.main([str(tmp_path / "src")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "src" in err[0] and "results.json" in err[0]
