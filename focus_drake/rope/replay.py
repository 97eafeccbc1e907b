"""Record planned-and-executed episodes as self-contained Meshcat HTML replays.

A replay shows the simulated scene (robot or grippers, rope, obstacles), the goal region,
each plan's RRT tree (edges between the reference points (rope: centroids) of parent and
child nodes, coloured by the MDE's predicted error: green below d_max, red at or above it,
teal without an MDE) and the planned rope (the model's predicted rope after each action, a
green polyline) over the executed (simulated) rope, each shown while its action runs. At the
final, held frame the last plan's tree, its last planned rope next to the executed rope, and
the goal stay visible. The camera frames the rope, the grippers and the goal over the episode.

* A new episode is recorded in the rope's style (:func:`replay_style`) by
  :func:`focus_drake.runs.episode_replay.record_episode_with` (``focus-drake plan --record``, the
  demo).
* :func:`replay_recorded_episode` replays episode N of an online run folder from what the run
  recorded (``data/traj_N.npz``, ``plans/plans_N.npz``, ``episodes/episode_N.json``): the
  executed actions are re-simulated from the task's start (the replay checks that it meets the
  recorded states) and drawn with the recorded plans (``focus-drake view --run DIR --episode N``).
  It is :func:`focus_drake.runs.episode_replay.replay_recorded_episode`, the same for every
  domain; :func:`replay_style` is how it draws the rope.
"""

from __future__ import annotations

import numpy as np

from focus_drake.replay_style import ReplayStyle
from focus_drake.viz import draw_tube

PLANNED_ROPE_RGBA = (0.1, 0.85, 0.25, 1.0)
# The planned rope is a tube (viz.draw_tube), not a Meshcat line (1 px in a browser whatever
# its width): 8 mm, a little thinner than the shipped ropes (10 mm), so the executed rope shows
# around it where the plan was right.
PLANNED_ROPE_RADIUS = 0.008
GOAL_RGBA = (0.7, 0.25, 0.95, 0.5)  # purple: apart from the blue left gripper


def _set_goal(meshcat, domain, goal, scenario=None) -> None:
    """The goal region; with a pin above it in scenes whose geometry can hide it."""
    from focus_drake.viz import draw_goals

    cluttered = scenario is not None and bool(getattr(scenario, "robot", None) is not None
                                              or getattr(scenario, "obstacles", None)
                                              or getattr(scenario, "model_files", None))
    draw_goals(meshcat, [goal], domain.goal_tolerance, path="/focus", names=["goal"], rgba=GOAL_RGBA,
               pin=0.4 if cluttered else 0.0)


def _draw_planned_rope_of(domain):
    rope_dim = domain.state_dim - domain.action_dim

    def draw(meshcat, path, state):
        draw_tube(meshcat, path, np.asarray(state)[:rope_dim].reshape(-1, 3),
                  radius=PLANNED_ROPE_RADIUS, rgba=PLANNED_ROPE_RGBA)
    return draw


class RopeReplayStyle(ReplayStyle):
    """The rope's drawing: tree nodes at the rope's centroid, planned ropes as green polylines,
    the goal as a purple sphere (pinned in cluttered scenes), the camera on the rope, the
    grippers and the goal."""

    planned_name = "planned_rope"
    state_unit = "m"

    def __init__(self, domain):
        self._draw = _draw_planned_rope_of(domain)

    def draw_planned(self, meshcat, path, state):
        self._draw(meshcat, path, state)

    def set_goal(self, env, task):
        _set_goal(env.station.meshcat, env.domain, task.goal, env.scenario)

    def state_points(self, env, states):
        """The rope's points and the grippers (every entry of a rope state is a point's coordinate)."""
        return np.asarray(states, float).reshape(-1, 3)

    def goal_points(self, env, state, goal):
        return np.asarray(goal, float).reshape(1, 3)

    def draw_scene_goals(self, env):
        """The workspace the grippers must stay in and every task's goal (a sphere with a pin,
        named by its task), as the live view shows them."""
        from focus_drake.viz import draw_goals, draw_workspace

        s, tasks = env.scenario, env.tasks()
        draw_workspace(env.station.meshcat, s.workspace.lower, s.workspace.upper)
        goals = np.reshape([t.goal for t in tasks], (-1, 3))
        if len(goals):
            draw_goals(env.station.meshcat, goals, env.domain.goal_tolerance, names=[t.name for t in tasks])
        return goals

    def see_through(self, env):
        """The rope's links: the rope is drawn as its points, which its own links must not hide."""
        from focus_drake.viz import collision_geometries

        return collision_geometries(env.station.plant, env.station.rope.links)


def replay_style(env) -> RopeReplayStyle:
    """The rope's :class:`~focus_drake.replay_style.ReplayStyle` of ``env`` (the domain
    table's ``replay_style``: ``focus-drake view --run``)."""
    return RopeReplayStyle(env.domain)
