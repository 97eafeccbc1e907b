"""A replay's camera looks from where the scene hides neither the goal nor the rope (issue 29
item 7: from the robot scenes' fixed viewpoint the left arm hid the rope's end near the goal)."""

from __future__ import annotations

import dataclasses

import numpy as np

from focus_drake.rope.scenario import ObstacleConfig, load_scenario
from focus_drake.rope.station import MakeRopeStation
from focus_drake.viz import camera_for, clear_view, collision_geometries, hidden_points, scene_view, view_directions


def test_a_wall_in_front_of_the_default_view_turns_the_camera():
    s = load_scenario("source_rope")
    station = MakeRopeStation(s)
    context = station.CreateDefaultContext()
    rope = station.GetOutputPort("rope_state").Eval(context).reshape(-1, 3)
    goal = np.array([0.2, 0.0, 0.75])
    frame = np.vstack([rope, goal])
    direction, margin = scene_view(s)
    camera, target = camera_for(frame, direction, margin)
    query = station.GetOutputPort("query_object").Eval(context)
    assert not hidden_points(query, camera, frame).any()  # nothing hides the hanging rope, its own links included
    # Nothing in the way: the scene's own direction.
    links = collision_geometries(station.plant, station.rope.links)
    np.testing.assert_allclose(clear_view(station, context, frame, frame, ignore=links), view_directions(s)[0])

    # A wall half way between the camera and the scene, facing the camera.
    middle = 0.5 * (camera + target)
    d = direction / np.linalg.norm(direction)
    wall = ObstacleConfig(name="wall", shape="box", size=[0.02, 2.0, 2.0], xyz=middle.tolist(),
                          rpy_deg=[0.0, -np.degrees(np.arcsin(d[2])), np.degrees(np.arctan2(d[1], d[0]))])
    walled = MakeRopeStation(dataclasses.replace(s, name="walled", obstacles=[wall]))
    context = walled.CreateDefaultContext()
    query = walled.GetOutputPort("query_object").Eval(context)
    assert hidden_points(query, camera, frame).all()
    chosen = clear_view(walled, context, frame, frame, ignore=collision_geometries(walled.plant, walled.rope.links))
    assert not np.allclose(chosen, view_directions(s)[0])
    camera, _ = camera_for(frame, chosen, margin)
    assert not hidden_points(query, camera, frame).any()


def test_a_replay_camera_sees_through_the_rope_links_and_nothing_else(monkeypatch):
    """A replay's camera ignores the rope's own links, which hide its points from some
    directions once the rope has moved, through the style's ``see_through``: the one mechanism
    every domain uses (clear_view itself ignores only what it is given)."""
    import focus_drake.viz as viz
    from focus_drake.domains.registry import make_environment
    from focus_drake.replay_style import least_hidden_direction
    from focus_drake.runs.episode_replay import replay_style

    env = make_environment("target_rope")
    style = replay_style(env)
    links = style.see_through(env)
    assert links == frozenset(env.station.rope.collision_geometries) and len(links) == 24
    rng, previous, seen = np.random.default_rng(0), None, [env.observe()]
    for _ in range(3):
        action, disp = env.sample_random_action(rng, previous)
        tr = env.step(action)
        previous = disp if tr.feasible else None
        seen.append(tr.next_state)
    final = style.state_points(env, np.asarray(seen[-1:], float))
    frame = style.state_points(env, np.asarray(seen, float))
    query = env.station.GetOutputPort("query_object").Eval(env.station.GetMyContextFromRoot(env.context))
    margin = scene_view(env.scenario)[1]
    counts = []  # (hidden by anything, hidden by anything but the rope's links) per direction
    for direction in view_directions(env.scenario):
        camera, _ = camera_for(frame, direction, margin)
        counts.append((hidden_points(query, camera, final).sum(), hidden_points(query, camera, final, links).sum()))
    assert any(a > b for a, b in counts)  # the links hide some of the rope's points from somewhere
    assert any(b > 0 for _, b in counts)  # the robot and the engine bay still hide

    seen_ignore = []
    real = viz.clear_view
    monkeypatch.setattr(viz, "clear_view", lambda *a, **k: seen_ignore.append(k["ignore"]) or real(*a, **k))
    least_hidden_direction(style, env, final, None, frame)
    assert seen_ignore == [links]
