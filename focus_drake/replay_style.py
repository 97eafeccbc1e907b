"""How a replay draws an episode in Meshcat, for any domain: :class:`ReplayStyle` (what a domain
overrides: the points of a state, a planned state, the goal, what the camera frames, anything
drawn per control tick), and the drawing every domain shares: each plan's RRT tree (edges
between the tree nodes' points, coloured by the MDE's predicted error: green below d_max, red
at or above it, teal without an MDE) and the model's planned state after each executed action,
each visible while its action runs; at the final, held frame the last plan's tree and its last
planned state stay visible.

Used by the domains' ``replay`` modules (their styles) and by
:mod:`focus_drake.runs.episode_replay` (recording and replaying episodes).
"""

from __future__ import annotations

import numpy as np

TRUSTED_RGBA = (0.1, 0.7, 0.2, 0.8)
UNTRUSTED_RGBA = (0.9, 0.2, 0.1, 0.8)
# Without an MDE: dark teal, opaque. The grey it was (0.45, 0.45, 0.5, 0.8) was faint on
# Meshcat's grey background; teal is apart from the rope (orange), the grippers (blue, red),
# the goal (purple) and the trusted / untrusted edges (green / red).
UNSCORED_RGBA = (0.0, 0.42, 0.5, 1.0)


class ReplayStyle:
    """How a domain draws an episode (override what differs; see the rope and water styles).

    ``planned_name``: the name of the planned states' Meshcat paths
    (``/focus/plan_K/<planned_name>_III``); ``state_unit``: the unit of every state entry, for
    the replay's "re-simulated states within X of the recorded ones" ("" when they mix units)."""

    planned_name = "planned"
    state_unit = ""

    def tree_points(self, env, states) -> np.ndarray:
        """(N, 3) world points (m) standing for tree nodes' states (N, state_dim): the domain's
        ``node_point`` (what the plan records store)."""
        return np.asarray(env.domain.node_point(np.asarray(states, float)))

    def draw_planned(self, meshcat, path: str, state) -> None:
        """Draw a planned (predicted) state at ``path``."""
        raise NotImplementedError

    def set_goal(self, env, task) -> None:
        """Draw the task's goal (before the recording starts)."""

    def draw_scene_goals(self, env):
        """For a view of the scene without a task (``focus-drake view --scenario``): draw the
        tasks' goals the scene shows as it stands (before the recording starts) and return their
        (G, 3) world points for the camera, or None."""
        return None

    def state_points(self, env, states):
        """(N, 3) world points of ``states`` (K, state_dim) the camera must show, or None (the
        scene's view: the domain's states are not drawn as points)."""
        return None

    def goal_points(self, env, state, goal):
        """(G, 3) world points where the goal is drawn (``state``: the final state), or None."""
        return None

    def see_through(self, env) -> frozenset:
        """Geometry ids that never count as hiding the style's points from the camera
        (:func:`focus_drake.viz.clear_view`'s ``ignore``): the drawn object's own (the rope's
        links, the watering's controlled container)."""
        return frozenset()

    def frame_points(self, env, states, goal):
        """(N, 3) points the camera frames over the episode: :meth:`state_points` of every state
        and the :meth:`goal_points`; None where the style has no state points."""
        states = np.asarray(states, float).reshape(-1, env.domain.state_dim)
        points = self.state_points(env, states)
        if points is None:
            return None
        goal_points = self.goal_points(env, states[-1], goal)
        return points if goal_points is None else np.vstack([points, np.reshape(goal_points, (-1, 3))])

    def start(self, env) -> None:
        """Called once the recording has started, before the episode (e.g. set a tick callback)."""

    def mark_outcome(self, env, reached: bool) -> None:
        """Called once the episode ran to its end without an error, before :meth:`finish`, with
        whether its final state reached the goal: draw the outcome (the watering's goal frame
        turns gold or red)."""

    def finish(self, env) -> None:
        """Called when the episode has ended (also after an error), before the recording is saved."""


class TimedEnv:
    """Forwards to an environment and remembers when each step started (simulated time)."""

    def __init__(self, env):
        self._env = env
        self.step_times = []

    def __getattr__(self, name):
        return getattr(self._env, name)

    def step(self, action):
        self.step_times.append(self._env.context.get_time())
        return self._env.step(action)


def draw_tree(meshcat, path, points, parents, errors, d_max) -> None:
    """Tree edges parent -> child between ``points`` (N, 3), coloured by the child's edge error
    (``errors`` (N,), NaN: not scored) against ``d_max``."""
    from pydrake.geometry import Rgba

    points = np.asarray(points, float)
    parents = np.asarray(parents, int)
    if len(points) < 2:
        return
    child = np.flatnonzero(parents >= 0)
    err = np.asarray(errors, float)[child] if errors is not None else np.full(len(child), np.nan)
    scored = np.isfinite(err)
    groups = (("trusted", scored & (err < d_max), TRUSTED_RGBA),
              ("untrusted", scored & (err >= d_max), UNTRUSTED_RGBA),
              ("unscored", ~scored, UNSCORED_RGBA))
    for name, mask, rgba in groups:
        if mask.any():
            meshcat.SetLineSegments(f"{path}/{name}", points[parents[child[mask]]].T,
                                    points[child[mask]].T, 2.0, Rgba(*rgba))


def animate_plans(meshcat, anim, plans, step_times, d_max, draw_planned, planned_name="planned") -> None:
    """``plans``: dicts with tree ``points``/``parents``/``errors``, predicted ``states``,
    ``first_step`` (index of its first executed transition), ``executed`` (how many of its
    actions ran) and ``t_plan`` (when it was made). ``step_times``: start time of every
    executed transition, then the end time. ``draw_planned(meshcat, path, state)`` draws a
    planned state; they go to ``/focus/plan_K/<planned_name>_III``."""
    last = len(plans) - 1
    for k, p in enumerate(plans):
        path = f"/focus/plan_{k}"
        draw_tree(meshcat, f"{path}/tree", p["points"], p["parents"], p["errors"], d_max)
        t_next = plans[k + 1]["t_plan"] if k < last else None
        anim.SetProperty(0, f"{path}/tree", "visible", False)
        anim.SetProperty(anim.frame(p["t_plan"]), f"{path}/tree", "visible", True)
        if t_next is not None:  # the last plan's tree stays on at the final frame
            anim.SetProperty(anim.frame(t_next), f"{path}/tree", "visible", False)
        for i in range(p["executed"]):
            item = f"{path}/{planned_name}_{i:03d}"
            draw_planned(meshcat, item, p["states"][i + 1])
            step = p["first_step"] + i
            anim.SetProperty(0, item, "visible", False)
            anim.SetProperty(anim.frame(step_times[step]), item, "visible", True)
            if not (k == last and i == p["executed"] - 1):
                anim.SetProperty(anim.frame(step_times[step + 1]), item, "visible", False)


def final_frame_direction(style: ReplayStyle, env, states, goal, frame_points):
    """The viewing direction of a replay's camera: :func:`least_hidden_direction` of the final
    state's :meth:`~ReplayStyle.state_points` and the :meth:`~ReplayStyle.goal_points`, at the
    final state in ``env.context``. None (the scene's own) where the style frames no points."""
    states = np.asarray(states, float).reshape(-1, env.domain.state_dim)
    final = style.state_points(env, states[-1:])
    if frame_points is None or final is None:
        return None
    return least_hidden_direction(style, env, final, style.goal_points(env, states[-1], goal), frame_points)


def least_hidden_direction(style: ReplayStyle, env, points, goal_points, frame_points,
                           goal_weight: float | None = None):
    """Of the scene's directions (:func:`focus_drake.viz.view_directions`, the scene's own
    first), one from which the scene in ``env.context`` hides the least of ``points`` (P, 3)
    and ``goal_points`` (G, 3, or None), the camera framing ``frame_points``
    (:func:`focus_drake.viz.clear_view`; the style's :meth:`~ReplayStyle.see_through` never
    hides). Each of ``points`` weighs 1 and each goal point ``goal_weight``; by default the goal's
    points together weigh as much as all of ``points`` (a replay's one goal)."""
    from focus_drake.viz import clear_view

    points = np.reshape(np.asarray(points, float), (-1, 3))
    weights = np.ones(len(points))
    if goal_points is not None and len(goal_points):
        goal_points = np.reshape(np.asarray(goal_points, float), (-1, 3))
        points = np.vstack([points, goal_points])
        each = max(len(weights), 1) / len(goal_points) if goal_weight is None else float(goal_weight)
        weights = np.r_[weights, np.full(len(goal_points), each)]
    return clear_view(env.station, env.context, frame_points, points, weights, ignore=style.see_through(env))
