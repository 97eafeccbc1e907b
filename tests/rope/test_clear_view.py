"""A replay's camera looks from where the scene hides neither the goal nor the rope (issue 29
item 7: from the robot scenes' fixed viewpoint the left arm hid the rope's end near the goal)."""

from __future__ import annotations

import dataclasses

import numpy as np

from focus_drake.rope.scenario import ObstacleConfig, load_scenario
from focus_drake.rope.station import MakeRopeStation
from focus_drake.viz import camera_for, clear_view, hidden_points, scene_view, view_directions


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
    assert not hidden_points(query, camera, frame).any()  # the rope's own links never hide
    # Nothing in the way: the scene's own direction.
    np.testing.assert_allclose(clear_view(station, context, frame, frame), view_directions(s)[0])

    # A wall half way between the camera and the scene, facing the camera.
    middle = 0.5 * (camera + target)
    d = direction / np.linalg.norm(direction)
    wall = ObstacleConfig(name="wall", shape="box", size=[0.02, 2.0, 2.0], xyz=middle.tolist(),
                          rpy_deg=[0.0, -np.degrees(np.arcsin(d[2])), np.degrees(np.arctan2(d[1], d[0]))])
    walled = MakeRopeStation(dataclasses.replace(s, name="walled", obstacles=[wall]))
    context = walled.CreateDefaultContext()
    query = walled.GetOutputPort("query_object").Eval(context)
    assert hidden_points(query, camera, frame).all()
    chosen = clear_view(walled, context, frame, frame)
    assert not np.allclose(chosen, view_directions(s)[0])
    camera, _ = camera_for(frame, chosen, margin)
    assert not hidden_points(query, camera, frame).any()
