"""Record a planned-and-executed episode as a self-contained Meshcat HTML replay, for any domain,
or replay one that an online run recorded.

The machinery every domain shares: run one episode (:func:`focus_drake.runs.online.episode.run_episode`)
with the station's MeshcatVisualizer recording, remember when each plan was made and when each
action started (simulated time), then animate the plans as :mod:`focus_drake.replay_style`
draws them (each plan's RRT tree and the model's planned states), in the domain's
:class:`~focus_drake.replay_style.ReplayStyle`.

Each domain's ``replay`` module (:mod:`focus_drake.rope.replay`, :mod:`focus_drake.water.replay`)
has ``replay_style(env)``, its :class:`~focus_drake.replay_style.ReplayStyle`; the domain table
(:mod:`focus_drake.domains.table`) names it, :func:`replay_style` finds it by domain, and
:func:`record_episode_with` records an episode in it (``focus-drake plan --record``:
:func:`focus_drake.runs.replays.record_episode`).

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

from focus_drake.checks.fields import load_json
from focus_drake.replay_style import ReplayStyle, TimedEnv, animate_plans, final_frame_direction

if TYPE_CHECKING:  # annotations only
    from pydrake.geometry import Meshcat

def record_episode_with(style: ReplayStyle, env, models, task, cfg, out_html, rng=None,
                        evaluation: bool = True) -> dict:
    """Run one episode (``focus_drake.runs.online.episode.run_episode``) with Meshcat recording on and
    write the replay to ``out_html``, drawn by ``style``. ``env`` must have been built with a
    Meshcat. Returns the episode's metrics (plus ``replay``: the file, and ``replay_seconds``:
    how long it plays)."""
    from focus_drake.runs.online.episode import planning_problem, run_episode
    from focus_drake.viz import save_recording

    station = env.station
    if station.visualizer is None:
        raise RuntimeError("record_episode needs an environment built with a Meshcat")
    meshcat, vis, domain = station.meshcat, station.visualizer, env.domain
    if cfg.d_max is None:
        raise ValueError("record_episode: cfg.d_max must be the float the command resolved (its "
                         "tree is coloured by it; focus_drake.learning.thresholds.resolve_thresholds)")
    d_max = float(cfg.d_max)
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
        style.mark_outcome(env, bool(metrics["success"]))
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
    metrics["replay_seconds"] = float(t_end)  # the replay's timeline is the simulated time
    return metrics


def record_episode(env, models, task, cfg, out_html, rng=None, evaluation: bool = True) -> dict:
    """Run one episode (``focus_drake.runs.online.episode.run_episode``) with Meshcat recording on,
    drawn in the domain's :func:`replay_style`, and write the replay to ``out_html``. ``env``
    must have been built with a Meshcat. Returns the episode's metrics (the domain table's
    ``episode_recorder`` of the rope and the water)."""
    return record_episode_with(replay_style(env), env, models, task, cfg, out_html, rng=rng,
                               evaluation=evaluation)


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
    from focus_drake.checks.inputs import format_numbers
    from focus_drake.runs.online.run_folder import read_config
    from focus_drake.domains.registry import load_any_scenario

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
    from focus_drake.runs.online.run_folder import recorded_thresholds
    from focus_drake.domains.registry import make_environment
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
    d_max = float(recorded_thresholds(run_dir, cfg)["d_max"])  # the d_max the run planned with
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
        # the re-simulated final state's outcome, the one drawn (its deviation is reported)
        style.mark_outcome(env, bool(env.domain.goal_reached(env.observe()[None], task.goal)[0]))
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
