"""experiments/markov_floor.py: the Markov-floor measurement runs, restores clones exactly, and
finds the quasi-static rope (and the watering scene) Markov; bad input is one line."""

import json

import pytest

from repo_scripts import load_script  # tests/support


@pytest.fixture(scope="module")
def markov_floor():
    return load_script("experiments/markov_floor.py")


def _run(markov_floor, tmp_path, capsys, *args):
    out = tmp_path / "floor.json"
    assert markov_floor.main([*args, "--transitions", "2", "--no-progress", "--json", str(out)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    return json.loads(out.read_text())["summary"], lines


def test_rope_floor_after_quasi_static_settle(markov_floor, tmp_path, capsys):
    s, lines = _run(markov_floor, tmp_path, capsys, "--scenario", "source_rope", "--long-settle", "0.5")
    assert s["transitions"] == 2 and s["restore_check_max_abs"] == 0.0
    # Headlines last, `name value`.
    assert [line.split()[0] for line in lines[-3:]] == ["rest_distance_mean", "rest_distance_p90",
                                                        "settle_seconds_mean"]
    assert any(line.startswith("hidden_velocity_effect_p90 ") for line in lines[-8:])
    assert s["hidden_velocity_effect_p90"] < 0.01
    assert s["settle_end_speed_p90"] < 2 * 0.003
    assert 0.3 <= s["settle_seconds_mean"] <= 4.0


def test_water_floor(markov_floor, tmp_path, capsys):
    s, lines = _run(markov_floor, tmp_path, capsys, "--scenario", "source_watering")
    assert s["restore_check_max_abs"] == 0.0 and s["hidden_velocity_effect_p90"] < 1e-3
    assert lines[-1].startswith("hidden_velocity_effect_p90 ")


@pytest.mark.parametrize("args, expected", [
    (["--scenario", "source_rope", "--set", "settle_damping"], "--set settle_damping: expected FIELD=NUMBER"),
    (["--scenario", "source_rope", "--set", "settle_time_max=0.1"], "settle_time_max: must be > 0"),
    (["--scenario", "no_such_scene"], "scenario file not found"),
])
def test_bad_input_is_one_line(markov_floor, capsys, args, expected):
    assert markov_floor.main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0]
