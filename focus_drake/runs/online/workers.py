"""Parallel episodes: worker processes (the models are frozen within an iteration and episode k has
its own random stream, so an episode's result does not depend on which process runs it).

Part of the package :mod:`focus_drake.runs.online`."""

import os

from focus_drake.errors import InputError
from focus_drake.runs.online.episode import eval_episode, online_episode, planning_problem
from focus_drake.runs.online.run_folder import frozen_models, models_for_iteration, run_config
from focus_drake.threads import use_thread_policy


def _check_workers(workers) -> int:
    try:
        n = int(workers)
    except (TypeError, ValueError):
        raise InputError(f"workers must be a whole number >= 1, got {workers!r}") from None
    if n < 1:
        raise InputError(f"workers must be >= 1, got {workers}")
    return n


class EpisodePool:
    """``workers`` spawned processes, each with one torch thread and its own scene built from
    ``scenario``, that run online or evaluation episodes and send their results back; they exit
    when this process dies (even by SIGKILL). Only the parent writes to the run folder.

    When numba's cache lacks some kernel (a fresh clone), this process compiles the kernels
    into it while the workers build their scenes (:func:`focus_drake.numba_compile.warm_kernels`),
    and the workers wait for it before their first episode: they load the cache it wrote
    instead of each compiling the kernels again."""

    def __init__(self, workers: int, scenario: str):
        import multiprocessing as mp

        from focus_drake.interrupts import children_ignore_ctrl_c
        from focus_drake.numba_compile import kernels_cached, warm_kernels

        ctx = mp.get_context("spawn")
        kernels_ready = ctx.Event()
        warm = not kernels_cached()
        if not warm:
            kernels_ready.set()
        with children_ignore_ctrl_c():  # a Ctrl-C during their start-up is the parent's too
            self._pool = ctx.Pool(workers, initializer=_episode_worker_init,
                                  initargs=(os.getpid(), str(scenario), kernels_ready))
        if warm:
            try:
                warm_kernels()
            except BaseException:
                self.close()
                raise
            finally:
                kernels_ready.set()

    def imap(self, jobs):
        """Results of ``jobs`` in order: (key, trajectory, metrics, plans, domain name) each."""
        return self._pool.imap(_episode_worker_job, jobs, chunksize=1)

    def close(self) -> None:
        self._pool.terminate()
        self._pool.join()


_WORKER: dict = {}
_KERNEL_WAIT_SECONDS = 600.0  # a worker waits this long at most for the parent, then compiles itself


def _episode_worker_init(parent_pid: int, scenario: str, kernels_ready=None) -> None:
    from focus_drake.locks import exit_with_parent

    use_thread_policy(1)
    exit_with_parent(parent_pid)  # a worker dies with its run (kill -9 included)
    from focus_drake.domains.registry import make_environment

    _WORKER["env"] = make_environment(scenario)
    _WORKER["models"] = (None, None)
    _WORKER["configs"] = {}
    if kernels_ready is not None:  # the parent is compiling the kernels into numba's cache
        kernels_ready.wait(timeout=_KERNEL_WAIT_SECONDS)


def _episode_worker_job(job):
    """("online", run_dir, iteration, k) or ("eval", run_dir, iteration, e, plan_time_limit_s)
    -> (k or e, trajectory, metrics, plans, domain name)."""
    kind, run_dir, iteration, k = job[:4]
    env = _WORKER["env"]
    if run_dir not in _WORKER["configs"]:
        cfg = run_config(run_dir)  # gamma and d_max: the run's resolved floats
        _WORKER["configs"][run_dir] = (cfg, env.tasks(), planning_problem(env, cfg.planner_max_steps))
    cfg, tasks, problem = _WORKER["configs"][run_dir]
    key = (kind, run_dir, iteration)
    if _WORKER["models"][0] != key:
        _WORKER["models"] = (None, None)  # free the previous iteration's models first
        if kind == "online":
            models = models_for_iteration(run_dir, cfg, iteration, env.domain)
        else:
            models = frozen_models(run_dir, cfg, iteration, env.domain)
        _WORKER["models"] = (key, models)
    models = _WORKER["models"][1]
    if kind == "online":
        traj, metrics, plans = online_episode(env, models, tasks, problem, cfg, k)
    else:
        traj, metrics, plans = eval_episode(env, models, tasks, problem, cfg, iteration, k, job[4])
    return k, traj, metrics, plans, env.domain.name
