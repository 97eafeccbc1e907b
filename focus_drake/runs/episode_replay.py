"""Record a planned-and-executed episode as a self-contained Meshcat HTML replay, for any domain,
or replay one that an online run recorded.

The machinery every domain shares: run one episode (:func:`focus_drake.runs.online.episode.run_episode`)
with the station's MeshcatVisualizer recording, remember when each plan was made and when each
action started (simulated time), then animate each plan's RRT tree (edges between the tree
nodes' points, coloured by the MDE's predicted error: green below d_max, red at or above it,
teal without an MDE) and the model's planned state after each executed action, each visible
while its action runs. At the final, held frame the last plan's tree and its last planned
state stay visible. A :class:`ReplayStyle` says how a domain draws: the points of a state, a
planned state, the goal, what the camera frames, and anything drawn per control tick.

Each domain's ``replay`` module (:mod:`focus_drake.rope.replay`, :mod:`focus_drake.water.replay`)
has ``record_episode(env, models, task, cfg, out_html, rng=None, evaluation=True)`` built on
:func:`record_episode_with`, and ``replay_style(env)``, its :class:`ReplayStyle`; the domain
table (:mod:`focus_drake.domains.table`) names both, and
:func:`focus_drake.runs.replays.episode_recorder` and :func:`replay_style` find them by domain
(``focus-drake plan --record``).

:func:`replay_recorded_episode` replays episode N of an online run folder from what the run
recorded (``data/traj_N.npz``, ``plans/plans_N.npz``, ``episodes/episode_N.json``), drawn by the
domain's style: the executed actions are re-simulated from the task's start (the replay checks
that it meets the recorded states) and drawn with the recorded plans (``focus-drake view --run
DIR --episode N``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from focus_drake.config_checks import load_json

if TYPE_CHECKING:  # annotations only
    from pydrake.geometry import Meshcat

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

    def frame_points(self, env, states, goal):
        """(N, 3) points the camera must show over the episode, or None (the scene's view)."""
        return None

    def start(self, env) -> None:
        """Called once the recording has started, before the episode (e.g. set a tick callback)."""

    def finish(self, env) -> None:
        """Called when the episode has ended, before the recording is saved."""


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
    """The viewing direction of a replay's camera: of the scene's directions
    (:func:`focus_drake.viz.view_directions`), one from which the scene (the robot, the engine
    bay) hides neither the goal nor the final rope and holders, at the final state in
    ``env.context`` (:func:`focus_drake.viz.clear_view`; the goal weighs as much as all the
    other points). None (the scene's own) where the style frames no points (water)."""
    from focus_drake.viz import clear_view

    final = style.frame_points(env, np.asarray(states)[-1:], goal)
    if frame_points is None or final is None:
        return None
    weights = np.ones(len(final))
    weights[-1] = max(len(final) - 1, 1)  # the goal is the last point
    return clear_view(env.station, env.context, frame_points, final, weights)


def record_episode_with(style: ReplayStyle, env, models, task, cfg, out_html, rng=None,
                        evaluation: bool = True) -> dict:
    """Run one episode (``focus_drake.runs.online.episode.run_episode``) with Meshcat recording on and
    write the replay to ``out_html``, drawn by ``style``. ``env`` must have been built with a
    Meshcat. Returns the episode's metrics (plus ``replay``: the file)."""
    from focus_drake.learning.thresholds import model_d_max
    from focus_drake.runs.online.episode import planning_problem, run_episode
    from focus_drake.viz import save_recording

    station = env.station
    if station.visualizer is None:
        raise RuntimeError("record_episode needs an environment built with a Meshcat")
    meshcat, vis, domain = station.meshcat, station.visualizer, env.domain
    d_max = cfg.d_max if cfg.d_max is not None else model_d_max(models.dynamics, domain)
    timed = TimedEnv(env)
    plans = []

    def on_plan(p, state):
        plans.append((p, len(timed.step_times), env.context.get_time()))

    style.set_goal(env, task)
    vis.StartRecording(False)
    style.start(env)
    rng = rng or np.random.default_rng(0)
    try:
        traj, metrics = run_episode(timed, models, task, rng, cfg,
                                    planning_problem(env, cfg.planner_max_steps),
                                    evaluation=evaluation, on_plan=on_plan)
    finally:
        style.finish(env)
    anim = vis.get_mutable_recording()
    t_end = env.context.get_time()
    step_times = timed.step_times + [t_end]
    records = []
    for k, (p, first_step, t_plan) in enumerate(plans):
        t_next = plans[k + 1][2] if k + 1 < len(plans) else t_end
        executed = sum(1 for i in range(len(p.actions)) if first_step + i < len(timed.step_times)
                       and timed.step_times[first_step + i] < t_next)
        has_tree = p.tree_states is not None and p.tree_parents is not None and len(p.tree_states)
        records.append({
            "points": style.tree_points(env, np.asarray(p.tree_states)) if has_tree else np.zeros((0, 3)),
            "parents": p.tree_parents if has_tree else np.zeros(0, int),
            "errors": p.tree_errors if p.tree_errors is not None else None,
            "states": p.states, "first_step": first_step, "executed": executed, "t_plan": t_plan})
    animate_plans(meshcat, anim, records, step_times, d_max, style.draw_planned, style.planned_name)
    frame = style.frame_points(env, traj["states"], task.goal)
    save_recording(station, out_html, frame_points=frame,
                   direction=final_frame_direction(style, env, traj["states"], task.goal, frame))
    metrics["replay"] = str(Path(out_html))
    return metrics


def replay_style(env) -> ReplayStyle:
    """The :class:`ReplayStyle` of ``env``'s domain (the domain table's ``replay_style``)."""
    from focus_drake.domains.table import domain_piece

    return domain_piece(env.domain.name, "replay_style")(env)


def recorded_episode_files(run_dir, episode: int, evaluation_iteration: int | None = None):
    """(metrics json, trajectory npz, plans npz) of online episode ``episode`` of a run folder,
    or of evaluation episode ``episode`` of iteration ``evaluation_iteration``."""
    run_dir = Path(run_dir)
    if evaluation_iteration is None:
        stem = f"episode_{int(episode):06d}"
        return (run_dir / "episodes" / f"{stem}.json",
                run_dir / "data" / f"traj_{int(episode):06d}.npz",
                run_dir / "plans" / f"plans_{int(episode):06d}.npz")
    stem = run_dir / "evaluation" / f"eval_{int(evaluation_iteration):03d}_{int(episode):03d}"
    return (stem.with_suffix(".json"), stem.with_suffix(".npz"),
            stem.with_name(stem.name + "_plans.npz"))


def check_recorded_episode(run_dir, episode: int, evaluation_iteration: int | None = None):
    """The recorded files of an episode that can be replayed, checked before any scene or
    server is built: ``(config, metrics, metrics file, trajectory file, plans file)``. A missing
    episode is a MissingInputError saying which episodes the run has; a task the run's
    scenario no longer has, an InputError."""
    from focus_drake.errors import InputError, MissingInputError
    from focus_drake.input_checks import format_numbers
    from focus_drake.runs.online.run_folder import read_config
    from focus_drake.runs.registry import load_any_scenario

    run_dir = Path(run_dir)
    cfg = read_config(run_dir)
    metrics_file, traj_file, plan_file = recorded_episode_files(run_dir, episode, evaluation_iteration)
    if not metrics_file.exists():
        prefix = metrics_file.name.rsplit("_", 1)[0] + "_"
        have = format_numbers(int(f.stem[len(prefix):]) for f in metrics_file.parent.glob(prefix + "*.json")
                              if f.stem[len(prefix):].isdigit())
        if evaluation_iteration is None:
            raise MissingInputError(f"run {run_dir} has no online episode {episode} "
                                    f"({'recorded: ' + have if have else 'none recorded yet'})")
        raise MissingInputError(
            f"run {run_dir} has no evaluation episode {episode} of iteration {evaluation_iteration} "
            + (f"(recorded: {have})" if have else
               f"(none recorded; focus-drake evaluate --run {run_dir} --iterations {evaluation_iteration})"))
    try:
        metrics = load_json(metrics_file.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"{metrics_file}: corrupt episode record ({exc})") from None
    if not traj_file.exists() or not plan_file.exists():
        missing = traj_file if not traj_file.exists() else plan_file
        raise MissingInputError(f"{missing}: this run did not record it (runs made before "
                                "trajectories and plans were recorded cannot be replayed)")
    tasks = [t.name for t in load_any_scenario(cfg.scenario).tasks]
    if metrics.get("task") not in tasks:
        raise InputError(f"{metrics_file}: task '{metrics.get('task')}' is not in scenario {cfg.scenario}")
    return cfg, metrics, metrics_file, traj_file, plan_file


def run_d_max(run_dir, cfg, domain) -> float:
    """The d_max the run planned with: config.json's resolved thresholds, else the configured
    one, else the domain's."""
    try:
        thresholds = load_json((Path(run_dir) / "config.json").read_text()).get("thresholds") or {}
    except (OSError, json.JSONDecodeError):
        thresholds = {}
    if thresholds.get("d_max") is not None:
        return float(thresholds["d_max"])
    return float(cfg.d_max) if cfg.d_max else float(domain.d_max)


def replay_recorded_episode(run_dir, episode: int, out_html, meshcat: Meshcat | None = None,
                            evaluation_iteration: int | None = None) -> dict:
    """Replay episode ``episode`` of an online run folder (see the module docstring) into
    ``out_html``, drawn by its domain's :class:`ReplayStyle`; with ``evaluation_iteration`` the
    evaluation episode ``episode`` of that iteration (``focus_drake.runs.online.evaluate.evaluate_run``).
    Returns a summary: task, transitions, plans, success, ``max_state_deviation`` (the largest
    absolute difference of a state entry between the re-simulated and the recorded states, in
    ``state_unit``: rope m), the camera and the replay's duration (s)."""
    from focus_drake.data import load_trajectory
    from focus_drake.runs.plan_records import load_episode_plans
    from focus_drake.runs.registry import make_environment
    from focus_drake.viz import frame_scene, save_recording, start_meshcat

    run_dir = Path(run_dir)
    cfg, metrics, metrics_file, traj_file, plan_file = check_recorded_episode(
        run_dir, episode, evaluation_iteration)
    traj = load_trajectory(traj_file)
    recorded_plans = load_episode_plans(plan_file)
    meshcat = meshcat or start_meshcat()
    env = make_environment(cfg.scenario, meshcat=meshcat)
    style = replay_style(env)
    task = {t.name: t for t in env.tasks()}[metrics["task"]]  # checked above
    domain, station = env.domain, env.station
    d_max = run_d_max(run_dir, cfg, domain)
    states, actions = traj["states"], traj["actions"]
    attempts = traj.get("attempt", np.zeros(len(actions), np.int64))

    style.set_goal(env, task)
    start = env.reset_to_task(task)
    deviation = float(np.abs(start - states[0]).max())
    station.visualizer.StartRecording(False)
    style.start(env)
    step_times = []
    try:
        for i, action in enumerate(actions):
            step_times.append(env.context.get_time())
            tr = env.step(action)
            deviation = max(deviation, float(np.abs(tr.next_state - states[i + 1]).max()))
    finally:
        style.finish(env)
    t_end = env.context.get_time()
    step_times.append(t_end)
    anim = station.visualizer.get_mutable_recording()
    records = []
    for k, p in enumerate(recorded_plans):
        mine = np.flatnonzero(attempts == k)
        first = int(mine[0]) if len(mine) else int(np.sum(attempts < k))
        records.append({"points": p["tree_points"], "parents": p["tree_parents"],
                        "errors": p["tree_errors"], "states": p["states"], "first_step": first,
                        "executed": len(mine), "t_plan": step_times[min(first, len(step_times) - 1)]})
    animate_plans(meshcat, anim, records, step_times, d_max, style.draw_planned, style.planned_name)
    points = style.frame_points(env, states, task.goal)
    camera, target = (None, None) if points is None else frame_scene(
        meshcat, env.scenario, points, final_frame_direction(style, env, states, task.goal, points))
    save_recording(station, out_html)
    return {"task": task.name, "transitions": int(len(actions)), "plans": len(recorded_plans),
            "success": bool(metrics.get("success")), "max_state_deviation": deviation,
            "state_unit": style.state_unit, "replay": str(out_html),
            "goal": np.asarray(task.goal, float), "camera": camera, "camera_target": target,
            "duration": float(t_end)}
