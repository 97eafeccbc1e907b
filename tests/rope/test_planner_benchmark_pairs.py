"""`benchmarks/planner_speed.py --pair`: the shipped online-study model pairs load and plan."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("pair", ["focus_it7", "phi_const_it7"])
def test_pair_files_are_a_dynamics_model_and_its_mde(pair):
    from focus_drake.domains.base import get_domain
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.learning.mde.estimator import ModelDeviationEstimator

    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import planner_speed
    finally:
        sys.path.pop(0)
    dyn, mde = planner_speed.PAIRS[pair]
    domain = get_domain("rope")
    dynamics = load_dynamics(ROOT / "models" / "benchmark" / dyn, domain)
    estimator = ModelDeviationEstimator.load(ROOT / "models" / "benchmark" / mde, domain)
    assert dynamics is not None and estimator.crop_spec is not None


def test_pair_benchmark_prints_the_with_mde_figures():
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "planner_speed.py"), "--pair", "phi_const_it7",
         "--goals", "1", "--ompl-extensions", "3", "--ompl-seconds", "0.5", "--bf16", "on"],
        capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = dict(line.split(" ", 1) for line in out.stdout.splitlines()
                 if line and " " in line and line.split(" ", 1)[0].islower()
                 and line.split(" ", 1)[0].replace("_", "").isalnum())
    for key in ("with_mde_propagations_per_s", "median_plan_seconds",
                "ompl_style_batch1_propagations_per_s", "with_mde_vs_ompl_style_ratio"):
        assert float(lines[key]) > 0, key
    # OMPL's control RRT where the optional `bench` extra is installed, else one line says so.
    try:
        import ompl.control  # noqa: F401
        assert float(lines["ompl_rrt_propagations_per_s"]) > 0
        assert float(lines["with_mde_vs_ompl_rrt_ratio"]) > 0
    except ImportError:
        assert "ompl_rrt_propagations_per_s" not in lines
        assert "OMPL is not installed (pip install 'ompl==2.0.1'" in out.stderr
    # bf16 (--bf16 on): native where the CPU has it, emulated (and named so) elsewhere.
    from focus_drake.learning.precision import native_bf16

    suffix = "_bf16" if native_bf16() else "_bf16_emulated"
    for key in ("with_mde_propagations_per_s", "median_plan_seconds", "batched_propagations_per_s"):
        assert float(lines[key + suffix]) > 0, key + suffix
    assert "target_rope_soft" in out.stdout and "d_max 0.02553" in out.stdout
    assert "time limit 5.0 s" in out.stdout


def test_pair_refuses_the_flags_it_sets():
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "planner_speed.py"), "--pair", "focus_it7",
         "--model", "source_rope", "--plan-time-limit", "3"],
        capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.strip().splitlines()[-1].endswith("drop --model, --plan-time-limit")
