"""experiments/mde_unselected.py (exploratory): the plan's reading rule and its input checks."""

from pathlib import Path

import pytest

from repo_scripts import load_script  # tests/support

ROOT = Path(__file__).resolve().parents[2]


def _script():
    return load_script("experiments/mde_unselected.py")


def _cells(unselected, selected):
    return [{"unselected": {"free_ratio": u}, "selected": {"free_ratio": s}} for u, s in zip(unselected, selected)]


@pytest.mark.parametrize("unselected, selected, verdict", [
    ([1.0] * 30 + [0.5] * 10, [0.5] * 40, "S"),       # 30 calibrated, all of them optimistic when selected
    ([0.67] * 15 + [1.5] * 15 + [0.1] * 10, [0.1] * 40, "S"),  # the band's ends are inside it
    ([1.0] * 30 + [0.5] * 10, [0.5] * 29 + [0.7] + [0.5] * 10, "mixed"),  # one calibrated cell not below when selected
    ([1.0] * 29 + [0.5] * 11, [0.5] * 40, "mixed"),   # 29 of 40 is not enough
    ([0.5] * 30 + [1.0] * 10, [0.5] * 40, "M"),
    ([0.66] * 30 + [None] * 10, [0.5] * 40, "M"),     # cells without a free-space figure count for neither
    ([None] * 40, [0.5] * 40, "mixed"),
])
def test_the_plans_reading_rule(unselected, selected, verdict):
    r = _script().reading(_cells(unselected, selected))
    assert r["verdict"] == verdict and r["cells"] == 40


def test_bad_input_is_one_line(tmp_path, capsys):
    s = _script()
    heldout = ROOT / "docs" / "results" / "online_rope_v3" / "heldout_bay2_seed2"
    base = ["--runs", str(tmp_path / "runs"), "--digests", str(ROOT / "docs" / "results"), "--out", str(tmp_path / "out")]
    assert s.main([*base, "--heldout", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == f"mde_unselected: --heldout: {tmp_path} is not a dataset folder (no manifest.json)"
    assert s.main([*base, "--heldout", str(heldout)]) == 2
    assert capsys.readouterr().err.strip() == f"mde_unselected: --runs: {tmp_path / 'runs' / 'focus_seed200' / 'config.json'} is missing"
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "results.json").write_text("{}")
    assert s.main([*base, "--heldout", str(heldout)]) == 2
    assert capsys.readouterr().err.strip() == (f"mde_unselected: --out: {tmp_path / 'out' / 'results.json'} exists; "
                                               "choose another folder")
    assert (tmp_path / "out" / "results.json").read_text() == "{}" and not (tmp_path / "runs").exists()
