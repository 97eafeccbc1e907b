"""The generic FOCUS pipeline on the plant-watering domain: tasks, the planning problem, the
online loop and the offline validation, end to end on tiny settings (real physics, real
training, real planning)."""

import json

import numpy as np
import pytest
import torch

from focus_drake.runs.collect import collect_dataset
from focus_drake.data import load_transitions
from focus_drake.water.env import WaterEnvironment
from focus_drake.water.planning import make_water_planning_problem
from focus_drake.water.scenario import load_watering_scenario


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """A tiny source dataset and a small model pre-trained on it for real."""
    from focus_drake.domains.base import get_domain
    from focus_drake.learning.checkpoint import save_dynamics
    from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
    from focus_drake.learning.trainer import pretrain, pretrain_config

    torch.set_num_threads(1)
    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("water_pipeline")
    collect_dataset("source_watering", 6, root / "source", seed=0, actions_per_trajectory=12, progress=False)
    domain = get_domain("water")
    model = DynamicsModel(domain, DynamicsConfig(hidden=(64, 64)))
    pretrain(model, load_transitions(root / "source"), domain, pretrain_config(epochs=30, batch_size=16))
    path = root / "pretrained.pt"
    save_dynamics(model, path)
    return root, path


@pytest.fixture(scope="module")
def target_env():
    return WaterEnvironment("target_watering")


def test_tasks_come_from_the_scenario_and_reset_to_their_start(target_env):
    tasks = target_env.tasks()
    assert [t.name for t in tasks] == ["centre", "back_left", "near_right", "target_moved"]
    assert all(t.goal == (0.75, 0.02) for t in tasks)
    for task in tasks:
        s = target_env.reset_to_task(task)
        np.testing.assert_allclose(s[[0, 1]], task.container_start, atol=1e-9)
        np.testing.assert_allclose(s[4:7], task.target_position, atol=1e-9)
        assert s[3] == 0.0 and s[7] == 1.0 and s[8] == 0.0
        assert not target_env.domain.goal_reached(s[None], np.asarray(task.goal))[0]
    # The moved target (and its plant) really moved: a pour aimed at the moved opening fills it
    # and reaches the task's goal.
    moved = tasks[3]
    target_env.reset_to_task(moved)
    target_env.step([0.2, moved.target_position[1], 0.0])
    tr = target_env.step([0.2, moved.target_position[1], 1.7])
    assert not tr.contact
    assert target_env.domain.goal_reached(tr.next_state[None], np.asarray(moved.goal))[0]
    # A plain reset goes back to the scenario's target.
    np.testing.assert_allclose(target_env.reset()[4:7], target_env.scenario.target.position)


def test_bad_task_names_the_field(tmp_path):
    from focus_drake.paths import scenarios_dir
    from focus_drake.errors import ScenarioError

    path = tmp_path / "bad_task.yaml"
    base = (scenarios_dir() / "source_watering.yaml").read_text()
    path.write_text(base.replace("goal: [0.75, 0.02]}", "goal: [1.5, 0.02]}", 1))
    with pytest.raises((ValueError, ScenarioError), match=r"tasks\[0\]\.goal"):
        load_watering_scenario(path)


def test_planning_problem_samples_around_the_pose_inside_the_workspace(target_env):
    s = target_env.scenario
    problem = make_water_planning_problem(s, max_steps=3)
    state = target_env.reset_to_task(target_env.tasks()[1])
    rng = np.random.default_rng(0)
    actions, steps = problem.sample_actions(state, 500, rng)
    assert actions.shape == (500, 3) and steps.shape == (500,)
    assert steps.min() == 1 and steps.max() == 3
    ws = s.workspace
    lo, hi = np.array([ws.x[0], ws.y[0], ws.angle[0]]), np.array([ws.x[1], ws.y[1], ws.angle[1]])
    assert np.all(actions >= lo) and np.all(actions <= hi)
    delta = actions - state[[0, 1, 3]]
    assert np.linalg.norm(delta[:, :2], axis=1).max() <= s.planning.max_displacement_xy + 1e-12
    assert np.abs(delta[:, 2]).max() <= s.planning.max_delta_angle + 1e-12
    assert delta[:, 2].max() > 0.5  # tilts toward pouring are proposed
    states = np.repeat(state[None], 500, axis=0)
    assert problem.feasible(states, actions, states).all()
    bad = actions.copy()
    bad[0, 0] = ws.x[1] + 0.01
    bad_next = states.copy()
    bad_next[1, 3] = ws.angle[1] + 0.2  # predicted tilt far outside the workspace
    ok = problem.feasible(states, bad, bad_next)
    assert not ok[0] and not ok[1] and ok[2:].all()
    proj = problem.projection(states[:2])
    assert proj.shape == (2, 4)
    target = problem.sample_target(rng)
    assert target.shape == (4,) and 0.0 <= target[3] <= s.planning.volume_scale


def test_planner_finds_a_pour_with_a_model_that_knows_pouring(target_env):
    """The projection and target sampler make the RRT explore pours: with the true outcome of
    a pour from beside the target as its model, the planner reaches the goal."""
    from focus_drake.planning.rrt import PlannerConfig, plan

    class PourModel:
        # Upright: the container goes to the action; tilted past 1.4 rad with the lip over the
        # target's near side (x in [0.15, 0.30]): 90% of the water goes into the target.
        def predict(self, states, actions):
            nxt = np.array(states, dtype=float)
            nxt[:, [0, 1, 3]] = actions
            pour = (actions[:, 2] > 1.4) & (actions[:, 0] > 0.15) & (actions[:, 0] < 0.30)
            moved = nxt[pour, 7] * 0.9
            nxt[pour, 7] -= moved
            nxt[pour, 8] += moved
            return nxt

    problem = target_env.planning_problem(max_steps=1)
    task = target_env.tasks()[0]
    start = target_env.reset_to_task(task)
    p = plan(start, np.asarray(task.goal), PourModel(), None, problem.feasible, problem.sample_actions,
             target_env.domain, PlannerConfig(max_extensions=400, num_candidates=32, time_limit_s=60.0),
             np.random.default_rng(1), projection=problem.projection, sample_target=problem.sample_target,
             action_norm=problem.action_norm)
    assert p.reached_goal and p.goal_distance == 0.0
    assert 1 <= len(p.actions) <= 10


def test_online_pipeline_on_water_end_to_end(source, tmp_path):
    from focus_drake.cli import main
    from focus_drake.learning.mde.estimator import ModelDeviationEstimator
    from focus_drake.runs.online.run_folder import read_episode_rows

    _root, model = source
    run_dir = tmp_path / "online"
    rc = main(["online", "--run", str(run_dir), "--scenario", "target_watering", "--pretrained", str(model),
               "--method", "focus", "--iterations", "2", "--episodes-per-iteration", "2",
               "--attempts-per-episode", "2", "--max-actions-per-plan", "4", "--planner-time-limit-s", "120",
               "--planner-max-extensions", "40", "--planner-num-candidates", "16",
               "--planner-smoothing-tries", "3", "--dynamics-epochs", "1", "--mde-epochs-initial", "2",
               "--mde-epochs", "1", "--phi", "5j+3", "--seed", "2", "--no-progress"])
    assert rc == 0
    cfg = json.loads((run_dir / "config.json").read_text())["config"]
    assert cfg["scenario"] == "target_watering" and cfg["phi"] == "5j+3"
    rows = read_episode_rows(run_dir)
    assert len(rows) == 4 and [r["iteration"] for r in rows] == [0, 0, 1, 1]
    assert [r["task"] for r in rows] == ["centre", "back_left", "near_right", "target_moved"]
    assert all(r["plans"] >= 1 for r in rows)
    for r in rows:
        # missing (<= 0.75) + excess spilled (<= 0.98) + approach term (0.02/m x < 1 m)
        assert 0.0 <= r["final_goal_distance"] <= 0.75 + 0.98 + 0.02
        assert (r["final_goal_distance"] == 0.0) == r["success"]
        assert isinstance(r["success"], bool)
    data = load_transitions(run_dir / "data")
    assert len(data) == sum(r["transitions"] for r in rows) > 0  # plans that miss the goal still move
    # Executed volumes are fractions that add up to at most 1 (the rest is spilled).
    assert np.all(data.next_states[:, 7:9] >= -1e-12)
    assert np.all(data.next_states[:, 7] + data.next_states[:, 8] <= 1.0 + 1e-9)
    for it in (0, 1):
        rec = json.loads((run_dir / "iterations" / f"iteration_{it:03d}.json").read_text())
        assert rec["transitions"] > 0
        acc = rec["mde"]["accuracy_at_d_max"]  # None (undefined): no label below d_max
        assert acc is None or 0.0 <= acc <= 1.0
        assert 0.0 <= rec["fraction_below_gamma"] <= 1.0
        mde = ModelDeviationEstimator.load(run_dir / "models" / f"mde_{it:03d}.pt", "water")
        assert mde.config.use_voxels is False
    assert "scenario target_watering" in (run_dir / "report.txt").read_text()


def test_validation_pipeline_on_water_end_to_end(source, tmp_path, capsys):
    from focus_drake.cli import main

    root, model = source
    out = tmp_path / "validate"
    rc = main(["validate", "--out", str(out), "--source-data", str(root / "source"), "--model", str(model),
               "--target-scenario", "target_watering", "--source-scenario", "source_watering",
               "--target-train-trajectories", "3", "--target-validation-trajectories", "2", "--actions", "10",
               "--seeds", "2", "--epochs", "2", "--phi", "5j+3", "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    results = json.loads((out / "results.json").read_text())
    assert results["domain"] == "water" and results["gamma"] == pytest.approx(0.10)
    assert results["gamma_source"].startswith("domain default")  # the fixture's model is uncalibrated
    assert results["train_transitions"] == 30
    assert 0 < results["validation_transitions"] <= 20
    assert set(results["methods"]) == {"focus", "all_data", "low_initial_error"}
    for m, s in results["methods"].items():
        assert 0.0 < s["mean_error"] < 2.0 and s["ci95"][0] <= s["mean_error"] <= s["ci95"][1]
        assert len(s["per_seed_mean_error"]) == 2
    for b in ("all_data", "low_initial_error"):
        assert 0.0 <= results["focus_vs"][b]["p_two_sided"] <= 1.0
    errors = np.load(out / "errors.npz")
    assert errors["focus"].shape == (2, results["validation_transitions"])
    for name in ("report.txt", "fig3_validation_error.png", "fig7_weights.png", "config.json"):
        assert (out / name).exists(), name
    assert "domain water" in (out / "report.txt").read_text()
