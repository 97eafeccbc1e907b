"""Record a planned-and-executed episode as a self-contained Meshcat HTML replay.

The replay shows the simulated scene (robot or grippers, rope, obstacles), the goal region,
each plan's RRT tree (edges between the rope centroids of parent and child nodes, coloured by
the MDE's predicted error: green below d_max, red above), and the planned rope (the model's
predicted rope after each action, a green polyline) over the executed rope, each shown while
its action runs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from focus_drake.viz import draw_rope, save_recording


class _TimedEnv:
    """Forwards to an environment and remembers when each step started (simulated time)."""

    def __init__(self, env):
        self._env = env
        self.step_times = []

    def __getattr__(self, name):
        return getattr(self._env, name)

    def step(self, action):
        self.step_times.append(self._env.context.get_time())
        return self._env.step(action)


def _draw_tree(meshcat, path, plan, domain, d_max):
    from pydrake.geometry import Rgba

    if plan.tree_states is None or plan.tree_parents is None or len(plan.tree_states) < 2:
        return
    child = np.flatnonzero(plan.tree_parents >= 0)
    parents = plan.tree_parents[child]
    centroid = domain.reference_point(plan.tree_states)
    errors = plan.tree_errors[child] if plan.tree_errors is not None else np.zeros(len(child))
    good = ~(errors >= d_max)
    for name, mask, rgba in (("trusted", good, Rgba(0.1, 0.7, 0.2, 0.7)), ("untrusted", ~good, Rgba(0.9, 0.2, 0.1, 0.7))):
        if mask.any():
            meshcat.SetLineSegments(f"{path}/{name}", centroid[parents[mask]].T, centroid[child[mask]].T, 1.0, rgba)


def record_episode(env, models, task, cfg, out_html, rng=None, evaluation: bool = True) -> dict:
    """Run one episode (``focus_drake.online.run_episode``) with Meshcat recording on; write
    the replay to ``out_html``. ``env`` must have been built with a Meshcat. Returns the
    episode's metrics."""
    from pydrake.geometry import Rgba, Sphere
    from pydrake.math import RigidTransform

    from focus_drake.online import planning_problem, run_episode

    station = env.station
    if station.visualizer is None:
        raise RuntimeError("record_episode needs an environment built with a Meshcat")
    meshcat = station.meshcat
    vis = station.visualizer
    domain = env.domain
    from focus_drake.learning.thresholds import model_d_max

    d_max = cfg.d_max if cfg.d_max is not None else model_d_max(models.dynamics, domain)
    timed = _TimedEnv(env)
    plans = []

    def on_plan(p, state):
        plans.append((p, len(timed.step_times), env.context.get_time()))

    meshcat.SetObject("/focus/goal", Sphere(domain.goal_tolerance), Rgba(0.2, 0.4, 1.0, 0.35))
    meshcat.SetTransform("/focus/goal", RigidTransform(np.asarray(task.goal, float)))
    vis.StartRecording(False)
    rng = rng or np.random.default_rng(0)
    traj, metrics = run_episode(timed, models, task, rng, cfg, planning_problem(env, cfg.planner_max_steps),
                                evaluation=evaluation, on_plan=on_plan)
    anim = vis.get_mutable_recording()
    t_end = env.context.get_time()
    step_times = timed.step_times + [t_end]
    for k, (p, first_step, t_plan) in enumerate(plans):
        path = f"/focus/plan_{k}"
        _draw_tree(meshcat, f"{path}/tree", p, domain, d_max)
        t_next = plans[k + 1][2] if k + 1 < len(plans) else t_end
        anim.SetProperty(0, f"{path}/tree", "visible", False)
        anim.SetProperty(anim.frame(t_plan), f"{path}/tree", "visible", True)
        anim.SetProperty(anim.frame(t_next), f"{path}/tree", "visible", False)
        executed = [i for i in range(len(p.actions)) if first_step + i < len(timed.step_times)
                    and timed.step_times[first_step + i] < t_next]
        for i in executed:
            rope_path = f"{path}/planned_rope_{i:03d}"
            draw_rope(meshcat, rope_path, p.states[i + 1][:75], rgba=(0.1, 0.85, 0.25, 1.0))
            anim.SetProperty(0, rope_path, "visible", False)
            anim.SetProperty(anim.frame(step_times[first_step + i]), rope_path, "visible", True)
            anim.SetProperty(anim.frame(step_times[first_step + i + 1]), rope_path, "visible", False)
    save_recording(station, out_html)
    metrics["replay"] = str(Path(out_html))
    return metrics
