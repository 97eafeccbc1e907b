"""Sweeps: independent online runs (methods x seeds), then evaluation and one table/figure.

Each run is a separate process: a local process pool by default, or a Ray task on a cluster
with ``executor="ray"`` (docs/distributed.md). Runs are resumable, so a sweep can be restarted
(or a Ray task retried after its node was lost) and only unfinished work is redone; runs that
are already finished are not started again.

Ray storage model: the sweep root must be on storage that every node mounts at the same path
(NFS, a shared disk). The driver checks it before submitting anything: it writes a marker with
a random token into the root and one task per node must read it back, or the sweep refuses.
"""

from __future__ import annotations

import json
import os
import socket
import time
from contextlib import contextmanager
from dataclasses import asdict, replace
from pathlib import Path

from focus_drake.checks.fields import listed_twice, load_json
from focus_drake.errors import UserError

MARKER = ".focus_drake_sweep_marker"
ATTEMPTS = "ray_attempts"  # one record per Ray task attempt (node, pid, episode it resumed at)


MAX_LISTED = 100_000  # numbers a list like "0-9" may hold (a sweep of as many runs is beyond any machine)


class TooManyNumbers(ValueError):
    """A list like "0-4294967295" (it would be built in memory before anything else)."""


def parse_names(text: str) -> list[str]:
    """"focus, all_data" -> ["focus", "all_data"] (a flag's comma-separated names; empty parts dropped)."""
    return [part.strip() for part in str(text).split(",") if part.strip()]


def parse_seeds(text: str, what: str = "seeds") -> list[int]:
    """"0-9" -> 0..9, "0,3,5" -> [0, 3, 5], "2-4,7" -> [2, 3, 4, 7] (at most MAX_LISTED)."""
    seeds = []
    for part in str(text).split(","):
        part = part.strip()
        if "-" in part:
            a, b = part.split("-")
            if int(b) - int(a) + 1 + len(seeds) > MAX_LISTED:
                raise TooManyNumbers(f"'{part}' makes more than {MAX_LISTED} numbers")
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


def run_one(run_dir: str, config_dict: dict, eval_episodes: int, plan_time_limit_s: float | None,
            eval_iterations=None) -> list[dict]:
    """Run (or resume) one online run and evaluate it (every fine-tuned iteration, or only
    ``eval_iterations``); returns its evaluation rows."""
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.loop import OnlineRun
    from focus_drake.runs.online.evaluate import evaluate_run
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


def check_eval_iterations(eval_iterations, iterations: int) -> None:
    """Refuse evaluation iterations a run of ``iterations`` iterations will not fine-tune
    (:class:`~focus_drake.errors.InputError` naming ``--eval-iterations``): checked by the CLI
    and by :func:`sweep` before anything runs."""
    from focus_drake.errors import InputError
    from focus_drake.checks.inputs import format_numbers

    beyond = [i for i in eval_iterations or [] if not 0 <= i < iterations]
    if beyond:
        raise InputError(f"--eval-iterations: {format_numbers(beyond)} beyond the runs' "
                         f"{iterations} iterations (0..{iterations - 1})")


def finished_rows(run_dir, config_dict: dict, eval_episodes: int, eval_iterations=None) -> list[dict] | None:
    """The evaluation rows of a run that is completely finished with exactly these settings
    (every episode, every fine-tuning, every requested evaluation episode on disk), read in
    the order ``evaluate_run`` returns them; None when anything is left to do (or the folder
    is not such a run: then the run's own code decides, and names what is wrong)."""
    from focus_drake.runs.online.config import RunError
    from focus_drake.runs.online.run_folder import completed_episodes, iteration_done, read_config

    run_dir = Path(run_dir)
    try:
        cfg = read_config(run_dir)
    except (RunError, ValueError, KeyError, TypeError):
        return None
    if asdict(cfg) != config_dict:
        return None
    if completed_episodes(run_dir) < cfg.iterations * cfg.episodes_per_iteration:
        return None
    if not all(iteration_done(run_dir, i) for i in range(cfg.iterations)):
        return None
    if eval_episodes <= 0:
        return []
    its = range(cfg.iterations) if eval_iterations is None else eval_iterations
    rows = []
    for it in its:
        for e in range(eval_episodes):
            path = run_dir / "evaluation" / f"eval_{it:03d}_{e:03d}.json"
            try:
                rows.append(load_json(path.read_text()))
            except (OSError, json.JSONDecodeError):
                return None
    return rows


def sweep_jobs(root, base, methods, seeds, eval_episodes=10, plan_time_limit_s=None, eval_iterations=None):
    """The (run_dir, config, ...) arguments of every run, seed-major. A method or seed listed
    twice is refused (ValueError): its two runs would write one folder."""
    for what, items in (("methods", methods), ("seeds", seeds)):
        if listed_twice(items):
            raise ValueError(f"{what}: {', '.join(map(str, listed_twice(items)))} listed twice")
    jobs = []
    for seed in seeds:
        for method in methods:
            cfg = replace(base, method=method, seed=seed).validate()
            jobs.append((str(Path(root) / f"{method}_seed{seed}"), asdict(cfg), eval_episodes, plan_time_limit_s,
                         eval_iterations))
    return jobs


def sweep(root, base: "OnlineConfig", methods, seeds, workers: int = 2, executor: str = "local",
          eval_episodes: int = 10, plan_time_limit_s: float | None = None, progress: bool = True,
          eval_iterations=None, address: str | None = None, num_cpus: float = 1.0,
          max_retries: int = 3) -> list[dict]:
    """Every method x seed run (seed-major order, so a sweep stopped early has all methods of
    its first seeds), each evaluated after it finishes. Runs already finished are read from
    disk, not run again. Returns the evaluation rows in job order.

    ``executor="ray"``: one Ray task per run (``num_cpus`` each, retried up to ``max_retries``
    times when its worker or node dies; a retry resumes the run from its files) on the cluster
    at ``address`` ("auto", "HOST:PORT"; None starts a private single-machine Ray instance
    with ``workers * num_cpus`` CPUs)."""
    if executor not in ("local", "ray"):
        raise ValueError(f"unknown executor '{executor}' (local, ray)")
    if num_cpus <= 0:
        raise ValueError(f"--num-cpus: must be > 0, got {num_cpus}")
    if max_retries < 0:
        raise ValueError(f"--max-retries: must be >= 0, got {max_retries}")
    check_eval_iterations(eval_iterations, base.iterations)
    root = Path(root)
    # the jobs first: a refused list (a method or seed twice, a bad config) makes no folder
    jobs = sweep_jobs(root, base, methods, seeds, eval_episodes, plan_time_limit_s, eval_iterations)
    root.mkdir(parents=True, exist_ok=True)
    results: list = [finished_rows(job[0], job[1], job[2], job[4]) for job in jobs]
    todo = [i for i, r in enumerate(results) if r is None]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc=f"sweep ({executor})", unit="run")
    if todo:
        # On a fresh clone: compiled once here into numba's cache, which the runs' processes
        # then load (each would otherwise compile the kernels itself).
        from focus_drake.numba_compile import kernels_cached, warm_kernels

        if not kernels_cached():
            warm_kernels()
    try:
        if todo and executor == "ray":
            _ray_sweep(root, jobs, todo, results, address, workers, num_cpus, max_retries, bar)
        elif todo:
            import multiprocessing as mp

            import os

            from focus_drake.interrupts import children_ignore_ctrl_c
            from focus_drake.locks import exit_with_parent

            with children_ignore_ctrl_c():  # a Ctrl-C during the workers' start-up is the sweep's
                pool = mp.get_context("spawn").Pool(max(1, min(workers, len(todo))), initializer=exit_with_parent,
                                                    initargs=(os.getpid(),))
            with pool:
                for i, rows in pool.imap_unordered(_star, [(i, jobs[i]) for i in todo]):
                    results[i] = rows
                    if bar is not None:
                        bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return [row for rows in results for row in rows]


def _star(item):
    i, job = item
    return i, run_one(*job)


# ------------------------------------------------------------------------------------------
# Ray
# ------------------------------------------------------------------------------------------
class SweepError(UserError, RuntimeError):
    """A sweep cannot start or some of its runs failed (one line, names what is wrong)."""


def _import_ray():
    try:
        import ray
    except ImportError:
        raise SweepError("--executor ray needs Ray: pip install 'focus_drake[ray]' (make install "
                         "installs it from requirements.lock)") from None
    return ray


def parse_address(address):
    """None (a private single-machine instance), "auto" (the cluster this machine belongs to)
    or "HOST:PORT" (the head's GCS address); anything else is refused naming the flag."""
    if address is None or address == "auto":
        return address
    text = str(address).strip()
    if text.startswith("ray://"):
        raise SweepError(f"--address {text}: Ray Client (ray://) is not supported; run the driver on a "
                         "cluster node and pass the head's HOST:PORT (or auto)")
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise SweepError(f"--address '{text}': expected auto or HOST:PORT with a port in 1-65535 "
                         "(the address `ray start --head` prints)")
    return f"{host}:{int(port)}"


# Ray's switch for its single-machine mode (its default on macOS and Windows), read from the
# environment when ray._private.ray_constants is imported.
RAY_CLUSTER_SWITCH = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


@contextmanager
def loopback_only():
    """While a private Ray instance starts: every one of its servers listens on 127.0.0.1 only.

    Ray 2.60's servers (GCS, raylet, workers, the driver's own) bind to 127.0.0.1 when their
    node address is exactly that, and to every interface otherwise; but ``ray.init`` replaces a
    node address of 127.0.0.1 by the machine's (``services.resolve_ip_for_localhost``), except
    in Ray's single-machine mode, the one switched by ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``
    (``services.get_node_ip_address`` then returns loopback). So it is switched on in this
    process (the module constant, if Ray is already imported) and in the environment that
    the GCS and raylet inherit (and the workers and agents they start), and switched back
    after start-up. tests/runs/test_faults_ray_loopback.py lists the sockets."""
    import sys

    saved = os.environ.get(RAY_CLUSTER_SWITCH)
    constants = sys.modules.get("ray._private.ray_constants")
    saved_constant = getattr(constants, "ENABLE_RAY_CLUSTER", None)
    os.environ[RAY_CLUSTER_SWITCH] = "0"
    if constants is not None:
        constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        if saved is None:
            os.environ.pop(RAY_CLUSTER_SWITCH, None)
        else:
            os.environ[RAY_CLUSTER_SWITCH] = saved
        if constants is not None:
            constants.ENABLE_RAY_CLUSTER = saved_constant


def connect(address, num_cpus_local: float | None = None):
    """ray.init for a sweep driver; every failure is one SweepError line."""
    ray = _import_ray()
    address = parse_address(address)
    if address not in (None, "auto"):
        host, _, port = address.rpartition(":")
        try:
            socket.create_connection((host.strip("[]"), int(port)), timeout=5).close()
        except OSError as exc:
            raise SweepError(f"--address {address}: no Ray head reachable there ({exc.strerror or exc}); "
                             "start one with `ray start --head --port PORT` or pass --address auto") from None
    kwargs = dict(log_to_driver=False, logging_level="warning", configure_logging=True)
    try:
        if address is None:
            # A private instance for this machine only: every server of it on loopback.
            with loopback_only():
                ray.init(num_cpus=max(1, int(num_cpus_local or 1)), include_dashboard=False,
                         _node_ip_address="127.0.0.1", **kwargs)
        else:
            ray.init(address=address, **kwargs)
    except Exception as exc:  # noqa: BLE001 - ConnectionError, RuntimeError (version mismatch), ...
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise SweepError(f"--address {address}: cannot connect to Ray: {first}") from None
    return ray


def write_marker(root) -> str:
    """Write the storage marker (a fresh random token) into the sweep root; returns the token."""
    import secrets

    from focus_drake.data import atomic_write_json

    token = secrets.token_hex(16)
    atomic_write_json(Path(root) / MARKER, {"token": token, "host": socket.gethostname(), "time": time.time()})
    return token


def read_marker(root, token: str) -> str | None:
    """None when the root's marker holds ``token``, else what is wrong (one phrase)."""
    path = Path(root) / MARKER
    try:
        found = load_json(path.read_text()).get("token")
    except FileNotFoundError:
        return f"{path} does not exist there"
    except (OSError, json.JSONDecodeError, AttributeError) as exc:
        return f"cannot read {path} there ({exc})"
    return None if found == token else f"{path} holds another sweep's token there (not the same storage)"


def _node_check(root: str, token: str) -> dict:
    import ray

    return {"node": ray.get_runtime_context().get_node_id(), "host": socket.gethostname(),
            "problem": read_marker(root, token)}


def check_storage(ray, root, token: str, timeout_s: float = 300.0) -> list[dict]:
    """A task on every alive node that can run a run (has CPUs) reads the marker; refuses the
    sweep (SweepError naming the root and the node) unless every node sees it."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    nodes = [n for n in ray.nodes() if n.get("Alive") and n.get("Resources", {}).get("CPU", 0) > 0]
    if not nodes:
        raise SweepError("the Ray cluster has no alive node with CPUs")
    task = ray.remote(_node_check)
    refs = [task.options(num_cpus=0, max_retries=0, scheduling_strategy=NodeAffinitySchedulingStrategy(
        n["NodeID"], soft=False)).remote(str(root), token) for n in nodes]
    ready, _ = ray.wait(refs, num_returns=len(refs), timeout=timeout_s)
    if len(ready) < len(refs):
        raise SweepError(f"storage check: {len(refs) - len(ready)} Ray node(s) did not answer within {timeout_s:.0f} s")
    answers = ray.get(refs)
    for node, answer in zip(nodes, answers):
        if answer["problem"]:
            raise SweepError(
                f"sweep root {root} is not shared storage: on Ray node {node['NodeManagerAddress']} "
                f"(host {answer['host']}, node {node['NodeID'][:12]}) {answer['problem']}; put --root on storage "
                "every node mounts at the same path (docs/distributed.md)")
    return answers


def _ray_run(job, root: str, token: str, threads_env: dict) -> list[dict]:
    """One run as a Ray task: check the storage marker, record the attempt, run/resume."""
    import ray

    from focus_drake.data import atomic_write_json
    from focus_drake.runs.online.run_folder import completed_episodes
    from focus_drake.threads import use_thread_policy

    os.environ.update(threads_env)
    use_thread_policy(1)  # one torch thread per task (docs/threads.md); run_one says so too
    problem = read_marker(root, token)
    if problem:
        raise SweepError(f"sweep root {root} is not shared storage: on host {socket.gethostname()} {problem}")
    ctx = ray.get_runtime_context()
    run_dir = Path(job[0])
    # A retry after a lost node: on network storage the dead attempt's folder lock can outlive
    # it until the file server expires its lease (NFSv4: about 90 s); wait for it, don't fail.
    from focus_drake.locks import lock_holder

    deadline = time.time() + LOCK_WAIT_S
    while run_dir.exists() and lock_holder(run_dir) is not None and time.time() < deadline:
        time.sleep(2.0)
    record = {"run": run_dir.name, "sweep_token": token, "node": ctx.get_node_id(), "host": socket.gethostname(),
              "pid": os.getpid(), "task": ctx.get_task_id(), "started": time.time(),
              "resumed_at_episode": completed_episodes(run_dir)}
    atomic_write_json(Path(root) / ATTEMPTS / f"{run_dir.name}.{record['started']:.6f}.{os.getpid()}.json", record)
    return run_one(*job)


def attempts(root, token: str | None = None) -> dict[str, list[dict]]:
    """The Ray task attempts recorded under a sweep root (of one sweep when ``token`` is given),
    per run, oldest first."""
    out: dict[str, list[dict]] = {}
    for path in sorted(Path(root).glob(f"{ATTEMPTS}/*.json")):
        try:
            rec = load_json(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if token is None or rec.get("sweep_token") == token:
            out.setdefault(rec["run"], []).append(rec)
    for recs in out.values():
        recs.sort(key=lambda r: r["started"])
    return out


LOCK_WAIT_S = 300.0  # how long a Ray attempt waits for a previous attempt's folder lock
THREADS_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def _ray_sweep(root, jobs, todo, results, address, workers, num_cpus, max_retries, bar):
    from tqdm import tqdm

    tqdm_write = tqdm.write
    ray = connect(address, workers * num_cpus)
    try:
        token = write_marker(root)
        check_storage(ray, root, token)
        env = dict(THREADS_ENV)
        if "DRAKE_ALLOW_NETWORK" in os.environ:  # the driver's Drake network policy, passed on
            env["DRAKE_ALLOW_NETWORK"] = os.environ["DRAKE_ALLOW_NETWORK"]
        task = ray.remote(_ray_run).options(num_cpus=num_cpus, max_retries=max_retries,
                                            runtime_env={"env_vars": env})
        pending = {task.remote(jobs[i], str(root), token, env): i for i in todo}
        failures = []
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                i = pending.pop(ref)
                name = Path(jobs[i][0]).name
                try:
                    results[i] = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:  # the run itself raised
                    cause = getattr(exc, "cause", None) or exc
                    failures.append(f"{name}: {type(cause).__name__}: {str(cause).strip().splitlines()[-1]}")
                    results[i] = []
                except ray.exceptions.RayError as exc:  # worker/node lost more than max_retries times
                    failures.append(f"{name}: lost after {max_retries} retries ({type(exc).__name__}); "
                                    "run the sweep again to resume it")
                    results[i] = []
                if bar is not None:
                    bar.update(1)
                    retried = sum(len(v) > 1 for v in attempts(root, token).values())
                    if retried:
                        bar.set_postfix(retried=retried)
        if failures:
            raise SweepError(f"{len(failures)} of {len(todo)} runs failed: " + "; ".join(failures))
        for name, recs in sorted(attempts(root, token).items()):
            if len(recs) > 1:
                tqdm_write(f"sweep: {name} ran {len(recs)} times (Ray retried it; resumed at episodes "
                      f"{[r['resumed_at_episode'] for r in recs]})")
    finally:
        ray.shutdown()


def gather(root) -> list[dict]:
    """Every evaluation row under a sweep folder (for re-plotting without re-running)."""
    rows = []
    for path in sorted(Path(root).glob("*/evaluation/eval_*.json")):
        rows.append(load_json(path.read_text()))
    return rows


def write_results(root, rows) -> dict:
    from focus_drake.runs.stats import plot_online_results, summarize, write_csv

    root = Path(root)
    table = summarize(rows)
    outputs = {"table": write_csv(table, root / "sweep_summary.csv"),
               "episodes": write_csv([{k: v for k, v in r.items() if k != "plan_records"} for r in rows],
                                     root / "sweep_episodes.csv"),
               "figure": plot_online_results(table, root / "sweep.png", title=f"online learning ({root.name})")}
    return outputs
