"""Self-contained HTML replays of the watering scene (a Meshcat recording ->
:func:`focus_drake.viz.replay_html`, which opens at the final frame).

* :func:`record_pour` executes a fixed list of actions (a demo pour).
* :func:`replay_style` draws a planned-and-executed episode (recorded by
  :func:`focus_drake.runs.episode_replay.record_episode`: ``focus-drake plan --scenario
  target_watering --record plan.html``; and replays of a recorded episode of an online run,
  ``focus-drake view --run DIR --episode N``), the same shape as the rope's
  (:func:`focus_drake.rope.replay.replay_style`; both on :mod:`focus_drake.replay_style`):
  each plan's RRT tree over the container positions
  of its nodes (edges coloured by the MDE's error against d_max, dark teal without an MDE), the
  planned container after each action (a green stick, a 6 mm tube, from the inner-floor centre along the
  planned tilt, the model's prediction) over the executed one, and the goal: a purple frame
  along the target container's inner walls at the level the goal's minimum target fraction
  fills it to. At the episode's end the frame turns gold if the final state reached the goal
  (the domain's ``goal_reached``: enough water in the target, no more spilled than allowed)
  and red if not, so the final frame says the outcome (a replay of a recorded episode judges
  its re-simulated final state, whose deviation from the recorded states it reports).

The MeshcatVisualizer records the containers and the plant; the water is drawn on top as two
boxes whose heights follow the volumes every control tick (the controlled container's water is
drawn as a level box in the container's frame: a visual cue, not the tilted free surface). Set
``DRAKE_ALLOW_NETWORK=meshcat`` to keep Meshcat while blocking downloads.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from focus_drake.data import atomic_write_bytes
from focus_drake.replay_style import ReplayStyle
from focus_drake.water.domain import (CONTAINER_ANGLE, CONTAINER_POSITION, CONTROL_VOLUME, TARGET_POSITION,
                                      TARGET_VOLUME)

DEFAULT_POUR = (
    (0.25, 0.0, 0.0),   # move next to the target
    (0.25, 0.0, 1.2),   # tilt until the water reaches the lip and flows
    (0.25, 0.0, 1.7),   # steeper to empty the container
    (0.25, 0.0, 0.0),   # back upright
)

WATER_COLOR = (0.2, 0.45, 1.0, 0.7)
PLANNED_RGBA = (0.1, 0.85, 0.25, 1.0)
PLANNED_RADIUS = 0.006  # m: the planned container's stick (a tube)
GOAL_RGBA = (0.7, 0.25, 0.95, 1.0)
# The goal frame at the episode's end: reached (gold: apart from the leaves' and the plan's
# green) or not (red).
GOAL_MET_RGBA = (1.0, 0.78, 0.05, 1.0)
GOAL_MISSED_RGBA = (0.9, 0.12, 0.08, 1.0)
GOAL_BAR = 0.008  # m: the width and height of the goal frame's bars
GOAL_PATHS = {True: "/focus/goal_met", False: "/focus/goal_missed"}


class WaterBoxes:
    """The water as two boxes in Meshcat, redrawn (recorded) at each ``draw(env, t)``."""

    def __init__(self, env):
        from pydrake.geometry import Box, Rgba
        from pydrake.math import RigidTransform

        self.meshcat = env.station.meshcat
        s = env.scenario
        c, tg = s.container, s.target
        color = Rgba(*WATER_COLOR)
        # Unit-height boxes scaled in z by the water level (scale is a recordable property).
        self.meshcat.SetObject("/water/control/box", Box(c.width, c.depth, 1.0), color)
        self.meshcat.SetObject("/water/target/box", Box(tg.width, tg.depth, 1.0), color)
        self._target = None  # where the target container is drawn: set by draw, at the env's
        # m of water level per volume fraction, in each container
        self._level_c = env.station.initial_volume / (c.width * c.depth)
        self._level_t = env.station.initial_volume / (tg.width * tg.depth)

    def draw(self, env, t: float) -> None:
        from pydrake.math import RigidTransform, RotationMatrix

        x = env.observe()
        level_c = max(x[CONTROL_VOLUME] * self._level_c, 1e-6)
        level_t = max(x[TARGET_VOLUME] * self._level_t, 1e-6)
        pose = RigidTransform(RotationMatrix.MakeYRotation(x[CONTAINER_ANGLE]), x[CONTAINER_POSITION])
        m = self.meshcat
        target = tuple(float(v) for v in x[TARGET_POSITION])  # a task may move the target
        if target != self._target:
            m.SetTransform("/water/target", RigidTransform(list(target)), t)
            self._target = target
        m.SetTransform("/water/control", pose, t)
        m.SetTransform("/water/control/box", RigidTransform([0.0, 0.0, 0.5 * level_c]), t)
        m.SetProperty("/water/control/box", "scale", [1.0, 1.0, level_c], t)
        m.SetTransform("/water/target/box", RigidTransform([0.0, 0.0, 0.5 * level_t]), t)
        m.SetProperty("/water/target/box", "scale", [1.0, 1.0, level_t], t)


def record_pour(scenario, out_html: str | Path, actions=DEFAULT_POUR) -> dict:
    """Execute ``actions`` (x, y, angle) in the scenario and write an HTML replay to ``out_html``.

    Returns the final volumes as fractions {"control", "target", "spilled"} and the list of
    transitions' contact flags.
    """
    from focus_drake.viz import replay_html, start_meshcat
    from focus_drake.water.env import WaterEnvironment

    meshcat = start_meshcat()  # localhost only
    env = WaterEnvironment(scenario, meshcat=meshcat)
    water = WaterBoxes(env)
    env.scene.visualizer.StartRecording(set_transforms_while_recording=False)
    env.reset()
    water.draw(env, 0.0)
    env.tick_callback = lambda e: water.draw(e, e.context.get_time())
    contacts = []
    for action in actions:
        tr = env.step(action)
        if not tr.feasible:
            raise ValueError(f"record_pour: action {action} refused: {tr.reason}")
        contacts.append(tr.contact)
    env.tick_callback = None
    env.scene.visualizer.StopRecording()
    env.scene.visualizer.PublishRecording()
    atomic_write_bytes(Path(out_html), replay_html(meshcat))
    v = env.volumes()
    return {"control": float(v[0]), "target": float(v[1]), "spilled": float(v[2]), "contact": contacts}


def _goal_bars(env, target_position, goal) -> dict:
    """{name: (size (3,), centre (3,))} m: the goal frame's four bars, inside the target
    container at ``target_position`` (along its inner walls, 0.5 mm off their faces) at the level
    the goal's minimum target fraction fills it to (their top at most at the rim). A frame, not a
    solid plate: the water stays in view."""
    tg, bar = env.scenario.target, GOAL_BAR
    min_fraction = float(np.asarray(goal, float).reshape(-1)[0])  # (min target, max spilled)
    level = min(min_fraction * env.station.initial_volume / (tg.width * tg.depth), tg.height - bar / 2)
    centre = np.asarray(target_position, float) + np.array([0.0, 0.0, level])
    w, d = tg.width - 0.001, tg.depth - 0.001
    sizes_offsets = {"x_lo": ((bar, d, bar), (-(w - bar) / 2, 0.0)), "x_hi": ((bar, d, bar), ((w - bar) / 2, 0.0)),
                     "y_lo": ((w, bar, bar), (0.0, -(d - bar) / 2)), "y_hi": ((w, bar, bar), (0.0, (d - bar) / 2))}
    return {name: (np.array(size), centre + np.array([dx, dy, 0.0]))
            for name, (size, (dx, dy)) in sizes_offsets.items()}


def _draw_bars(meshcat, path, bars, rgba) -> None:
    """The bars of :func:`_goal_bars` as boxes at ``path``/<bar>."""
    from pydrake.geometry import Box, Rgba
    from pydrake.math import RigidTransform

    for name, (size, centre) in bars.items():
        meshcat.SetObject(f"{path}/{name}", Box(*size), Rgba(*rgba))
        meshcat.SetTransform(f"{path}/{name}", RigidTransform(centre))


class WaterReplayStyle(ReplayStyle):
    """The watering scene's drawing of an episode (see the module docstring)."""

    planned_name = "planned_container"
    state_unit = ""  # m, rad and volume fractions

    def __init__(self, env):
        # m: the planned container's stick, from its inner-floor centre out past its rim
        self.stick = 1.6 * float(env.scenario.container.height)

    # tree_points: the default, the domain's node_point (the controlled container's position)

    def draw_planned(self, meshcat, path, state):
        from focus_drake.viz import draw_tube

        state = np.asarray(state, float)
        base, angle = state[CONTAINER_POSITION], state[CONTAINER_ANGLE]
        # The container's +z axis tilted about world +y: R_y(angle) (0, 0, 1).
        top = base + self.stick * np.array([np.sin(angle), 0.0, np.cos(angle)])
        # A tube, not a Meshcat line (1 px in a browser whatever its width), as the rope's plan.
        draw_tube(meshcat, path, np.vstack([base, top]), radius=PLANNED_RADIUS, rgba=PLANNED_RGBA)

    def set_goal(self, env, task):
        # At the task's target container (a task may move it from the scenario's position).
        bars = _goal_bars(env, task.target_position, task.goal)
        for path, rgba in (("/focus/goal", GOAL_RGBA), (GOAL_PATHS[True], GOAL_MET_RGBA),
                           (GOAL_PATHS[False], GOAL_MISSED_RGBA)):
            _draw_bars(env.station.meshcat, path, bars, rgba)

    def draw_scene_goals(self, env):
        """The goal frame (purple) of every task whose target container stands where the scene's
        does now, once per goal level (``/focus/goals/<first such task>``); a task that moves the
        target has its frame elsewhere, around no container, and is left out."""
        target = np.asarray(env.observe(), float)[TARGET_POSITION]
        drawn, points = set(), []
        for task in env.tasks():
            level = float(np.asarray(task.goal, float).reshape(-1)[0])
            if not np.allclose(task.target_position, target) or level in drawn:
                continue
            drawn.add(level)
            bars = _goal_bars(env, target, task.goal)
            _draw_bars(env.station.meshcat, f"/focus/goals/{task.name}", bars, GOAL_RGBA)
            points.extend(centre for _size, centre in bars.values())
        return np.reshape(points, (-1, 3))

    def goal_points(self, env, state, goal):
        """The goal frame's four bars' centres, in the target container at ``state``'s target
        position (not the frame's centre: the plant's stem stands there and hides it from most
        directions, the scene's own among them: 12 of the 17 after the demo pour)."""
        bars = _goal_bars(env, np.asarray(state, float)[TARGET_POSITION], goal)
        return np.array([centre for _size, centre in bars.values()])

    def see_through(self, env):
        """The controlled container's geometry: its walls hid its own inner floor's centre (the
        point that stands for it) from the side view. It is see-through for every point, so also
        where it would stand in front of the target or the goal frame (in a side view it is above
        or beside them)."""
        from focus_drake.viz import collision_geometries

        plant = env.station.plant
        bodies = [plant.get_body(i) for i in plant.GetBodyIndices(env.station.container_instance)]
        return collision_geometries(plant, bodies)

    def state_points(self, env, states):
        """The container over the episode (floor and top) and the target container's box."""
        s = env.scenario
        tg = s.target
        states = np.asarray(states, float).reshape(-1, env.domain.state_dim)
        containers = states[:, CONTAINER_POSITION]
        lift = np.array([0.0, 0.0, s.container.height])
        corners = np.array([[sx * tg.width / 2, sy * tg.depth / 2, z] for sx in (-1, 1)
                            for sy in (-1, 1) for z in (0.0, tg.height)]) + states[-1, TARGET_POSITION]
        return np.vstack([containers, containers + lift, corners])

    def start(self, env):
        self._water = WaterBoxes(env)
        self._water.draw(env, env.context.get_time())
        self._callback = env.tick_callback
        env.tick_callback = lambda e: self._water.draw(e, e.context.get_time())

    def mark_outcome(self, env, reached):
        """At the last frame the purple frame gives way to the gold (``reached``) or the red
        one; before it, only the purple one shows."""
        anim = env.station.visualizer.get_mutable_recording()
        end = anim.frame(env.context.get_time())
        anim.SetProperty(0, "/focus/goal", "visible", True)  # a track holds its first key before it
        for path in GOAL_PATHS.values():
            anim.SetProperty(0, path, "visible", False)
        anim.SetProperty(end, "/focus/goal", "visible", False)
        anim.SetProperty(end, GOAL_PATHS[reached], "visible", True)

    def finish(self, env):
        env.tick_callback = self._callback


def replay_style(env) -> WaterReplayStyle:
    """The watering scene's :class:`~focus_drake.replay_style.ReplayStyle` of ``env``
    (the domain table's ``replay_style``: ``focus-drake view --run``)."""
    return WaterReplayStyle(env)


def main(argv=None) -> int:
    import argparse

    parser = argparse.ArgumentParser(description="Write an HTML replay of a pour.")
    parser.add_argument("--scenario", default="source_watering", help="scenario file or shipped name")
    parser.add_argument("--out", default="pour.html", help="output HTML file")
    args = parser.parse_args(argv)
    result = record_pour(args.scenario, args.out)
    print(f"wrote {args.out}: " + ", ".join(f"{k} {v}" for k, v in result.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
