"""Every script in examples/ runs (short simulations, small planning budgets)."""

from pathlib import Path

import numpy as np
import pytest

from repo_scripts import load_script  # tests/support

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def load(name):
    return load_script(f"examples/{name}.py", f"example_{name}")


@pytest.fixture(autouse=True)
def _meshcat_allowed(monkeypatch):
    # Meshcat serves on 127.0.0.1; nothing is downloaded.
    monkeypatch.setenv("DRAKE_ALLOW_NETWORK", "meshcat")


def test_every_example_is_tested():
    tested = {"station_in_your_diagram", "plan_execute_replan", "bimanual_controller"}
    assert {p.stem for p in EXAMPLES.glob("*.py")} == tested


def test_station_in_your_diagram(tmp_path):
    out = tmp_path / "station.html"
    summary = load("station_in_your_diagram").main(["--duration", "3", "--record", str(out)])
    assert summary["samples"] >= 60
    # The grippers followed the action source (10 cm forward and up at 0.1 m/s, not all the
    # way in 3 s) and the rope's middle hung below them throughout.
    assert 0.03 < summary["max_gripper_travel"] < 0.11
    assert summary["highest_middle_z"] < 1.0
    assert out.stat().st_size > 100_000


def test_plan_execute_replan_uses_the_shipped_pair_by_default():
    """Without --quick-model: the shipped source_rope and the MDE trained for it (bay_rope_mde,
    loaded by name), said so, and accepted by the MDE system's pairing check."""
    from focus_drake.paths import pretrained_dir
    from focus_drake.rope.scenario import load_scenario
    from focus_drake.systems import ModelDeviationEstimatorSystem

    example = load("plan_execute_replan")
    dynamics, mde, origin, mde_origin = example.make_models(load_scenario("source_rope"), quick=False)
    assert origin == str(pretrained_dir() / "source_rope.pt")
    assert mde_origin.startswith("the shipped bay_rope_mde, trained for source_rope")
    assert mde.dynamics_name == "source_rope" and mde.scene is None  # free space here
    ModelDeviationEstimatorSystem(mde, dynamics)  # the pairing check passes


def test_plan_execute_replan_in_one_diagram():
    # The stand-in pair, which plans edges in this scene (the shipped MDE trusts almost none
    # in free space: models/pretrained/bay_rope_mde.md), so the loop executes and replans.
    summary = load("plan_execute_replan").main(
        ["--duration", "6", "--max-extensions", "150", "--plan-seconds", "3", "--quick-model"])
    assert summary["dynamics"] == "quick stand-in trained on the analytic rope model"
    assert summary["mde"].startswith("quick stand-in")
    # The executor held the grippers where they were (not the origin) until the first plan.
    np.testing.assert_allclose(summary["initial_grippers"], [0.0, 0.25, 1.0, 0.0, -0.25, 1.0])
    assert summary["plans"] >= 2  # planned, executed, replanned
    assert summary["action_changes"] >= 1
    assert np.all(np.isfinite(summary["predicted_errors"])) and summary["predicted_errors"].min() >= 0


def test_bimanual_controller_on_your_own_plant():
    summary = load("bimanual_controller").main([])
    assert summary["status"] == "reached"
    np.testing.assert_allclose(summary["tools"], summary["target"], atol=5e-3)
