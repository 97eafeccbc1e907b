"""Sweeps: independent online runs (methods x seeds), then evaluation and one table/figure.

Each run is a separate process (a local process pool by default, Ray tasks with
``executor="ray"`` when Ray is installed); runs are resumable, so a sweep can be restarted and
only unfinished work is redone.
"""

from __future__ import annotations

from dataclasses import asdict, replace
from pathlib import Path


def parse_seeds(text: str, what: str = "seeds") -> list[int]:
    """"0-9" -> 0..9, "0,3,5" -> [0, 3, 5], "2-4,7" -> [2, 3, 4, 7]."""
    seeds = []
    for part in str(text).split(","):
        part = part.strip()
        if "-" in part:
            a, b = part.split("-")
            seeds += list(range(int(a), int(b) + 1))
        elif part:
            seeds.append(int(part))
    if not seeds:
        raise ValueError(f"no {what} in '{text}'")
    return seeds


def parse_iterations(text) -> list[int] | None:
    """None/"" -> None (every iteration); "0,4,9" or "0-3,9" -> a sorted list."""
    if text is None or str(text).strip() in ("", "all"):
        return None
    return sorted(set(parse_seeds(text, "iterations")))


def run_one(run_dir: str, config_dict: dict, eval_episodes: int, plan_time_limit_s: float,
            eval_iterations=None) -> list[dict]:
    """Run (or resume) one online run and evaluate it (every fine-tuned iteration, or only
    ``eval_iterations``); returns its evaluation rows."""
    from focus_drake.online import OnlineConfig, OnlineRun, evaluate_run
    from focus_drake.threads import use_thread_policy

    use_thread_policy(1)  # one torch thread per run process (docs/threads.md)
    cfg = OnlineConfig(**config_dict)
    resume = (Path(run_dir) / "config.json").exists()
    # An existing run must have been started with these settings; a larger --iterations extends it.
    run = OnlineRun(run_dir, cfg, resume=resume)
    run.run(progress=False)
    if eval_episodes <= 0:
        return []
    return evaluate_run(run_dir, eval_episodes, iterations=eval_iterations, plan_time_limit_s=plan_time_limit_s,
                        progress=False)


def sweep_jobs(root, base, methods, seeds, eval_episodes=10, plan_time_limit_s=15.0, eval_iterations=None):
    """The (run_dir, config, ...) arguments of every run, seed-major."""
    jobs = []
    for seed in seeds:
        for method in methods:
            cfg = replace(base, method=method, seed=seed).validate()
            jobs.append((str(Path(root) / f"{method}_seed{seed}"), asdict(cfg), eval_episodes, plan_time_limit_s,
                         eval_iterations))
    return jobs


def sweep(root, base: "OnlineConfig", methods, seeds, workers: int = 2, executor: str = "local",
          eval_episodes: int = 10, plan_time_limit_s: float = 15.0, progress: bool = True,
          eval_iterations=None) -> list[dict]:
    """Every method x seed run (seed-major order, so a sweep stopped early has all methods of
    its first seeds), each evaluated after it finishes."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    jobs = sweep_jobs(root, base, methods, seeds, eval_episodes, plan_time_limit_s, eval_iterations)
    rows = []
    if executor == "ray":
        try:
            import ray
        except ImportError as exc:
            raise RuntimeError("--executor ray needs Ray: pip install 'focus_drake[ray]'") from exc
        ray.init(ignore_reinit_error=True)
        remote = ray.remote(run_one)
        for result in ray.get([remote.remote(*job) for job in jobs]):
            rows += result
    elif executor == "local":
        import multiprocessing as mp

        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(jobs), desc="sweep", unit="run")
        with mp.get_context("spawn").Pool(max(1, min(workers, len(jobs)))) as pool:
            for result in pool.starmap(run_one, jobs) if bar is None else _imap(pool, jobs, bar):
                rows += result
        if bar is not None:
            bar.close()
    else:
        raise ValueError(f"unknown executor '{executor}' (local, ray)")
    return rows


def _imap(pool, jobs, bar):
    for result in pool.imap_unordered(_star, jobs):
        bar.update(1)
        yield result


def _star(job):
    return run_one(*job)


def gather(root) -> list[dict]:
    """Every evaluation row under a sweep folder (for re-plotting without re-running)."""
    import json

    rows = []
    for path in sorted(Path(root).glob("*/evaluation/eval_*.json")):
        rows.append(json.loads(path.read_text()))
    return rows


def write_results(root, rows) -> dict:
    from focus_drake.evaluation import plot_online_results, summarize, write_csv

    root = Path(root)
    table = summarize(rows)
    outputs = {"table": write_csv(table, root / "sweep_summary.csv"),
               "episodes": write_csv([{k: v for k, v in r.items() if k != "plan_records"} for r in rows],
                                     root / "sweep_episodes.csv"),
               "figure": plot_online_results(table, root / "sweep.png", title=f"online learning ({root.name})")}
    return outputs
