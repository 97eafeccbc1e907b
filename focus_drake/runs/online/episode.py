"""One episode: plan with the models, execute in the environment, replan (open or closed loop); the
models and how they are loaded.

Part of the package :mod:`focus_drake.runs.online`."""

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from focus_drake.errors import UserError
from focus_drake.planning.problem import PlanningProblem
from focus_drake.runs.online.config import OnlineConfig, RunError, planner_config


def planning_problem(env, max_steps: int = 1) -> PlanningProblem:
    """The planning problem of an environment (``Environment.planning_problem``)."""
    return env.planning_problem(max_steps=max_steps)


@dataclass
class Models:
    dynamics: object
    mde: object = None  # None: plan without an MDE

    def predict(self, states, actions):
        return self.dynamics.predict(states, actions)


def load_dynamics_checkpoint(path, domain, hidden=None):
    """The dynamics model of a checkpoint file or a shipped model's name (``source_rope``) for
    ``domain`` (None: the checkpoint's); a missing or unreadable file is a RunError naming it."""
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.paths import resolve_model_path

    try:
        path = resolve_model_path(path)
    except FileNotFoundError as exc:
        raise RunError(f"dynamics {exc}") from None
    try:
        return load_dynamics(path, domain, hidden=hidden)
    except UserError as exc:  # a bad file (torch's own errors are CheckpointErrors); not a bug
        raise RunError(f"cannot load dynamics checkpoint {path}: {exc}") from exc


def load_mde_checkpoint(path, domain):
    """The MDE of a checkpoint file for ``domain``; a missing or unreadable file is a RunError
    naming it."""
    from focus_drake.learning.mde.estimator import ModelDeviationEstimator

    path = Path(path)
    if not path.exists():
        raise RunError(f"MDE checkpoint not found: {path}")
    try:
        return ModelDeviationEstimator.load(path, domain)
    except UserError as exc:  # a bad file; anything else is a bug and keeps its traceback
        raise RunError(f"cannot load MDE checkpoint {path}: {exc}") from exc


# The former private names (kept for callers outside the package).
_load_dynamics = load_dynamics_checkpoint
_load_mde = load_mde_checkpoint


def run_episode(env, models: Models, task, rng: np.random.Generator, cfg: OnlineConfig,
                problem: PlanningProblem, evaluation: bool = False, plan_time_limit_s=None,
                on_plan=None):
    """Plan and execute until the goal is reached or the limits run out.

    Returns (trajectory dict for ``save_trajectory``, metrics dict). With ``evaluation`` the
    planner makes no random accepts and execution stops to replan as soon as the observed
    state deviates from the plan by more than ``cfg.replan_error``.

    ``cfg.execution == "closed_loop"``: a plan runs for at most ``cfg.closed_loop_every``
    actions, or until the observed state is more than ``cfg.closed_loop_deviation`` (None: the
    run's gamma) from the planned one, then the planner starts again from the observed state;
    the episode's action budget is the open loop's (attempts x max_actions_per_plan), and the
    number of plans is at most that budget / closed_loop_every.

    A plan without actions (the planner added no edge: "not progressing") is handled by
    ``cfg.empty_plan``: ``"recovery"`` executes one random feasible action instead (the
    original's random recovery policy, see :func:`recovery_plan`); ``"use_attempt"`` (the rule
    before issue 25) executes nothing and the attempt is used up.

    ``cfg.gamma`` and ``cfg.d_max`` are the thresholds as floats, resolved where the run or the
    command started (a run folder's: :func:`focus_drake.runs.online.run_folder.run_config`); the
    planner needs d_max with an MDE, closed-loop execution gamma.
    """
    from focus_drake.planning.rrt import plan as rrt_plan

    domain = env.domain
    pcfg = planner_config(cfg, evaluation, plan_time_limit_s)
    t_start = time.perf_counter()
    state = env.reset_to_task(task)
    states, actions, contact, planned, attempt_of, plan_err = [state], [], [], [], [], []
    plans, plans_reaching, plan_seconds, sim_seconds = 0, 0, 0.0, 0.0
    plan_records = []
    goal = np.asarray(task.goal, float)
    success = bool(domain.goal_reached(state[None], goal)[0])
    budget = cfg.attempts_per_episode * cfg.max_actions_per_plan  # actions per episode
    if cfg.execution == "closed_loop":
        per_plan = min(cfg.closed_loop_every, cfg.max_actions_per_plan)
        max_plans = -(-budget // per_plan)
        deviation_limit = closed_loop_deviation(cfg)
    else:
        per_plan, max_plans, deviation_limit = cfg.max_actions_per_plan, cfg.attempts_per_episode, None
    for attempt in range(max_plans):
        if success or time.perf_counter() - t_start > cfg.episode_time_limit_s or len(actions) >= budget:
            break
        t0 = time.perf_counter()
        p = rrt_plan(state, goal, models.dynamics, models.mde, problem.feasible,
                     problem.sample_actions, domain, pcfg, rng, projection=problem.projection,
                     sample_target=problem.sample_target, action_norm=problem.action_norm)
        plan_seconds += time.perf_counter() - t0
        plans += 1
        plans_reaching += int(p.reached_goal)
        record = {"reached_goal": bool(p.reached_goal), "goal_distance": float(p.goal_distance),
                  "length": int(len(p.actions)), "seconds": round(p.stats.planning_seconds, 3),
                  "extensions": int(p.stats.extensions), "tree_size": int(p.stats.tree_size),
                  "stop_reason": p.stats.stop_reason,
                  "accepted_extensions": int(p.stats.accepted_extensions),
                  "random_accepts": int(p.stats.random_accepts), "recovery": False}
        plan_records.append(record)
        if on_plan is not None:
            on_plan(p, state)
        if len(p.actions) == 0 and cfg.empty_plan == "recovery":
            p = recovery_plan(state, models.dynamics, problem, domain, rng, pcfg.num_candidates)
            record["recovery"] = p is not None
        if p is None or len(p.actions) == 0:
            continue
        t0 = time.perf_counter()
        for i, action in enumerate(p.actions[: min(per_plan, budget - len(actions))]):
            tr = env.step(action)
            if not tr.feasible:
                break
            states.append(tr.next_state)
            actions.append(tr.action)
            contact.append(tr.contact)
            planned.append(p.states[i + 1])
            attempt_of.append(attempt)
            deviation = float(domain.distance(p.states[i + 1][None], tr.next_state[None])[0])
            plan_err.append(deviation)
            state = tr.next_state
            if bool(domain.goal_reached(state[None], goal)[0]):
                break
            if evaluation and deviation > cfg.replan_error:
                break
            if deviation_limit is not None and deviation > deviation_limit:
                break
        sim_seconds += time.perf_counter() - t0
        success = bool(domain.goal_reached(state[None], goal)[0])
    n = len(actions)
    S = domain.state_dim
    states_arr = np.array(states).reshape(-1, S)
    actions_arr = np.array(actions).reshape(n, domain.action_dim)
    # One batched call for the model's one-step predictions along the executed actions.
    model_next = models.predict(states_arr[:-1], actions_arr) if n else np.zeros((0, S))
    model_error = domain.distance(model_next, states_arr[1:]) if n else np.zeros(0)
    traj = {
        "states": states_arr, "actions": actions_arr, "contact": np.array(contact, dtype=bool),
        "planned_next": np.array(planned).reshape(n, S), "model_next": np.asarray(model_next).reshape(n, S),
        "plan_error": np.array(plan_err, dtype=float), "attempt": np.array(attempt_of, dtype=np.int64),
    }
    metrics = {
        "task": task.name, "success": success, "plans": plans, "plans_reaching_goal": plans_reaching,
        "final_goal_distance": float(domain.goal_distance(state[None], goal)[0]),
        "transitions": n, "contact_transitions": int(np.sum(contact)),
        "model_error": float(np.mean(model_error)) if n else float("nan"),
        "planning_seconds": round(plan_seconds, 3), "sim_seconds": round(sim_seconds, 3),
        "episode_seconds": round(time.perf_counter() - t_start, 3), "plan_records": plan_records,
    }
    return traj, metrics


def recovery_plan(state, dynamics, problem: PlanningProblem, domain, rng, num_candidates: int):
    """A one-action plan for a planner that added no edge, or None if no sampled action is
    feasible: the first of ``num_candidates`` random actions (the planner's own sampler, first
    step only) whose predicted transition passes the problem's feasibility. The MDE is not
    asked, as in the original: when its planner was "not progressing" the episode executed a
    random valid action from its random recovery policy (plan_and_execute.py lines 195-244,
    random_recovery_policy.py line 14 and recovery_trials/random/params.hjson at cdee39f6,
    switched on by use_recovery in planner_configs/common.hjson line 11) and the attempt
    counted (plan_and_execute.py line 191)."""
    from focus_drake.planning.rrt import Plan

    x = np.asarray(state, dtype=float).reshape(1, -1)
    actions, _ = problem.sample_actions(x[0], num_candidates, rng)
    actions = np.asarray(actions, dtype=float).reshape(num_candidates, domain.action_dim)
    starts = np.repeat(x, num_candidates, axis=0)
    predicted = np.asarray(dynamics.predict(starts, actions), dtype=float).reshape(num_candidates, -1)
    ok = np.isfinite(predicted).all(axis=1)
    if problem.feasible is not None:
        ok &= np.asarray(problem.feasible(starts, actions, predicted), dtype=bool).reshape(-1)
    if not ok.any():
        return None
    i = int(np.flatnonzero(ok)[0])
    end = predicted[i:i + 1]
    return Plan(actions=actions[i:i + 1], states=np.concatenate([x, end]), errors=np.full(1, np.nan),
                random_accepted=np.ones(1, dtype=bool), reached_goal=False, goal_distance=float("nan"),
                goal=None)


def closed_loop_deviation(cfg: OnlineConfig) -> float:
    """The deviation from the plan that makes closed-loop execution replan: the configured
    value, else the run's gamma (a float: resolved where the run or command starts,
    focus_drake.runs.online.run_folder.run_config)."""
    if cfg.closed_loop_deviation is not None:
        return float(cfg.closed_loop_deviation)
    if cfg.gamma is None:
        raise ValueError("OnlineConfig.gamma: closed-loop execution needs the run's gamma as a float "
                         "(resolved where the run or command starts)")
    return float(cfg.gamma)


def online_episode(env, models: Models, tasks, problem: PlanningProblem, cfg: OnlineConfig, k: int):
    """Online episode k: task ``k mod #tasks``, random stream ``[seed, k]``. Returns
    (trajectory, metrics, plans) - the plans are recorded for replays."""
    rng = np.random.default_rng([cfg.seed, k])
    plans = []
    traj, metrics = run_episode(env, models, tasks[k % len(tasks)], rng, cfg, problem,
                                on_plan=lambda p, _state: plans.append(p))
    return traj, metrics, plans


def eval_episode(env, models: Models, tasks, problem: PlanningProblem, cfg: OnlineConfig, iteration: int,
                 e: int, plan_time_limit_s: float):
    """Evaluation episode e of ``iteration``'s frozen models: random stream [seed, 7919, it, e].
    Returns (trajectory, metrics, plans)."""
    rng = np.random.default_rng([cfg.seed, 7919, iteration, e])
    plans = []
    traj, metrics = run_episode(env, models, tasks[e % len(tasks)], rng, cfg, problem, evaluation=True,
                                plan_time_limit_s=plan_time_limit_s,
                                on_plan=lambda p, _state: plans.append(p))
    return traj, metrics, plans
