"""experiments/dynamics_gap.py: bad input is one line and exit 2 before any simulation; --model
takes a shipped model's name; --plot draws finished results."""

import json
import sys

import pytest

from repo_scripts import load_script  # tests/support


def _load():
    return load_script("experiments/dynamics_gap.py")


def _run(monkeypatch, *argv):
    mod = _load()
    monkeypatch.setattr(sys, "argv", ["dynamics_gap.py", *argv])
    return mod, mod.main()


@pytest.mark.parametrize("argv, words", [
    (("--model", "no_such_model"), ["--model", "no_such_model", "source_rope"]),
    (("--target-data", "/nonexistent/folder"), ["--target-data", "/nonexistent/folder", "manifest.json"]),
])
def test_bad_input_is_one_line(monkeypatch, capsys, tmp_path, argv, words):
    _, rc = _run(monkeypatch, *argv, "--out", str(tmp_path / "x.json"))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and all(w in err[0] for w in words), err
    assert not (tmp_path / "x.json").exists()


def test_model_name_resolves_and_gamma_is_the_checkpoints():
    mod = _load()
    from focus_drake.domains.base import get_domain
    from focus_drake.learning.checkpoint import load_dynamics

    path = str(mod.resolve_model_path("source_rope"))
    assert path.endswith("models/pretrained/source_rope.pt")
    gamma, source = mod._calibrated_gamma(path, get_domain("rope"))
    assert gamma == pytest.approx(load_dynamics("source_rope").thresholds["gamma"])
    assert "p97" in source and gamma < mod.ORIGINAL_GAMMA


def test_plot(monkeypatch, capsys, tmp_path):
    row = {"target_data": "/x/physics_target_rope_seed2", "transitions": 3, "gamma": 0.05,
           "gaps": [0.01, 0.2, 0.6], "model_errors": [0.02, 0.04, 0.3]}
    (tmp_path / "a.json").write_text(json.dumps(row))
    _, rc = _run(monkeypatch, "--plot", str(tmp_path / "a.json"), "--out", str(tmp_path / "a.png"))
    assert rc == 0 and (tmp_path / "a.png").stat().st_size > 1000
    (tmp_path / "b.json").write_text(json.dumps({"results": []}))
    capsys.readouterr()
    _, rc = _run(monkeypatch, "--plot", str(tmp_path / "b.json"), "--out", str(tmp_path / "b.png"))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "b.json" in err[0]
