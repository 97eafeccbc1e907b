"""Record planned-and-executed episodes as self-contained Meshcat HTML replays.

A replay shows the simulated scene (robot or grippers, rope, obstacles), the goal region,
each plan's RRT tree (edges between the reference points (rope: centroids) of parent and
child nodes, coloured by the MDE's predicted error: green below d_max, red at or above it,
grey without an MDE) and the planned rope (the model's predicted rope after each action, a
green polyline) over the executed (simulated) rope, each shown while its action runs. At the
final, held frame the last plan's tree, its last planned rope next to the executed rope, and
the goal stay visible. The camera frames the rope, the grippers and the goal over the episode.

* :func:`record_episode` runs a new episode (``focus_drake.runs.online.run_episode``) and records it
  (``focus-drake plan --record``, the demo).
* :func:`replay_recorded_episode` replays episode N of an online run folder from what the run
  recorded (``data/traj_N.npz``, ``plans/plans_N.npz``, ``episodes/episode_N.json``): the
  executed actions are re-simulated from the task's start (the replay checks that it meets the
  recorded states) and drawn with the recorded plans (``focus-drake view --run DIR --episode N``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from focus_drake.runs.episode_replay import (  # noqa: F401 - draw_tree, *_RGBA: old names
    TRUSTED_RGBA, UNSCORED_RGBA, UNTRUSTED_RGBA, ReplayStyle, TimedEnv, animate_plans, draw_tree,
    record_episode_with,
)
from focus_drake.viz import draw_rope, save_recording

PLANNED_ROPE_RGBA = (0.1, 0.85, 0.25, 1.0)
GOAL_RGBA = (0.7, 0.25, 0.95, 0.5)  # purple: apart from the blue left gripper

# The generic pieces live in focus_drake.runs.episode_replay (shared with the water); their old
# names here stay importable.
_TimedEnv = TimedEnv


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
        draw_rope(meshcat, path, np.asarray(state)[:rope_dim], rgba=PLANNED_ROPE_RGBA)
    return draw


def _animate_plans(meshcat, anim, plans, step_times, t_end, domain, d_max) -> None:
    """:func:`focus_drake.runs.episode_replay.animate_plans` with the planned ropes."""
    del t_end
    animate_plans(meshcat, anim, plans, step_times, d_max, _draw_planned_rope_of(domain), "planned_rope")


def _frame_points(domain, states, goal) -> np.ndarray:
    """The rope and grippers over the episode, and the goal: what the camera must show (None
    for domains whose states are not points)."""
    if domain.name != "rope":
        return None
    states = np.asarray(states, float).reshape(-1, domain.state_dim)
    return np.vstack([states.reshape(-1, 3), np.asarray(goal, float).reshape(1, 3)])


class RopeReplayStyle(ReplayStyle):
    """The rope's drawing: tree nodes at the rope's centroid, planned ropes as green polylines,
    the goal as a purple sphere (pinned in cluttered scenes), the camera on the rope, the
    grippers and the goal."""

    def __init__(self, domain):
        self._draw = _draw_planned_rope_of(domain)

    def draw_planned(self, meshcat, path, state):
        self._draw(meshcat, path, state)

    def set_goal(self, env, task):
        _set_goal(env.station.meshcat, env.domain, task.goal, env.scenario)

    def frame_points(self, env, states, goal):
        return _frame_points(env.domain, states, goal)


def record_episode(env, models, task, cfg, out_html, rng=None, evaluation: bool = True) -> dict:
    """Run one episode (``focus_drake.runs.online.run_episode``) with Meshcat recording on; write
    the replay to ``out_html``. ``env`` must have been built with a Meshcat. Returns the
    episode's metrics."""
    return record_episode_with(RopeReplayStyle(env.domain), env, models, task, cfg, out_html,
                               rng=rng, evaluation=evaluation, planned_name="planned_rope")


def _run_d_max(run_dir, cfg, domain) -> float:
    """The d_max the run planned with: config.json's resolved thresholds, else the configured
    one, else the domain's."""
    try:
        thresholds = json.loads((Path(run_dir) / "config.json").read_text()).get("thresholds") or {}
    except (OSError, json.JSONDecodeError):
        thresholds = {}
    if thresholds.get("d_max") is not None:
        return float(thresholds["d_max"])
    return float(cfg.d_max) if cfg.d_max else float(domain.d_max)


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


def replay_recorded_episode(run_dir, episode: int, out_html, meshcat=None,
                            evaluation_iteration: int | None = None) -> dict:
    """Replay episode ``episode`` of an online run folder (see the module docstring) into
    ``out_html``; with ``evaluation_iteration`` the evaluation episode ``episode`` of that
    iteration (``focus_drake.runs.online.evaluate_run``). Returns a summary: task, transitions,
    plans, success, ``max_state_deviation`` (m) between the re-simulated and the recorded
    states, the camera and the replay's duration (s)."""
    from focus_drake.runs.collect import make_environment
    from focus_drake.data import load_trajectory
    from focus_drake.runs.online import read_config
    from focus_drake.runs.plan_records import load_episode_plans
    from focus_drake.viz import start_meshcat

    run_dir = Path(run_dir)
    cfg = read_config(run_dir)
    metrics_file, traj_file, plan_file = recorded_episode_files(run_dir, episode, evaluation_iteration)
    if not metrics_file.exists():
        done = sorted(metrics_file.parent.glob(metrics_file.name.rsplit("_", 1)[0] + "_*.json"))
        have = f"{len(done)} finished" if done else "none finished"
        raise FileNotFoundError(f"{metrics_file}: no such episode in {run_dir} ({have})")
    metrics = json.loads(metrics_file.read_text())
    if not traj_file.exists() or not plan_file.exists():
        missing = traj_file if not traj_file.exists() else plan_file
        raise FileNotFoundError(f"{missing}: this run did not record it (runs made before "
                                "trajectories and plans were recorded cannot be replayed)")
    traj = load_trajectory(traj_file)
    recorded_plans = load_episode_plans(plan_file)
    meshcat = meshcat or start_meshcat()
    env = make_environment(cfg.scenario, meshcat=meshcat)
    if env.domain.name != "rope":
        raise ValueError(f"{cfg.scenario}: replays of recorded episodes support rope scenes only")
    tasks = {t.name: t for t in env.tasks()}
    if metrics["task"] not in tasks:
        raise ValueError(f"{metrics_file}: task '{metrics['task']}' is not in scenario {cfg.scenario}")
    task = tasks[metrics["task"]]
    domain, station = env.domain, env.station
    d_max = _run_d_max(run_dir, cfg, domain)
    states, actions = traj["states"], traj["actions"]
    attempts = traj.get("attempt", np.zeros(len(actions), np.int64))

    _set_goal(meshcat, domain, task.goal, env.scenario)
    start = env.reset_to_task(task)
    deviation = float(np.abs(start - states[0]).max())
    station.visualizer.StartRecording(False)
    step_times = []
    for i, action in enumerate(actions):
        step_times.append(env.context.get_time())
        tr = env.step(action)
        deviation = max(deviation, float(np.abs(tr.next_state - states[i + 1]).max()))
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
    _animate_plans(meshcat, anim, records, step_times, t_end, domain, d_max)
    from focus_drake.viz import frame_scene

    camera, target = frame_scene(meshcat, env.scenario, _frame_points(domain, states, task.goal))
    save_recording(station, out_html)
    return {"task": task.name, "transitions": int(len(actions)), "plans": len(recorded_plans),
            "success": bool(metrics.get("success")), "max_state_deviation": deviation,
            "replay": str(out_html), "goal": np.asarray(task.goal, float), "camera": camera,
            "camera_target": target, "duration": float(t_end)}
