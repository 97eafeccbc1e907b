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
    assert not hidden_points(query, camera, frame).any()  # the rope's own links never hide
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


def test_the_rope_style_sees_through_the_rope_links_only():
    """A replay's camera ignores the rope's own links (they hide its points from most directions)
    through the style's ``see_through``, the one mechanism every domain uses: clear_view itself
    ignores only what it is given."""
    from focus_drake.domains.registry import make_environment
    from focus_drake.runs.episode_replay import replay_style

    env = make_environment("source_rope")
    ids = replay_style(env).see_through(env)
    plant = env.station.plant
    assert ids == frozenset(env.station.rope.collision_geometries) and len(ids) == 24
    from pydrake.multibody.tree import BodyIndex

    every = {g for i in range(plant.num_bodies()) for g in plant.GetCollisionGeometriesForBody(plant.get_body(BodyIndex(i)))}
    assert every > ids  # the grippers' (and the rest of the scene's) geometry still hides
