"""Evaluation of the frozen models of every iteration of a run.

Part of the package :mod:`focus_drake.runs.online`."""

import json
import math
from pathlib import Path

from focus_drake.checks.fields import load_json
from focus_drake.data import atomic_save_npz, atomic_write_json, staged_writes
from focus_drake.runs.online.episode import eval_episode, planning_problem
from focus_drake.runs.online.config import RunError
from focus_drake.runs.online.records import read_episode, read_iteration
from focus_drake.runs.online.run_folder import (
    finished_iterations,
    frozen_models,
    iteration_record_path,
    run_config,
)
from focus_drake.runs.online.workers import EpisodePool, _check_workers
from focus_drake.threads import use_thread_policy


def evaluate_run(run_dir, episodes_per_iteration: int = 10, iterations=None, plan_time_limit_s: float | None = None,
                 progress: bool = True, env=None, workers: int = 1) -> list[dict]:
    """Episodes on the scenario's fixed tasks with each iteration's frozen models, no random
    accepts, the run's planner (``plan_time_limit_s`` None: its ``planner_time_limit_s``, a
    safety cap under the original's stop rule, recorded in each row), replanning when the
    observed error exceeds ``replan_error``. Resumable: results go to evaluation/eval_III_EEE.json one per episode
    (with the trajectory eval_III_EEE.npz and the plans eval_III_EEE_plans.npz, for replays).
    Iteration -1 (stored as 0 in the table) is the pre-trained model; iteration i uses the
    models fine-tuned after online iteration i. ``workers`` > 1 runs the episodes in worker
    processes (same results; this process writes every file). Returns the episode rows."""
    run_dir = Path(run_dir)
    cfg = run_config(run_dir)  # gamma and d_max: the run's resolved floats
    done_its = finished_iterations(run_dir, cfg)
    missing = [i for i in iterations or [] if i not in done_its]
    if missing:  # before anything is built or written
        from focus_drake.checks.inputs import format_numbers

        raise RunError(f"{run_dir}: no fine-tuned iteration {format_numbers(missing)} to evaluate "
                       f"(finished: {format_numbers(done_its) or 'none yet'})")
    use_thread_policy(cfg.torch_threads)
    if plan_time_limit_s is None:
        plan_time_limit_s = cfg.planner_time_limit_s
    workers = _check_workers(workers)
    if env is None and workers == 1:
        from focus_drake.domains.registry import make_environment

        env = make_environment(cfg.scenario)
    out = run_dir / "evaluation"
    out.mkdir(exist_ok=True)
    its = done_its if iterations is None else list(iterations)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(its) * episodes_per_iteration, desc=f"evaluate {cfg.method}", unit="episode")
    results = {}
    for it in its:
        for e in range(episodes_per_iteration):
            path = out / f"eval_{it:03d}_{e:03d}.json"
            if path.exists():
                results[it, e] = read_episode(path)
                if bar is not None:
                    bar.update(1)
    todo = [(it, e) for it in its for e in range(episodes_per_iteration) if (it, e) not in results]
    records = {it: read_iteration(iteration_record_path(run_dir, it)) for it in its}

    def finished(it, e, traj, metrics, plans, domain):
        from focus_drake.runs.plan_records import save_plans

        path = out / f"eval_{it:03d}_{e:03d}.json"
        metrics.update(iteration=it, eval_episode=e, method=cfg.method, seed=cfg.seed,
                       data_used=records[it]["transitions"], plan_time_limit_s=plan_time_limit_s)
        # JSON has no NaN: a value that is not a number (the model error of an episode that
        # executed nothing) is null, as the tables read it (runs.stats.episode_metrics).
        metrics = {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in metrics.items()}
        # The trajectory and the plans (for replays: focus-drake view --run), then the json that
        # marks the episode done, replaced together (an episode without its json is redone).
        with staged_writes():
            atomic_save_npz(path.with_suffix(".npz"), **traj)
            save_plans(path.with_name(path.stem + "_plans.npz"), plans, domain)
            atomic_write_json(path, metrics)
        results[it, e] = metrics
        if bar is not None:
            bar.update(1)

    try:
        if todo and workers > 1:
            pool = EpisodePool(workers, cfg.scenario)
            try:
                jobs = [("eval", str(run_dir), it, e, plan_time_limit_s) for it, e in todo]
                from focus_drake.domains.base import get_domain

                for (it, e), (_, traj, metrics, plans, domain) in zip(todo, pool.imap(jobs)):
                    finished(it, e, traj, metrics, plans, get_domain(domain))
            finally:
                pool.close()
        elif todo:
            tasks = env.tasks()
            problem = planning_problem(env, cfg.planner_max_steps)
            models, models_it = None, None
            for it, e in todo:
                if models_it != it:
                    models, models_it = frozen_models(run_dir, cfg, it, env.domain), it
                traj, metrics, plans = eval_episode(env, models, tasks, problem, cfg, it, e,
                                                    plan_time_limit_s)
                finished(it, e, traj, metrics, plans, env.domain)
    finally:
        if bar is not None:
            bar.close()
    rows = [results[it, e] for it in its for e in range(episodes_per_iteration)]
    from focus_drake.runs.stats import write_csv

    if rows:
        write_csv([{k: v for k, v in r.items() if k != "plan_records"} for r in rows], run_dir / "evaluation.csv")
    return rows
