"""The online loop: OnlineRun plans and executes episodes, fine-tunes after each iteration, writes
everything into its run folder, resumes after a crash.

Part of the package :mod:`focus_drake.runs.online`."""

import os
from dataclasses import asdict
from pathlib import Path

import numpy as np

from focus_drake.checks.fields import load_json
from focus_drake.data import (
    atomic_write_bytes,
    atomic_write_json,
    check_folder_kind,
    package_versions,
    remove_stale_temporaries,
    save_trajectory,
    staged_writes,
)
from focus_drake.runs.stats import finite_mean
from focus_drake.learning.precision import precision_record
from focus_drake.learning.pairing import dynamics_fingerprint
from focus_drake.locks import FolderLock
from focus_drake.runs.online.config import OnlineConfig, RunError, default_pretrained_for
from focus_drake.runs.online.episode import online_episode, planning_problem
from focus_drake.runs.online.finetune import _background_finetune, finetune_iteration
from focus_drake.runs.online.records import read_iteration
from focus_drake.runs.online.run_folder import (
    check_run_folder,
    completed_episodes,
    _count_transitions,
    episode_record_path,
    iteration_done,
    load_pretrained,
    models_for_iteration,
    models_source,
    _paths,
    read_config,
    read_episode_rows,
    recorded_thresholds,
    resume_differences,
    roll_back_unrecorded,
    run_thresholds,
    thresholds_line,
    with_thresholds,
)
from focus_drake.runs.online.workers import EpisodePool, _check_workers
from focus_drake.threads import use_thread_policy


class OnlineRun:
    """An online-learning run in ``run_dir`` (see the module docstring).

    ``OnlineRun(run_dir, config)`` starts a new run (the folder must not hold one);
    ``OnlineRun(run_dir, resume=True)`` continues one from its config.json;
    ``OnlineRun(run_dir, config, resume=True)`` checks that ``config`` is the run's, except that
    a larger ``iterations`` extends the run (config.json is updated, ``extended_from`` records
    the old count). Episode N always uses the random stream [seed, N], so an extended run
    equals one started with the larger count.

    ``pretrained``: the run's pre-trained model (of ``config.pretrained``) if the caller has
    loaded it already (the command line's check): the run uses it, and reads the checkpoint
    no more; None: the run loads it once (a new run: while checking the config; a resumed
    one: when it opens the folder). Every use in this process (the thresholds, the resume
    check, the first episodes, the first fine-tune) takes it from here, the episodes and
    fine-tunes a copy, so it stays as loaded. Worker processes (``workers`` > 1, an
    asynchronous fine-tune) load their own.
    """

    def __init__(self, run_dir, config: OnlineConfig | None = None, resume: bool = False, env=None,
                 pretrained=None):
        self.run_dir = Path(run_dir)
        self._env = env
        self._thresholds = None
        self.pretrained = pretrained
        check_folder_kind(self.run_dir, "online run", "run_dir")  # not into a dataset's folder
        if resume and not (self.run_dir / "config.json").exists():
            read_config(self.run_dir)  # RunError naming the missing config.json (no folder made)
        if not resume and config is not None:
            from focus_drake.checks.inputs import check_online_config

            if not config.pretrained:
                config = OnlineConfig(**{**asdict(config), "pretrained": default_pretrained_for(config.scenario)})
            config.validate()  # before the folder is created
            # the scenario and the pre-trained checkpoint too (loaded here unless given)
            self.pretrained = check_online_config(config, pretrained=pretrained)
        with FolderLock(self.run_dir, "online"):  # one writer per run folder
            self._init_locked(config, resume)

    def _init_locked(self, config, resume):
        cfg_path = self.run_dir / "config.json"
        if resume:
            self.config = read_config(self.run_dir)
            if config is not None:
                differs = resume_differences(self.config, config)
                if differs:
                    raise RunError(f"{cfg_path}: the run was started with other settings: asked for "
                                   f"{differs}; only a larger 'iterations' can extend a run")
            self.config.validate()
            if self.pretrained is None:
                self.pretrained = load_pretrained(self.config)  # (RunError naming it)
            check_run_folder(self.run_dir, self.config, self.pretrained)  # before config.json changes
            if config is not None and config.iterations > self.config.iterations:
                self._extend(cfg_path, config.iterations)
        else:
            if cfg_path.exists():
                raise RunError(f"{self.run_dir} already holds a run: pass resume=True (--resume) or another folder")
            if config is None:
                raise ValueError("a new run needs a config")
            if not config.pretrained:
                config = OnlineConfig(**{**asdict(config), "pretrained": default_pretrained_for(config.scenario)})
            self.config = config.validate()
            if self.pretrained is None:
                self.pretrained = load_pretrained(self.config)
            thresholds = run_thresholds(self.config, self.pretrained)
            self.run_dir.mkdir(parents=True, exist_ok=True)
            # the fingerprint: a resume checks that its pre-trained model is this one (check_run_folder)
            atomic_write_json(cfg_path, {"config": asdict(self.config), "thresholds": thresholds,
                                         "pretrained_fingerprint": dynamics_fingerprint(self.pretrained),
                                         "inference": precision_record(self.config.inference_precision),
                                         "versions": package_versions()})
        self.config.validate()
        for p in _paths(self.run_dir).values():
            if p.suffix != ".json":
                p.mkdir(parents=True, exist_ok=True)

    def _extend(self, cfg_path: Path, iterations: int) -> None:
        record = load_json(cfg_path.read_text())
        record.setdefault("extended_from", []).append(self.config.iterations)
        record["config"]["iterations"] = iterations
        atomic_write_json(cfg_path, record)
        self.config = read_config(self.run_dir)

    @property
    def episode_config(self) -> OnlineConfig:
        """The run's settings with its thresholds as floats (config.json's "thresholds", resolved
        when the run started): what its episodes plan with. ``config`` is the settings as
        recorded (gamma / d_max None: not given), which a resume compares."""
        if self._thresholds is None:
            self._thresholds = recorded_thresholds(self.run_dir, self.config, self.pretrained)
        return with_thresholds(self.config, self._thresholds)

    @property
    def env(self):
        if self._env is None:
            from focus_drake.domains.registry import make_environment

            self._env = make_environment(self.config.scenario)
        return self._env

    def run(self, progress: bool = True, stop_after_episodes: int | None = None,
            workers: int = 1) -> dict:
        """Run (or continue) until every iteration is fine-tuned. ``stop_after_episodes``
        returns early after that many new episodes (for tests and demos). Holds the run
        folder's lock (a second writer is refused naming this process's PID). ``workers`` > 1
        runs each iteration's episodes in that many worker processes (see
        :class:`EpisodePool`; the data is the same for any number of workers). Workers build
        their own scene from ``config.scenario`` (an ``env`` given to the constructor is used by
        the parent only)."""
        with FolderLock(self.run_dir, "online"):
            return self._run_locked(progress, stop_after_episodes, workers)

    @property
    def fingerprint(self) -> dict:
        """Scenario fingerprint and seed stored in every episode file."""
        from focus_drake.checks.integrity import scenario_fingerprint
        from focus_drake.domains.registry import load_any_scenario

        if getattr(self, "_fingerprint", None) is None:
            # From the scenario file as the run names it (as check_run_folder computes it).
            self._fingerprint = scenario_fingerprint(load_any_scenario(self.config.scenario),
                                                     self.config.seed)
        return self._fingerprint

    def _run_locked(self, progress: bool, stop_after_episodes: int | None, workers: int = 1) -> dict:
        cfg = self.config
        # A killed run's half-written files (evaluation/ is evaluate's, which takes no lock).
        remove_stale_temporaries(self.run_dir, (".", "data", "episodes", "plans", "models", "iterations"))
        # A step cut short between the renames of its files: its files without its record.
        roll_back_unrecorded(self.run_dir)
        use_thread_policy(cfg.torch_threads)
        workers = _check_workers(workers)
        env = self.env
        tasks = env.tasks()
        if not tasks:
            raise RunError(f"scenario {cfg.scenario} lists no tasks (start/goal pairs)")
        problem = planning_problem(env, cfg.planner_max_steps)
        total = cfg.iterations * cfg.episodes_per_iteration
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=total, initial=completed_episodes(self.run_dir), desc=f"online {cfg.method}",
                       unit="episode")
        background = None
        pool = None
        new_episodes = 0
        try:
            for iteration in range(cfg.iterations):
                first, last = iteration * cfg.episodes_per_iteration, (iteration + 1) * cfg.episodes_per_iteration
                if completed_episodes(self.run_dir) >= last and iteration_done(self.run_dir, iteration):
                    continue
                # Episodes need the models of iteration - 1 (or - 2 when asynchronous).
                needed = models_source(cfg, iteration)
                if needed >= 0 and not iteration_done(self.run_dir, needed):
                    background = self._join(background)
                    if not iteration_done(self.run_dir, needed):
                        finetune_iteration(self.run_dir, needed, pretrained=self.pretrained)
                if workers > 1 and completed_episodes(self.run_dir) < last:
                    if pool is None:
                        pool = EpisodePool(workers, cfg.scenario)
                    budget = None if stop_after_episodes is None else stop_after_episodes - new_episodes
                    done = self._parallel_episodes(pool, iteration, last, bar, budget)
                    new_episodes += done
                    if budget is not None and done >= budget:
                        return self.summary()
                models = None
                while completed_episodes(self.run_dir) < last:
                    k = completed_episodes(self.run_dir)
                    if models is None:
                        models = models_for_iteration(self.run_dir, cfg, iteration, env.domain,
                                                      pretrained=self.pretrained)
                    self._episode(env, models, tasks, problem, k, iteration)
                    new_episodes += 1
                    if bar is not None:
                        bar.update(1)
                    if stop_after_episodes is not None and new_episodes >= stop_after_episodes:
                        return self.summary()
                # Fine-tune after this iteration (in the background when asynchronous).
                background = self._join(background)
                if not iteration_done(self.run_dir, iteration):
                    if cfg.async_finetune and iteration < cfg.iterations - 1:
                        background = self._start_background(iteration)
                    else:
                        finetune_iteration(self.run_dir, iteration, pretrained=self.pretrained)
                self.write_tables()
            background = self._join(background)
            for iteration in range(cfg.iterations):
                if not iteration_done(self.run_dir, iteration):
                    finetune_iteration(self.run_dir, iteration, pretrained=self.pretrained)
        except KeyboardInterrupt:
            if background is not None:  # it ignores Ctrl-C (exit_with_parent); its files are atomic
                background.terminate()
            raise
        finally:
            if pool is not None:
                pool.close()
            if background is not None:
                background.join()
            if bar is not None:
                bar.close()
        self.write_tables()
        return self.summary()

    def _episode(self, env, models, tasks, problem, k, iteration):
        traj, metrics, plans = online_episode(env, models, tasks, problem, self.episode_config, k)
        self._write_episode(k, iteration, traj, metrics, plans, env.domain)

    def _write_episode(self, k, iteration, traj, metrics, plans, domain):
        """Episode k's trajectory, plans and record, replaced together (data.staged_writes:
        on an OS error none is), the record last: it marks the episode done, and a kill
        between the renames leaves files without a record, which the next run() rolls back
        (run_folder.roll_back_unrecorded) and redoes. The parent is the only writer of the
        run folder."""
        cfg = self.config
        data_used = _count_transitions(self.run_dir, iteration, cfg)
        from focus_drake.runs.plan_records import save_episode_plans

        metrics.update(episode=k, iteration=iteration, method=cfg.method, seed=cfg.seed, data_used=data_used)
        with staged_writes():
            save_trajectory(self.run_dir / "data", k, traj["states"], traj["actions"], traj["contact"],
                            fingerprint=self.fingerprint,
                            **{key: traj[key] for key in ("planned_next", "model_next", "plan_error", "attempt")})
            save_episode_plans(self.run_dir / "plans", k, plans, domain)
            atomic_write_json(episode_record_path(self.run_dir, k), metrics)

    def _parallel_episodes(self, pool, iteration, last, bar, budget=None) -> int:
        """The rest of ``iteration``'s episodes (up to ``budget`` of them) in ``pool``; results
        come back in episode order and are written here. Returns how many were written."""
        first = completed_episodes(self.run_dir)
        todo = list(range(first, last))
        if budget is not None:
            todo = todo[:max(budget, 0)]
        jobs = [("online", str(self.run_dir), iteration, k) for k in todo]
        written = 0
        for k, traj, metrics, plans, domain in pool.imap(jobs):
            from focus_drake.domains.base import get_domain

            self._write_episode(k, iteration, traj, metrics, plans, get_domain(domain))
            written += 1
            if bar is not None:
                bar.update(1)
        return written

    def _start_background(self, iteration):
        import multiprocessing as mp

        import os

        from focus_drake.interrupts import children_ignore_ctrl_c

        proc = mp.get_context("spawn").Process(target=_background_finetune,
                                               args=(str(self.run_dir), iteration, os.getpid()))
        with children_ignore_ctrl_c():  # a Ctrl-C during its start-up is the parent's too
            proc.start()
        return proc

    @staticmethod
    def _join(proc):
        if proc is not None:
            proc.join()
            if proc.exitcode != 0:
                raise RunError(f"background fine-tuning failed (exit code {proc.exitcode})")
        return None

    def write_tables(self) -> None:
        from focus_drake.runs.stats import write_csv

        rows = [{k: v for k, v in r.items() if k != "plan_records"} for r in read_episode_rows(self.run_dir)]
        its = []
        for path in sorted((self.run_dir / "iterations").glob("iteration_*.json")):
            rec = read_iteration(path)
            flat = {"iteration": rec["iteration"], "transitions": rec["transitions"], "seconds": rec["seconds"],
                    "fraction_below_gamma": rec.get("fraction_below_gamma", float("nan"))}
            for key, value in rec.get("dynamics", {}).items():
                flat[f"dynamics_{key}"] = value
            for key, value in rec.get("mde", {}).items():
                flat[f"mde_{key}"] = value
            its.append(flat)
        # The tables are derived from the records (rewritten whole each time); replaced together.
        with staged_writes():
            if rows:
                write_csv(rows, self.run_dir / "metrics.csv")
            if its:
                write_csv(its, self.run_dir / "iterations.csv")
            atomic_write_bytes(self.run_dir / "report.txt", self.report().encode())

    def summary(self) -> dict:
        rows = read_episode_rows(self.run_dir)
        return {
            "episodes": len(rows),
            "success_rate": float(np.mean([r["success"] for r in rows])) if rows else float("nan"),
            "transitions": int(sum(r["transitions"] for r in rows)),
            "iterations_fine_tuned": sum(iteration_done(self.run_dir, i) for i in range(self.config.iterations)),
        }

    def report(self) -> str:
        cfg = self.config
        rows = read_episode_rows(self.run_dir)
        lines = [f"FOCUS online run: method {cfg.method}, seed {cfg.seed}, scenario {cfg.scenario}",
                 f"pre-trained model {cfg.pretrained}; {thresholds_line(self.run_dir, named=cfg.pretrained)}",
                 f"{len(rows)} episodes, {sum(r['transitions'] for r in rows)} transitions", "",
                 "iteration  episodes  success  plans->goal  model_error  plan_s  sim_s"]
        for it in range(cfg.iterations):
            group = [r for r in rows if r["iteration"] == it]
            if not group:
                continue
            plans = sum(r["plans"] for r in group)
            lines.append(
                f"{it:9d}  {len(group):8d}  {np.mean([r['success'] for r in group]):7.2f}  "
                f"{(sum(r['plans_reaching_goal'] for r in group) / plans if plans else float('nan')):11.2f}  "
                f"{finite_mean([r['model_error'] for r in group]):11.4f}  "
                f"{sum(r['planning_seconds'] for r in group):6.1f}  {sum(r['sim_seconds'] for r in group):5.1f}")
        lines += ["", *report_legend(cfg)]
        return "\n".join(lines) + "\n"


def report_legend(cfg: OnlineConfig) -> list[str]:
    """The lines under report.txt's table that say what each column is."""
    from focus_drake.domains.base import get_domain
    from focus_drake.errors import UserError
    from focus_drake.runs.domain_configs import scenario_domain

    try:
        unit = get_domain(scenario_domain(cfg.scenario) or "rope").error_unit
    except (UserError, KeyError, OSError):
        unit = ""
    lag = "two iterations before (async_finetune)" if cfg.async_finetune else "the previous iteration"
    return [
        "columns (one row per online iteration, over its episodes):",
        f"  iteration    the online iteration; its episodes plan with the models fine-tuned after {lag}",
        "               (the first: the pre-trained dynamics model and no MDE)",
        "  episodes     episodes run in the iteration",
        "  success      fraction of those episodes that ended with the state in the goal region",
        "  plans->goal  fraction of the iteration's plans whose planned (model-predicted) path reached the goal",
        "  model_error  mean one-step error of the planning dynamics model on the executed transitions"
        + (f" ({unit}, the domain's distance)" if unit else " (the domain's weighted distance)"),
        "  plan_s       planning time summed over the iteration's episodes, s (wall clock)",
        "  sim_s        simulation time of the executed actions, summed, s (wall clock)",
    ]
