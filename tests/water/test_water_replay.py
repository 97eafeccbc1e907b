"""``focus-drake plan --scenario target_watering --record plan.html`` writes a real Meshcat replay.

The replay is decoded the way the browser reads it: Drake's ``StaticHtml`` embeds every Meshcat
command as base64 msgpack; the checks read the scene objects, the plan's tree and planned
containers, the goal frame, and the recorded animation (the container's and the water's tracks
over the episode's simulated time).
"""

import base64
import re

import msgpack
import numpy as np
import pytest

from focus_drake.cli import main
from focus_drake.water.replay import DEFAULT_POUR

FPS = 64  # Meshcat recordings of the MeshcatVisualizer


def meshcat_commands(html: str) -> list[dict]:
    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    return [msgpack.unpackb(base64.b64decode(b), raw=False, strict_map_key=False) for b in blobs]


def tracks(commands) -> dict:
    """{(path, property): keys} of the recorded animation."""
    (animation,) = [c for c in commands if c.get("type") == "set_animation"]
    return {(a["path"], t["name"]): t["keys"] for a in animation["animations"]
            for t in a["clip"]["tracks"]}


def replay_seconds(out: str, html) -> float:
    """The length the command printed for the replay it wrote (focus_drake.viz.replay_line)."""
    found = re.search(rf"^replay: {re.escape(str(html))} \(([0-9.]+) s; open it as "
                      rf"{re.escape(html.name)}#t=end to see its final frame, or #t=SECONDS\)$", out, re.M)
    assert found, out
    return float(found.group(1))


def camera_direction(commands) -> np.ndarray:
    """The unit direction from the camera's target to the camera, world frame: Meshcat sets both
    in its y-up frame, world (x, y, z) = (p0, -p2, p1)."""
    (p,) = [c["value"] for c in commands if c.get("path") == "/Cameras/default/rotated/<object>"
            and c.get("property") == "position"]
    (t,) = [c["value"] for c in commands if c.get("type") == "set_target"]
    d = np.array([p[0], -p[2], p[1]]) - np.array([t[0], -t[2], t[1]])
    return d / np.linalg.norm(d)


def assert_side_view(commands):
    """The camera looks from the watering scene's own direction, from the side across the pour
    (focus_drake.viz.scene_view), not from above or along the pour."""
    from focus_drake.viz import scene_view
    from focus_drake.water.scenario import load_watering_scenario

    own = scene_view(load_watering_scenario("target_watering"))[0]
    np.testing.assert_allclose(camera_direction(commands), own / np.linalg.norm(own), atol=1e-6)


def assert_goal_frame_says(keys, reached: bool, end_frame: int):
    """The goal frame is purple through the episode and, at its last frame, gold if the final
    state reached the goal, red if not (focus_drake.water.replay.WaterReplayStyle.mark_outcome)."""
    shown, hidden = ("/focus/goal_met", "/focus/goal_missed")[::1 if reached else -1]
    on = keys[(shown, ".visible")]
    assert [(k["time"], k["value"]) for k in on] == [(0, False), (end_frame, True)], on
    assert [k["value"] for k in keys[(hidden, ".visible")]] == [False]  # never shown
    assert [(k["time"], k["value"]) for k in keys[("/focus/goal", ".visible")]] == [(0, True), (end_frame, False)]


def test_plan_record_writes_a_watering_replay(tmp_path, capsys):
    html = tmp_path / "plan.html"
    assert main(["plan", "--scenario", "target_watering", "--task", "0", "--attempts", "1",
                 "--plan-time-limit", "2", "--record", str(html)]) == 0
    out = capsys.readouterr().out
    # The shipped watering model finds this pour in ~50 extensions (0.03 s): the 2 s budget is
    # not what decides the outcome.
    assert "task centre: success True" in out and f"replay: {html}" in out
    # the distance is in water fractions, not m, and says so; the model error is a weighted mix
    assert re.search(r"final distance 0\.000 \(water fractions missing from the target or spilled past the goal, "
                     r"plus 0\.02 per m from the target while not reached; 0: reached\), model error \d+\.\d{4}$",
                     out, re.M), out
    text = html.read_text()
    assert "<html" in text[:1000].lower()
    from focus_drake.viz import SEEK_SCRIPT

    # Once, before </body>: FILE.html#t=end opens it paused at the final frame (focus_drake.viz.replay_html).
    assert text.count(SEEK_SCRIPT) == 1 and text.index(SEEK_SCRIPT) < text.rindex("</body>")
    commands = meshcat_commands(text)
    objects = {c["path"] for c in commands if c.get("type") == "set_object"}
    # The scene (MeshcatVisualizer), the water boxes, the goal frame and the plan.
    assert any(p.startswith("/drake/visualizer/container/") for p in objects)
    assert any(p.startswith("/drake/visualizer/plant/") for p in objects)
    # The goal: a frame of four bars at the goal's level, purple, gold (reached) and red (missed).
    assert {f"/focus/{goal}/{bar}" for goal in ("goal", "goal_met", "goal_missed")
            for bar in ("x_lo", "x_hi", "y_lo", "y_hi")} | {"/water/control/box", "/water/target/box"} <= objects
    # Meshcat's world axes are hidden in a replay (focus_drake.viz.replay_html).
    assert {"type": "set_property", "path": "/Axes", "property": "visible", "value": False} in commands
    # The camera looks from the side, across the pour (along y), not from above or along it (x).
    # Its own walls hid the container's inner floor from it, which turned it to look from above
    # (ReplayStyle.see_through).
    assert_side_view(commands)
    assert any(p.startswith("/focus/plan_0/tree/") for p in objects)
    planned = sorted(p for p in objects if re.fullmatch(r"/focus/plan_\d+/planned_container_\d{3}", p))
    assert planned, "no executed action was drawn"

    keys = tracks(commands)
    container = keys[("/drake/visualizer/container/container", ".position")]
    # One 4 s action per planned container, recorded at 64 frames per second.
    assert container[-1]["time"] == len(planned) * 4 * FPS - 1
    # The printed length (to 0.1 s) is the replay's timeline: its last recorded frame.
    assert abs(replay_seconds(out, html) - container[-1]["time"] / FPS) <= 0.05 + 1.0 / FPS
    positions = np.array([k["value"] for k in container])
    assert np.ptp(positions[:, 0]) > 0.05  # the container moved
    # The water drawn each control tick (20 Hz) follows the volumes: it left the container.
    control = keys[("/water/control/box", ".scale")]
    target = keys[("/water/target/box", ".scale")]
    assert len(control) >= len(planned) * 80
    assert control[-1]["value"][2] < 0.5 * control[0]["value"][2]
    assert target[-1]["value"][2] > 100 * target[0]["value"][2]  # 1e-6: drawn empty
    # Each planned container is shown while its action runs (visibility switches in time).
    visible = keys[(planned[0], ".visible")]
    assert [k["value"] for k in visible][:2] in ([True, False], [False, True])
    # The task was reached ("success True" above): the goal frame turns gold at the last frame.
    assert_goal_frame_says(keys, True, container[-1]["time"])


def test_view_run_replays_a_recorded_water_episode(tmp_path, capsys):
    """``focus-drake view --run DIR --episode N`` on a tiny real watering online run (the shipped
    source model, 1 episode of 3 actions, planned before any MDE exists): the replay
    re-simulates the recorded episode exactly and draws the recorded plan's tree over the
    container positions of its nodes (grey: no MDE scored it), the planned containers, the
    water and the goal frame."""
    import torch

    from focus_drake.data import load_trajectory
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.loop import OnlineRun
    from focus_drake.runs.plan_records import load_episode_plans

    torch.set_num_threads(1)
    run_dir = tmp_path / "run"
    cfg = OnlineConfig(method="focus", scenario="target_watering", pretrained="source_watering",
                       iterations=1, episodes_per_iteration=1, attempts_per_episode=1,
                       max_actions_per_plan=3, planner_time_limit_s=120.0, planner_max_extensions=40,
                       planner_num_candidates=16, planner_smoothing_tries=3, dynamics_epochs=1,
                       mde_epochs_initial=1, phi="5j+3", seed=3)
    OnlineRun(run_dir, cfg).run(progress=False)
    states = load_trajectory(run_dir / "data" / "traj_000000.npz")["states"]
    plans = load_episode_plans(run_dir / "plans" / "plans_000000.npz")
    transitions = len(states) - 1
    assert transitions >= 2 and len(plans) == 1
    tree = plans[0]["tree_points"]
    # The recorded tree nodes are the controlled container's positions (the root: the start),
    # not the target container's (the domain's reference point, the same for every node).
    assert len(tree) >= 10 and np.allclose(tree[0], states[0][:3])
    assert np.ptp(tree[:, 0]) > 0.01 or np.ptp(tree[:, 1]) > 0.01
    assert np.linalg.norm(tree - states[0][4:7], axis=1).min() > 0.05

    html = tmp_path / "episode.html"
    assert main(["view", "--run", str(run_dir), "--episode", "0", "--record", str(html)]) == 0
    out = capsys.readouterr().out
    # The physics is deterministic: the re-simulation is the recorded episode (no unit: the
    # watering state mixes m, rad and volume fractions).
    assert "re-simulated states within 0 of the recorded ones" in out and f"replay: {html}" in out
    assert "Meshcat:" not in out  # no server URL for a command that writes its file and exits
    commands = meshcat_commands(html.read_text())
    objects = {c["path"] for c in commands if c.get("type") == "set_object"}
    assert any(p.startswith("/drake/visualizer/container/") for p in objects)
    assert {"/water/control/box", "/water/target/box", "/focus/goal/x_lo"} <= objects
    assert "/focus/plan_0/tree/unscored" in objects  # grey: no MDE before the first fine-tune
    planned = sorted(p for p in objects if re.fullmatch(r"/focus/plan_0/planned_container_\d{3}", p))
    assert len(planned) == transitions  # one planned container per executed action
    keys = tracks(commands)
    container = keys[("/drake/visualizer/container/container", ".position")]
    # 4 s per action at 64 fps, up to the frame at the episode's end.
    assert container[-1]["time"] == transitions * 4 * FPS
    assert abs(replay_seconds(out, html) - container[-1]["time"] / FPS) <= 0.05 + 1.0 / FPS
    assert np.allclose(container[-1]["value"], states[-1][:3], atol=1e-9)  # the executed end
    positions = np.array([k["value"] for k in container])
    assert np.ptp(positions[:, 0]) > 0.01  # the container moved
    assert len(keys[("/water/control/box", ".scale")]) >= transitions * 80  # the water, per tick
    # Each planned container is shown while its action runs (visibility switches in time).
    visible = keys[(planned[0], ".visible")]
    assert [k["value"] for k in visible][:2] in ([True, False], [False, True])
    # The goal frame says the recorded episode's outcome at the last frame.
    import json

    (episode,) = [json.loads(p.read_text()) for p in sorted((run_dir / "episodes").glob("*.json"))]
    assert_goal_frame_says(keys, bool(episode["success"]), container[-1]["time"])


@pytest.mark.parametrize("task_index, actions, reached",
                         [(0, DEFAULT_POUR, True), (0, DEFAULT_POUR[:1], False), (3, DEFAULT_POUR[:1], False)],
                         ids=["the demo pour reaches the goal", "a move without a pour misses it",
                              "a task whose target container is moved"])
def test_the_goal_frame_turns_gold_or_red_by_the_final_state(task_index, actions, reached):
    """Both outcomes on the real watering scene: the demo pour fills the target past the task's
    minimum (gold); moving next to the target without tilting pours nothing (red). The goal
    frame and the target's water are drawn where the task puts the target container
    (``target_moved``: 4 and 6 cm from the scenario's position)."""
    from focus_drake.viz import start_meshcat
    from focus_drake.water.env import WaterEnvironment
    from focus_drake.water.replay import GOAL_BAR, WaterReplayStyle

    meshcat = start_meshcat()
    env = WaterEnvironment("target_watering", meshcat=meshcat)
    task = env.tasks()[task_index]
    style = WaterReplayStyle(env)
    style.set_goal(env, task)
    vis = env.station.visualizer  # before the reset, as record_episode_with (the recording is Meshcat's)
    vis.StartRecording(False)
    env.reset_to_task(task)
    style.start(env)
    for action in actions:
        assert env.step(action).feasible
    final = env.observe()
    assert bool(env.domain.goal_reached(final[None], task.goal)[0]) is reached  # the physics, checked apart
    style.mark_outcome(env, reached)
    style.finish(env)
    vis.StopRecording()
    vis.PublishRecording()
    commands = meshcat_commands(meshcat.StaticHtml())
    keys = tracks(commands)
    end = keys[("/drake/visualizer/container/container", ".position")][-1]["time"]
    assert end in (len(actions) * 4 * FPS - 1, len(actions) * 4 * FPS)  # the end of the last 4 s action
    assert_goal_frame_says(keys, reached, end)

    # Where it is drawn: the four bars inside the target container, at the goal's level.
    target, tg = np.asarray(task.target_position, float), env.scenario.target
    assert (task_index == 3) == (np.abs(target - np.asarray(tg.position, float)).max() > 0.03)
    level = task.goal[0] * env.station.initial_volume / (tg.width * tg.depth)
    for goal in ("goal", "goal_met", "goal_missed"):
        boxes = []
        for bar in ("x_lo", "x_hi", "y_lo", "y_hi"):
            path = f"/focus/{goal}/{bar}"
            (geometry,) = [c["object"]["geometries"][0] for c in commands
                           if c.get("type") == "set_object" and c["path"] == path]
            (matrix,) = [c["matrix"] for c in commands if c.get("type") == "set_transform" and c["path"] == path]
            size, centre = np.array([geometry["width"], geometry["height"], geometry["depth"]]), np.array(matrix[12:15])
            boxes.append((centre - size / 2, centre + size / 2))
            assert min(size) == pytest.approx(GOAL_BAR)
        lo, hi = np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)
        np.testing.assert_allclose(0.5 * (lo + hi), target + [0.0, 0.0, level], atol=1e-9)
        inner = np.array([tg.width / 2, tg.depth / 2])
        assert np.all(hi[:2] - target[:2] < inner) and np.all(hi[:2] - target[:2] > inner - 0.002)
    # The target's water box at the task's target container, from the first frame.
    (first, *_later) = keys[("/water/target", ".position")]
    assert first["time"] == 0 and np.allclose(first["value"], target), first


def test_a_replay_hides_the_world_axes_and_the_server_keeps_them():
    """The replay's HTML hides Meshcat's /Axes; the server, which `view --run` goes on serving
    live, shows them again (focus_drake.viz.replay_html)."""
    from focus_drake.viz import replay_html, start_meshcat

    meshcat = start_meshcat()
    replay = meshcat_commands(replay_html(meshcat).decode())
    axes = [c["value"] for c in replay if c.get("path") == "/Axes" and c.get("property") == "visible"]
    assert axes[-1] is False, axes
    live = meshcat_commands(meshcat.StaticHtml())
    axes = [c["value"] for c in live if c.get("path") == "/Axes" and c.get("property") == "visible"]
    assert axes[-1] is True, axes


def test_the_side_view_is_the_least_hidden_one():
    """The watering camera is chosen as the rope's is (focus_drake.replay_style.final_frame_direction,
    no special case): after the demo pour, the scene's own side view hides none of the container,
    the target box or the goal frame's four bars, so it wins. The frame's centre would not do as
    the goal's point: the plant's stem stands there and hides it from that view."""
    from focus_drake.replay_style import final_frame_direction
    from focus_drake.viz import camera_for, hidden_points, scene_view, start_meshcat
    from focus_drake.water.env import WaterEnvironment
    from focus_drake.water.replay import WaterReplayStyle

    env = WaterEnvironment("target_watering", meshcat=start_meshcat())
    task = env.tasks()[0]
    style = WaterReplayStyle(env)
    env.reset_to_task(task)
    states = [env.observe()] + [env.step(action).next_state for action in DEFAULT_POUR]
    frame = style.frame_points(env, states, task.goal)
    direction = final_frame_direction(style, env, states, task.goal, frame)
    own, margin = scene_view(env.scenario)
    assert direction is not None
    np.testing.assert_allclose(direction, own / np.linalg.norm(own))
    bars = style.goal_points(env, states[-1], task.goal)
    assert bars.shape == (4, 3)
    must_see = np.vstack([style.state_points(env, np.asarray(states)[-1:]), bars])
    station = env.station
    query = station.GetOutputPort("query_object").Eval(station.GetMyContextFromRoot(env.context))
    camera, _target = camera_for(frame, direction, margin)
    assert not hidden_points(query, camera, must_see, frozenset()).any()
    centre = bars.mean(axis=0)
    assert hidden_points(query, camera, centre[None], frozenset()).all()


def test_view_record_of_a_watering_scene_frames_it_from_the_side(tmp_path, capsys):
    """``view --scenario target_watering --record`` frames the containers from the side, as the
    episode replays do (it kept Meshcat's default camera, which the watering replays do not use)."""
    html = tmp_path / "scene.html"
    assert main(["view", "--scenario", "target_watering", "--actions", "3", "--record", str(html)]) == 0
    assert f"replay: {html}" in capsys.readouterr().out
    commands = meshcat_commands(html.read_text())
    assert_side_view(commands)
    # The goal frame in the target container (the three tasks there share its level, 0.75; the
    # fourth moves the target away and has no frame) and the water, drawn every control tick, as
    # an episode's replay draws them: the view drew neither (a new-user trial).
    objects = {c["path"] for c in commands if c.get("type") == "set_object"}
    frames = {p for p in objects if p.startswith("/focus/goals/")}
    assert frames == {f"/focus/goals/centre/{bar}" for bar in ("x_lo", "x_hi", "y_lo", "y_hi")}, frames
    keys = tracks(commands)
    container = keys[("/drake/visualizer/container/container", ".position")]
    control = keys[("/water/control/box", ".scale")]
    assert len(control) >= 3 * 80 and control[-1]["time"] >= container[-1]["time"] - 1
