"""target_rope_bay2, the engine bay whose tasks leave room for free-space paths (issue 25 item 5).

Fast checks from exact geometry (Drake signed distance, focus_drake.rope.clearance): shipped by
name without changing the older scenarios' fingerprints, builds and simulates, every settled
start >= 10 cm from the scene, every goal point with a 5 cm (one MDE voxel) clearance for a rope
point sitting there, the passages as wide as that clearance needs and the left well narrower than
the rope's natural loop, the alternator above its goal, the snag features present, and witness
paths for every task that the robot can follow. The paths' executed clearance is measured by
experiments/scenario_clearance.py (docs/scenarios.md); it takes minutes, so it is not run here.
"""

from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from focus_drake.checks.integrity import scenario_hash
from focus_drake.paths import shipped_scenarios
from focus_drake.rope.clearance import SceneClearance, load_snag_checks, load_witness_paths, path_actions
from focus_drake.rope.env import RopeEnvironment, max_gripper_distance_along_motion
from focus_drake.rope.scenario import load_scenario
from focus_drake.checks.scenarios import scenario_to_yaml
from focus_drake.rope.station import MakeRopeStation

NAME = "target_rope_bay2"
REPO = Path(__file__).resolve().parents[2]
WITNESS = REPO / "experiments" / "clearance_paths" / f"{NAME}.yaml"
START_CLEARANCE = 0.10  # m, rope surface to scene surface
PATH_CLEARANCE = 0.05  # m: one voxel of the MDE's 5 cm crop (>= the 3 cm asked; 2 cm crops need less)


@pytest.fixture(scope="module")
def env():
    return RopeEnvironment(load_scenario(NAME))


@pytest.fixture(scope="module")
def clearance(env):
    return SceneClearance(env.station)


def test_shipped_by_name_and_the_older_scenarios_keep_their_fingerprints():
    assert NAME in shipped_scenarios()
    s = load_scenario(NAME)
    assert s.name == NAME and s.robot is not None and s.engine_bay.endswith("engine_bay_v2.sdf")
    assert "engine_bay" in scenario_to_yaml(s)
    # The new field is left out of the older scenarios' dumps, so their datasets still match.
    old = {"target_rope": "dff1f0c9394cd4fa", "target_rope_soft": "041015a8baa05385",
           "source_rope": "463a42a7bfe73da7"}
    for name, digest in old.items():
        assert "engine_bay" not in scenario_to_yaml(load_scenario(name))
        assert scenario_hash(load_scenario(name)) == digest, name


def test_engine_bay_field_is_checked(tmp_path):
    from focus_drake.errors import ScenarioError

    text = (REPO / "diagrams" / f"{NAME}.yaml").read_text()
    missing = text.replace("engine_bay_v2.sdf", "no_such_bay.sdf")
    with pytest.raises(ScenarioError, match=r"engine_bay: file not found: package://focus_drake/engine_bay/no_such_bay.sdf"):
        load_scenario("bad.yaml", text=missing)
    no_robot = ("name: x\nengine_bay: package://focus_drake/engine_bay/engine_bay_v2.sdf\n")
    with pytest.raises(ScenarioError, match=r"x.yaml: engine_bay: an engine bay needs the robot scene"):
        load_scenario("x.yaml", text=no_robot)


def test_station_builds_by_name_and_simulates_a_second():
    station = MakeRopeStation(NAME)
    simulator = Simulator(station)
    simulator.AdvanceTo(1.0)
    context = simulator.get_context()
    rope = station.GetOutputPort("rope_state").Eval(context)
    assert np.all(np.isfinite(rope)) and rope.shape == (75,)
    assert station.GetOutputPort("rope_contact").Eval(context)[0] == 0.0  # hangs clear of the bay
    assert SceneClearance(station).rope_clearance(context).distance > START_CLEARANCE


def test_every_settled_start_is_ten_centimetres_from_the_scene(env, clearance):
    starts = {(tuple(t.left_start), tuple(t.right_start)) for t in env.scenario.tasks}
    assert len(starts) == 3  # each settled once
    for left, right in sorted(starts):
        env.reset(left, right)
        c = clearance.rope_clearance(env.context)
        assert c.distance >= START_CLEARANCE, (left, right, c)


def test_snag_features_are_in_the_scene(clearance):
    assert set(clearance.snag_names) == {"snag_clip_hook_arm", "snag_clip_hook_tip", "snag_alternator_pulley",
                                         "snag_tower_lip", "snag_tower_lip_tip"}


def _free(env, clearance, point, direction):
    """Distance from ``point`` to the first scene surface along ``direction`` (sphere tracing
    on the exact signed distance), at most 0.5 m."""
    point, direction = np.asarray(point, float), np.asarray(direction, float)
    t = 0.0
    while t < 0.5:
        d = float(clearance.point_clearance(env.context, [point + t * direction])[0])
        if d < 1e-4:
            return t
        t += d
    return 0.5


def test_goals_have_a_voxel_of_clearance_and_sit_in_passages_or_under_the_protrusion(env, clearance):
    radius = env.scenario.rope.radius
    goals = {t.name: np.asarray(t.goal, float) for t in env.tasks()}
    assert set(goals) == {"front_slot", "front_right_floor", "under_alternator", "left_well",
                          "left_well_floor", "above_engine"}
    g = clearance.point_clearance(env.context, list(goals.values())) - radius
    assert g.min() >= PATH_CLEARANCE - 1e-6, dict(zip(goals, g.round(4)))
    x, y, z = np.eye(3)
    # The front slot: walls (hook, engine) on both sides along x, as wide as the clearance needs.
    back, front = _free(env, clearance, goals["front_slot"], -x), _free(env, clearance, goals["front_slot"], x)
    assert back < 0.15 and front < 0.15 and back + front >= 2 * (radius + PATH_CLEARANCE)
    # The left well: walls along y, wide enough; at the height of the loop's widest part narrower
    # than the rope's own loop (22 cm across when it hangs from close grippers, docs/scenarios.md)
    # with the clearance on both sides, so the rope must be turned to enter it clear.
    for name in ("left_well", "left_well_floor"):
        left, right = _free(env, clearance, goals[name], y), _free(env, clearance, goals[name], -y)
        assert left < 0.15 and right < 0.15 and left + right >= 2 * (radius + PATH_CLEARANCE)
    widest = goals["left_well"] * [1, 1, 0] + [0, 0, 0.55]
    across = _free(env, clearance, widest, y) + _free(env, clearance, widest, -y)
    assert across < 0.22 + 2 * (radius + PATH_CLEARANCE)
    # Under the alternator: the protrusion right above the goal, the floor below.
    up = goals["under_alternator"] + _free(env, clearance, goals["under_alternator"], z) * z + 1e-3 * z
    assert up[2] < 0.50
    assert clearance.point_clearance(env.context, [up])[0] <= 1e-3
    # Every goal is within the reach of the rope hanging below reachable grippers.
    left = np.array([[gx, gy + 0.14, gz + 0.32] for gx, gy, gz in goals.values()])
    right = np.array([[gx, gy - 0.14, gz + 0.32] for gx, gy, gz in goals.values()])
    assert env.station.reachable(left, right).all()


def test_witness_paths_cover_every_task_and_the_robot_can_follow_them(env):
    paths = load_witness_paths(WITNESS, NAME)
    s = env.scenario
    assert set(paths) == {t.name for t in s.tasks}
    lo, hi = np.asarray(s.workspace.lower), np.asarray(s.workspace.upper)
    limit = s.max_stretch_ratio * s.rope.length
    for task in env.tasks():
        start = np.concatenate([task.left_start, task.right_start])
        actions = path_actions(start, paths[task.name], s.random_actions.max_displacement)
        previous = np.vstack([start, actions[:-1]])
        step = np.maximum(np.linalg.norm(actions[:, :3] - previous[:, :3], axis=1),
                          np.linalg.norm(actions[:, 3:] - previous[:, 3:], axis=1))
        assert step.max() <= s.random_actions.max_displacement + 1e-9
        assert np.all(actions.reshape(-1, 3) >= lo) and np.all(actions.reshape(-1, 3) <= hi), task.name
        stretch = [max_gripper_distance_along_motion(p[:3], p[3:], a[:3], a[3:]) for p, a in zip(previous, actions)]
        assert max(stretch) <= limit, task.name
        assert env.station.reachable(actions[:, :3], actions[:, 3:]).all(), task.name


def test_snag_checks_name_a_task_and_a_snag_feature_of_the_scene(env, clearance):
    checks = load_snag_checks(WITNESS, NAME)
    assert checks, "at least one snag check (docs/scenarios.md: the clip hook holds a touching rope)"
    for check in checks.values():
        assert check["task"] in {t.name for t in env.tasks()}
        assert check["feature"] in clearance.snag_names


def test_witness_path_file_errors_name_the_field(tmp_path):
    bad = tmp_path / "p.yaml"
    bad.write_text("scenario: target_rope_bay2\npaths:\n  front_slot:\n    - [[0.7, 0.3], [0.7, 0.1, 1.0]]\n")
    with pytest.raises(ValueError, match=r"p.yaml: paths.front_slot: expected a list of"):
        load_witness_paths(bad, NAME)
    with pytest.raises(ValueError, match=r"p.yaml: scenario: must be 'target_rope'"):
        load_witness_paths(bad, "target_rope")
    bad.write_text("scenario: target_rope_bay2\npaths: {}\nsnags:\n  hook: {task: front_slot, feature: floor, "
                   "drop: [[[0.7, 0.3, 1.0], [0.7, 0.1, 1.0]]], pull: [[[0.7, 0.3, 1.0], [0.7, 0.1, 1.0]]]}\n")
    with pytest.raises(ValueError, match=r"p.yaml: snags.hook.feature: must name a snag_\* geometry, got 'floor'"):
        load_snag_checks(bad, NAME)
