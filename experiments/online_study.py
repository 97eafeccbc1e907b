"""The pre-registered online studies (docs/online.md): run their tiers in order, resumably,
and report their tests.

**v2** (issue 13, "Pre-registered: the decisive online study"), the record of the online phase
before issue 25:

    python experiments/online_study.py run --study v2 --root /work/data/lead_online_study --iterations 8
    python experiments/online_study.py run --study v2 --root ... --iterations 8 --tiers water
    python experiments/online_study.py report --study v2 --root /work/data/lead_online_study \\
        --out docs/results/online_rope_v2 --heldout /work/data/physics_target_rope_soft_seed2

**v3** (issue 26, "Pre-registered: the confirmatory online study"), the faithful online phase:

    python experiments/online_study.py run --study v3 --root /work/study/v3 \\
        --heldout-rope docs/results/online_rope_v3/heldout_bay2_seed2 \\
        --heldout-water docs/results/online_water_v3/heldout_water_seed2 \\
        --digests docs/results
    python experiments/online_study.py status --study v3 --root /work/study/v3 --digests docs/results
    python experiments/online_study.py status --study v3 --digests docs/results   # a clone: the runs done
    python experiments/online_study.py report --study v3 --digests docs/results --domain rope \\
        --out docs/results/online_rope_v3

``run`` executes the study's runs (``--parallel`` at a time), in the pre-registered order
(tier by tier, seed-major within a tier), each followed by its evaluation. It is resumable:
a finished run is read from disk, an unfinished one resumes from its files (kill -9 included;
a run folder is locked by its writer, and a worker process dies with this one). v3 also
*digests* each finished run (:func:`digest_run`): one small gzipped JSON with its config, every
iteration, episode and evaluation record and the held-out error of each iteration's model,
written under ``--digests`` as ``online_<domain>_v3/runs/<tier>/<method>_seed<s>.json.gz``. The
digests are what is committed (run folders are ~70 MB and may not outlive a session); a run
whose digest exists is done, so ``run`` resumes from a checkout's docs/results on a new machine.
v3 runs its tiers one after the other (a tier starts when the previous one has finished).
``status`` (v3) says, while the study runs, which runs are done (digested), started and to
start, whether each digest is whole (run-folder check passed, clean checkout, every record),
where each started run is (iteration, episodes, evaluation episodes) and about how much work
is left at the seconds the runs recorded. It is blind: it keeps counts and seconds, never
an outcome, so it can be run before a decision. ``report`` reads run folders (v2) or digests
(v3) and writes ``README``-ready tables (``study.md``), ``study.json`` and the Fig. 4 panels;
it never runs anything.
``compare --v2 FILE --v3 FILE [--domain rope] --out FILE`` puts two reports' ``study.json``
side by side (per method after each study's last iteration: the Fig. 4 metrics, the online
data's contact share and share below gamma, the primary tests and the decision).

Folders: ``ROOT/<tier>/<method>_seed<s>``. v2 tiers: ``primary``, ``phi_global``,
``phi_const``, ``closed_loop`` (rope, ``target_rope_soft``), ``water`` (``target_watering``)
and the exploratory ``dmax_gamma``. v3 tiers: ``primary`` (rope, ``target_rope_bay2``),
``water``, then the variants ``closed_loop`` and ``dmax_gamma``. Every setting is in
:func:`study_jobs` / :func:`study_jobs_v3`; the numbers that decide are the ones in
docs/online.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections import defaultdict
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from focus_drake.data import save_figure
from focus_drake.errors import InputError, UserError
from focus_drake.runs.stats import (EPISODE_METRICS, METHOD_COLORS, discordant_pairs, episode_metrics, fmt, fmt_p,
                                    holm, mcnemar_exact, two_level_bootstrap_ci)

SEEDS = (0, 1, 2, 3, 4)
EVAL_EPISODES = 20
EVAL_PLAN_LIMIT_S = 5.0
ROPE_SCENARIO = "target_rope_soft"
WATER_SCENARIO = "target_watering"
GAMMA_ROPE = 0.0511  # the shipped source_rope checkpoint's calibrated gamma (checked at run time)
PHI_CONST_C = round(math.log(9.0) / GAMMA_ROPE, 1)  # 43.0: weights 0.9 / 0.1 at e = 0 / 2 gamma at j = 0
TIERS = ("primary", "phi_global", "phi_const", "closed_loop", "water", "dmax_gamma")
# Exploratory, chosen after the primary tier (docs/online.md): fresh seeds, d_max = gamma.
EXPLORATORY = ("dmax_gamma",)
TIER_SEEDS = {"dmax_gamma": (100, 101, 102, 103, 104)}
METHODS = ("focus", "all_data", "all_data_no_mde")


def eval_iterations(iterations: int) -> list[int]:
    """The evaluated iterations: 0, the middle one and the last."""
    return sorted({0, (iterations - 1) // 2, iterations - 1})


def study_jobs(root: Path, iterations: int, tiers=TIERS) -> list[tuple]:
    """(run_dir, OnlineConfig dict, eval episodes, eval plan limit, eval iterations, tier) of
    every run, in the pre-registered order."""
    from focus_drake.runs.online.config import OnlineConfig
    from focus_drake.runs.online.config import V2_ONLINE_PHASE

    # the online phase the study ran (before issue 25 changed the defaults)
    rope = OnlineConfig(scenario=ROPE_SCENARIO, pretrained="source_rope", iterations=iterations,
                        episodes_per_iteration=10, **V2_ONLINE_PHASE)
    water = OnlineConfig(scenario=WATER_SCENARIO, pretrained="source_watering", iterations=iterations,
                         episodes_per_iteration=27, phi="5j+3", **V2_ONLINE_PHASE)
    plan = {
        "primary": [(m, rope, {}) for m in METHODS],
        "phi_global": [("focus", rope, {"phi_counter": "global"})],
        "phi_const": [("focus", rope, {"phi": f"0.5j+{PHI_CONST_C}"})],
        "closed_loop": [(m, rope, {"execution": "closed_loop", "closed_loop_every": 5}) for m in METHODS],
        "water": [(m, water, {}) for m in METHODS],
        "dmax_gamma": [(m, rope, {"d_max": GAMMA_ROPE}) for m in METHODS],
    }
    its = eval_iterations(iterations)
    jobs = []
    for tier in TIERS:
        if tier not in tiers:
            continue
        for seed in TIER_SEEDS.get(tier, SEEDS):
            for method, base, overrides in plan[tier]:
                cfg = replace(base, method=method, seed=seed, **overrides).validate()
                jobs.append((str(root / tier / f"{method}_seed{seed}"), asdict(cfg), EVAL_EPISODES,
                             EVAL_PLAN_LIMIT_S, its, tier))
    return jobs


# ------------------------------------------------------------------------------------------
# v3: the confirmatory study of issue 26 (docs/online.md, "Pre-registered: the confirmatory
# online study (issue 26)")
# ------------------------------------------------------------------------------------------
V3_SEEDS = (200, 201, 202, 203, 204)  # used by no earlier run or pilot
V3_ITERATIONS = 20
V3_EVAL_ITERATIONS = (0, 6, 13, 19)
V3_EVAL_EPISODES = 24  # per seed and evaluated iteration: 4 per rope task (6 tasks), 6 per water task (4)
V3_ROPE_SCENARIO = "target_rope_bay2"
V3_TIERS = ("primary", "water", "closed_loop", "dmax_gamma")
V3_PRIMARY = ("primary", "water")
V3_TIER_METHODS = {"dmax_gamma": ("focus", "all_data")}
V3_TIER_DOMAIN = {"primary": "rope", "water": "water", "closed_loop": "rope", "dmax_gamma": "rope"}
# Every online-phase setting of the study, pinned: OnlineConfig's defaults when the study was
# pre-registered (issue 25's faithful online phase), so that a later change of a default does
# not change the study. The tiers override only what docs/online.md says they do.
V3_ONLINE_PHASE = {
    "attempts_per_episode": 4, "episode_time_limit_s": 1800.0, "max_actions_per_plan": 30,
    "empty_plan": "recovery", "planner_time_limit_s": 300.0, "planner_max_extensions": 1600,
    "planner_not_progressing": "first_extensions", "planner_not_progressing_extensions": 128,
    "planner_closest_node": "tree", "planner_num_candidates": 64, "planner_random_target_candidates": None,
    "planner_extensions_per_round": 16, "planner_smoothing_parallel": 8, "planner_random_accepts": True,
    "planner_smoothing_tries": 25, "planner_max_steps": 1, "d_max": None,
    "dynamics_epochs": 2, "dynamics_epochs_per_iteration": 0.0, "dynamics_repeat": 100,
    "dynamics_training": "trajectory", "dynamics_trajectory_window": 100, "dynamics_batch_size": 32,
    "dynamics_lr": 0.001, "phi_counter": "fine_tune", "gamma": None, "execution": "open_loop",
    "closed_loop_every": 5, "closed_loop_deviation": None, "mde_epochs_initial": 10, "mde_epochs": 10,
    "mde_epochs_per_iteration": 0.0, "mde_lr": 0.0005, "mde_labels": "open_loop", "mde_label_policy": "in_sample",
    "mde_label_folds": 2, "mde_crop_size": 32, "mde_crop_resolution": 0.025, "mde_output": "softplus",
    "replan_error": 0.25, "async_finetune": False, "torch_threads": 1,
    # added after the pre-registration with its default (issue 31); the frozen checkout the
    # study runs from predates the field and computes in fp32
    "inference_precision": "fp32",
}


def v3_digest_path(digests: Path, tier: str, method: str, seed: int) -> Path:
    """Where a v3 run's digest lives under ``digests`` (a checkout's docs/results)."""
    return Path(digests) / f"online_{V3_TIER_DOMAIN[tier]}_v3" / "runs" / tier / f"{method}_seed{seed}.json.gz"


def study_jobs_v3(root: Path, tiers=V3_TIERS) -> list[dict]:
    """Every run of the v3 study, in the pre-registered order (tier by tier, seed-major within a
    tier): a dict with the run folder, its OnlineConfig dict, the evaluation settings and the tier."""
    from focus_drake.runs.online.config import OnlineConfig

    rope = OnlineConfig(scenario=V3_ROPE_SCENARIO, pretrained="source_rope", iterations=V3_ITERATIONS,
                        episodes_per_iteration=10, phi="0.5j", **V3_ONLINE_PHASE)
    water = OnlineConfig(scenario=WATER_SCENARIO, pretrained="source_watering", iterations=V3_ITERATIONS,
                         episodes_per_iteration=27, phi="5j+3", **V3_ONLINE_PHASE)
    plan = {
        "primary": (rope, {}),
        "water": (water, {}),
        "closed_loop": (rope, {"execution": "closed_loop", "closed_loop_every": 5}),
        # d_max = gamma: the rope checkpoint's calibrated gamma, checked by check_gamma()
        "dmax_gamma": (rope, {"d_max": GAMMA_ROPE}),
    }
    jobs = []
    for tier in V3_TIERS:
        if tier not in tiers:
            continue
        base, overrides = plan[tier]
        for seed in V3_SEEDS:
            for method in V3_TIER_METHODS.get(tier, METHODS):
                cfg = replace(base, method=method, seed=seed, **overrides).validate()
                jobs.append({"run_dir": str(root / tier / f"{method}_seed{seed}"), "config": asdict(cfg),
                             "eval_episodes": V3_EVAL_EPISODES,
                             # evaluation plans with the training planner (its 300 s is a safety cap)
                             "eval_plan_limit_s": cfg.planner_time_limit_s,
                             "eval_iterations": list(V3_EVAL_ITERATIONS), "tier": tier, "method": method,
                             "seed": seed})
    return jobs


def heldout_errors(run_dir: Path, config: dict, heldout: Path) -> dict:
    """One-step error of the pre-trained model (iteration -1) and of every iteration's
    fine-tuned dynamics on a held-out target set, split by the domain's contact flag."""
    import torch

    from focus_drake.data import load_transitions
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.learning.trainer import one_step_errors
    from focus_drake.paths import resolve_model_path

    torch.set_num_threads(1)
    data = load_transitions(heldout)
    contact = np.asarray(data.contact, dtype=bool)
    models = [(-1, resolve_model_path(config["pretrained"]))]
    models += [(int(p.stem.split("_")[1]), p) for p in sorted((run_dir / "models").glob("dynamics_*.pt"))]
    rows = []
    for it, path in models:
        e, _ = one_step_errors(load_dynamics(path), data)
        row = {"iteration": it, "all_mean": float(e.mean()), "all_median": float(np.median(e))}
        for name, sel in (("free", ~contact), ("contact", contact)):
            row[f"{name}_mean"] = float(e[sel].mean()) if sel.any() else None
            row[f"{name}_median"] = float(np.median(e[sel])) if sel.any() else None
            row[f"{name}_transitions"] = int(sel.sum())
        rows.append(row)
    manifest = json.loads((Path(heldout) / "manifest.json").read_text())
    return {"folder": Path(heldout).name, "scenario": manifest.get("scenario"), "seed": manifest.get("seed"),
            "transitions": int(len(e)), "rows": rows}


def _read_all(folder: Path, pattern: str) -> list:
    from focus_drake.checks.fields import load_json

    return [load_json(p.read_text()) for p in sorted(folder.glob(pattern))] if folder.is_dir() else []


def digest_run(run_dir, tier: str, heldout=None, seconds=None) -> dict:
    """Everything the v3 report reads from one finished run, in one dict: its config.json, every
    iteration, episode and evaluation record (the trajectories, plans and models are left out),
    the held-out errors (with ``heldout``), the run folder check and the code it ran."""
    import subprocess

    from focus_drake.runs.online.run_folder import read_config
    from focus_drake.runs.online.run_folder import check_run_folder, load_pretrained

    run_dir = Path(run_dir)
    cfg = read_config(run_dir)
    # raises (naming the file) if the folder does not pass
    check_run_folder(run_dir, cfg, load_pretrained(cfg))
    here = Path(__file__).resolve().parent
    commit = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True).stdout.strip()
    out = {"format": 1, "study": "v3", "tier": tier, "run": run_dir.name,
           "config_json": json.loads((run_dir / "config.json").read_text()),
           "check_run_folder": "passed", "commit": commit, "dirty": bool(dirty), "seconds": seconds,
           "iterations": _read_all(run_dir / "iterations", "iteration_*.json"),
           "episodes": _read_all(run_dir / "episodes", "episode_*.json"),
           "evaluation": _read_all(run_dir / "evaluation", "eval_*.json"),
           "heldout": heldout_errors(run_dir, asdict(cfg), Path(heldout)) if heldout else None}
    return out


def write_digest(path: Path, digest: dict) -> None:
    import gzip

    from focus_drake.data import atomic_write_bytes

    path.parent.mkdir(parents=True, exist_ok=True)
    raw = json.dumps(digest, sort_keys=True, default=float).encode()
    atomic_write_bytes(path, gzip.compress(raw, compresslevel=9, mtime=0))


def read_digest(path: Path) -> dict:
    import gzip

    return json.loads(gzip.decompress(Path(path).read_bytes()))


def _job_v3(job):
    from focus_drake.runs.sweep import run_one

    t0 = time.time()
    try:
        run_one(job["run_dir"], job["config"], job["eval_episodes"], job["eval_plan_limit_s"],
                job["eval_iterations"])
        seconds = time.time() - t0
        digest = digest_run(job["run_dir"], job["tier"], job["heldout"], seconds=round(seconds, 1))
        write_digest(Path(job["digest"]), digest)
    except Exception as exc:  # one line for the study's log; the run folder resumes later
        first = (str(exc).strip().splitlines() or [""])[0]
        return job["run_dir"], time.time() - t0, f"{type(exc).__name__}: {first}"
    return job["run_dir"], seconds, None


def run_v3(args) -> int:
    import multiprocessing as mp

    from tqdm import tqdm

    from focus_drake.interrupts import children_ignore_ctrl_c

    check_gamma()
    root, digests = Path(args.root), v3_digests(args)
    try:
        tiers = v3_tiers(args.tiers, "run")
    except InputError as exc:
        print(exc, file=sys.stderr)
        return 2
    heldout = {"rope": args.heldout_rope, "water": args.heldout_water}
    for tier in tiers:
        folder = heldout[V3_TIER_DOMAIN[tier]]
        flag = f"--heldout-{V3_TIER_DOMAIN[tier]}"
        if not folder or not (Path(folder) / "manifest.json").is_file():
            print(f"online_study: {flag}: tier {tier} needs the pre-registered held-out set (a dataset folder "
                  f"with manifest.json; docs/online.md says how to collect it), got {folder!r}", file=sys.stderr)
            return 2
    jobs = study_jobs_v3(root, tiers)
    for j in jobs:
        j["digest"] = str(v3_digest_path(digests, j["tier"], j["method"], j["seed"]))
        j["heldout"] = heldout[V3_TIER_DOMAIN[j["tier"]]]
    todo = [j for j in jobs if not Path(j["digest"]).exists()]
    root.mkdir(parents=True, exist_ok=True)
    log = root / "study_log.jsonl"
    print(f"online_study v3: {len(jobs)} runs, {len(jobs) - len(todo)} digested, {len(todo)} to do "
          f"(tiers {tiers}, {args.parallel} at a time; digests in {digests})", flush=True)
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="online study v3", unit="run")
    ctx = mp.get_context("spawn")
    failed = []
    try:
        for tier in tiers:  # a tier starts when the previous one has finished
            tier_todo = [j for j in todo if j["tier"] == tier]
            if not tier_todo:
                continue
            with children_ignore_ctrl_c():
                pool = ctx.Pool(max(1, min(args.parallel, len(tier_todo))), initializer=_init_worker,
                                initargs=(os.getpid(),), maxtasksperchild=1)
            with pool:
                for result in pool.imap(_job_v3, tier_todo, chunksize=1):
                    line = log_v3_result(log, *result)
                    if line:
                        failed.append(line)
                        tqdm.write(line, file=sys.stderr)
                        continue
                    bar.update(1)
                    bar.set_postfix(last=f"{Path(result[0]).parent.name}/{Path(result[0]).name} "
                                         f"{result[1] / 60:.1f} min")
            if failed:  # the tier has not finished: the next one does not start
                break
    finally:
        bar.close()
    if failed:
        print(f"online_study: {len(failed)} run(s) failed (study_log.jsonl in {root}); the other runs "
              f"of the tier went on; fix, then run again (finished runs are skipped, the failed ones "
              f"resume from their folders)", file=sys.stderr)
        return 1
    return 0


def log_v3_result(log: Path, run_dir: str, seconds: float, error: str | None) -> str | None:
    """Append one run's outcome to the study's log; the one line to print if it failed."""
    entry = {"run": run_dir, "seconds": round(seconds, 1), "finished": time.time()}
    if error:
        entry = {"run": run_dir, "seconds": round(seconds, 1), "failed": error, "at": time.time()}
    with open(log, "a") as f:
        f.write(json.dumps(entry) + "\n")
    return f"online_study: run {run_dir} failed after {seconds / 60:.1f} min: {error}" if error else None


# ---------------------------------------------------------------------------------------
# ``status``: where a v3 study stands, blind (counts and recorded seconds, never an outcome)
_PACE_FIELDS = ("iteration", "seconds", "episode_seconds")  # all that status keeps of a record


def _pace_record(record, source) -> dict:
    """Only the fields status reads (iteration, seconds) of one record, dropped right after
    loading: its outcomes are never kept. A record without its iteration is a RunError naming
    ``source``."""
    from focus_drake.runs.online.config import RunError

    if not isinstance(record, dict) or not isinstance(record.get("iteration"), int) or \
            isinstance(record.get("iteration"), bool):
        raise RunError(f"{source}: a record without an integer 'iteration' (not what focus-drake wrote); "
                       "restore it, or remove the run")
    return {k: record[k] for k in _PACE_FIELDS if k in record}


def _recorded_costs(iterations: list, episodes: list, evaluation: list) -> tuple[dict, dict]:
    """The seconds one run recorded per online iteration (its episodes' ``episode_seconds``
    plus the iteration's fine-tune ``seconds``) and per evaluated iteration (its evaluation
    episodes' seconds). Only finished iterations and complete evaluation points count, and
    only where every record holds its seconds (older or hand-made ones may not)."""
    def seconds(r, key):
        value = r.get(key)
        return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None

    per_it, per_eval, eval_n = defaultdict(float), defaultdict(float), defaultdict(int)
    unknown_it, unknown_eval = set(), set()
    for e in episodes:
        s = seconds(e, "episode_seconds")
        if s is None:
            unknown_it.add(e["iteration"])
        per_it[e["iteration"]] += s or 0.0
    for e in evaluation:
        s = seconds(e, "episode_seconds")
        if s is None:
            unknown_eval.add(e["iteration"])
        per_eval[e["iteration"]] += s or 0.0
        eval_n[e["iteration"]] += 1
    its = {r["iteration"]: seconds(r, "seconds") + per_it[r["iteration"]] for r in iterations
           if seconds(r, "seconds") is not None and r["iteration"] not in unknown_it}
    evals = {k: s for k, s in per_eval.items() if eval_n[k] >= V3_EVAL_EPISODES and k not in unknown_eval}
    return its, evals


def _run_progress(job: dict, digest: Path, folder: bool = True) -> dict:
    """One v3 run's state: ``done`` (its digest exists), ``finished`` (its folder holds every
    iteration and evaluation episode, but no digest is written), ``started`` (a folder with
    config.json) or ``to start``; its record counts and recorded costs. A record or digest
    that cannot be read is a RunError naming it. ``folder`` False: the run's folder is not
    read (a run without a digest is ``to start``)."""
    import zlib

    from focus_drake.runs.online.config import RunError
    from focus_drake.runs.online.records import read_episode, read_iteration

    run_dir = Path(job["run_dir"])
    provenance = None
    if digest.exists():
        try:
            d = read_digest(digest)
            lists = [d[k] for k in ("iterations", "episodes", "evaluation")]
        except (OSError, EOFError, zlib.error, ValueError, KeyError, TypeError) as exc:  # gzip, JSON, fields
            raise RunError(f"{digest}: not a readable v3 digest ({type(exc).__name__}: {exc}); restore it "
                           f"from git, or remove it and run again to re-digest the run") from None
        records = [[_pace_record(r, digest) for r in rs] for rs in lists]
        state = "done"
        provenance = {k: d.get(k) for k in ("commit", "dirty", "check_run_folder")}
    elif folder and (run_dir / "config.json").is_file():
        records = [[_pace_record(read(p), p) for p in sorted((run_dir / folder).glob(pattern))]
                   for read, folder, pattern in ((read_iteration, "iterations", "iteration_*.json"),
                                                 (read_episode, "episodes", "episode_*.json"),
                                                 (read_episode, "evaluation", "eval_*.json"))]
        whole = len(V3_EVAL_ITERATIONS) * V3_EVAL_EPISODES
        state = "finished" if len(records[0]) >= V3_ITERATIONS and len(records[2]) >= whole else "started"
    else:
        records, state = ([], [], []), "to start"
    its, evals = _recorded_costs(*records)
    return {"state": state, "iterations": len(records[0]), "episodes": len(records[1]),
            "evaluation": len(records[2]), "its": its, "evals": evals, "provenance": provenance}


def digest_problems(job: dict, p: dict) -> list[str]:
    """What is wrong with a done run's digest, from its provenance and counts only: not from a
    clean checkout, no passed run-folder check, or fewer iterations, episodes or evaluation
    episodes than the study's sizes."""
    prov, out = p["provenance"] or {}, []
    if prov.get("check_run_folder") != "passed":
        out.append(f"check_run_folder {prov.get('check_run_folder')!r}")
    if prov.get("dirty") is not False:
        out.append("not from a clean checkout" if prov.get("dirty") else "no record of a clean checkout")
    sizes = (("iterations", V3_ITERATIONS), ("episodes", V3_ITERATIONS * job["config"]["episodes_per_iteration"]),
             ("evaluation", len(V3_EVAL_ITERATIONS) * V3_EVAL_EPISODES))
    out += [f"{p[key]} of {n} {key.replace('evaluation', 'evaluation episodes')}" for key, n in sizes if p[key] != n]
    return out


def _pace(progress: list[tuple[dict, dict]], tier: str, method: str, kind: str, index: int) -> tuple:
    """(mean recorded seconds, tier they came from) of ``kind`` (``its``/``evals``) ``index``
    for a run of ``tier`` and ``method``: over the tier's runs with that method, else the
    tier's runs, else the same two over the other tiers of its domain (the same scenario, in
    the study's order); (None, None) when nothing is recorded."""
    domain = V3_TIER_DOMAIN[tier]
    for source in [tier] + [t for t in V3_TIERS if t != tier and V3_TIER_DOMAIN[t] == domain]:
        for same_method in (True, False):
            values = [p[kind][index] for job, p in progress if job["tier"] == source and index in p[kind]
                      and (job["method"] == method or not same_method)]
            if values:
                return float(np.mean(values)), source
    return None, None


def _where(job: dict, p: dict) -> str:
    """Where a started run is: its iteration (numbered 0-19, as the docs do) and episodes, or
    its evaluation."""
    per = job["config"]["episodes_per_iteration"]
    if p["iterations"] >= V3_ITERATIONS:
        return f"evaluating: {p['evaluation']} of {len(V3_EVAL_ITERATIONS) * V3_EVAL_EPISODES} episodes"
    now = p["episodes"] - p["iterations"] * per
    at = f"in iteration {p['iterations']} (0-{V3_ITERATIONS - 1})"
    return f"{at}, {now} of {per} episodes" if now < per else f"{at}, its {per} episodes done: fine-tuning"


def study_status_v3(root: Path, digests: Path, tiers, parallel: int) -> list[str]:
    """The lines of ``status``: per tier, the runs done, started and to start; whether the
    done runs' digests are whole (:func:`digest_problems`); each started run's iteration and
    evaluation counts; and the work left at the recorded pace. Of the
    records it keeps the seconds and counts only: no success, error or other outcome."""
    jobs = study_jobs_v3(Path(root))  # every tier: a tier's pace may come from another
    folders = root is not NO_ROOT
    progress = [(j, _run_progress(j, v3_digest_path(digests, j["tier"], j["method"], j["seed"]), folders))
                for j in jobs]
    where = (f"in {root} (digests in {digests})" if folders else
             f"from the digests in {digests} alone (no --root: runs in progress count as to start)")
    lines = [f"online study v3 {where}: {sum(p['state'] == 'done' for _, p in progress)} of {len(jobs)} runs done"]
    work, wall, unknown = 0.0, 0.0, []
    for tier in [t for t in V3_TIERS if t in tiers]:
        rows = [(j, p) for j, p in progress if j["tier"] == tier]
        count = {s: sum(p["state"] == s for _, p in rows) for s in ("done", "finished", "started", "to start")}
        left, longest, borrowed, missing = 0.0, 0.0, set(), False
        for j, p in rows:
            if p["state"] in ("done", "finished"):
                continue
            need = [("its", i) for i in range(p["iterations"], V3_ITERATIONS)]
            need += [("evals", k) for k in V3_EVAL_ITERATIONS if k not in p["evals"]]
            run_left = 0.0
            for kind, index in need:
                s, source = _pace(progress, tier, j["method"], kind, index)
                if s is None:
                    missing = True
                    continue
                run_left += s
                if source != tier:
                    borrowed.add(source)
            left += run_left
            longest = max(longest, run_left)
        note = ""
        if count["done"] + count["finished"] < len(rows):
            if missing:
                unknown.append(tier)
                note = "; work left: not enough recorded yet to say"
            else:
                note = f"; work left about {left / 3600:.1f} h of one worker" + (
                    f" (at the {', '.join(sorted(borrowed))} tier's pace where this tier has no record; a variant need not keep it)"
                    if borrowed else "")
                work += left
                wall += max(left / parallel, longest)  # the next tier starts when this one has finished
        finished = f", {count['finished']} finished without a digest" if count["finished"] else ""
        lines.append(f"  {tier} ({V3_TIER_DOMAIN[tier]}): {count['done']}/{len(rows)} done{finished}, "
                     f"{count['started']} started, {count['to start']} to start{note}")
        done = [(j, p) for j, p in rows if p["state"] == "done"]
        if done:
            commits = sorted({(p["provenance"] or {}).get("commit") or "no commit" for _, p in done})
            bad = [(j, digest_problems(j, p)) for j, p in done]
            bad = [(j, b) for j, b in bad if b]
            lines.append(f"    digests: {len(done) - len(bad)} of {len(done)} whole (run-folder check passed, clean "
                         f"checkout, every iteration, episode and evaluation episode); at "
                         f"{', '.join(c[:7] for c in commits)}")
            lines += [f"    {j['method']}_seed{j['seed']}: digest: {'; '.join(b)}" for j, b in bad]
        for j, p in rows:
            if p["state"] == "started":
                lines.append(f"    {j['method']}_seed{j['seed']}: {_where(j, p)}")
            elif p["state"] == "finished":
                lines.append(f"    {j['method']}_seed{j['seed']}: finished, no digest in --digests")
    undigested = sum(p["state"] == "finished" for j, p in progress if j["tier"] in tiers)
    if undigested:
        lines.append(f"{undigested} run(s) finished without a digest in {digests}: being digested now, or their "
                     f"digest failed ({Path(root) / 'study_log.jsonl'} says), or --digests is not the folder "
                     "the study writes to")
    if work:
        lines.append(f"work left: about {work / 3600:.1f} h of one worker, {wall / 3600:.1f} h of wall time with "
                     f"{parallel} workers (tiers one after the other)"
                     + (f", plus the {', '.join(unknown)} tier(s)" if unknown else "")
                     + "; recorded seconds at the load they ran under, a started iteration counted as left in full")
    return lines


def v3_tiers(spec: str | None, verb: str) -> list[str]:
    """The v3 tiers a ``--tiers`` value names (None: all, in order); an InputError line naming
    the flag for an unknown or empty name."""
    tiers = [t.strip() for t in spec.split(",") if t.strip()] if spec else list(V3_TIERS)
    if not tiers:
        raise InputError(f"online_study {verb}: --tiers: no tier named in {spec!r}; v3 tiers: {list(V3_TIERS)}")
    unknown = sorted(set(tiers) - set(V3_TIERS))
    if unknown:
        raise InputError(f"online_study {verb}: --tiers: unknown {unknown}; v3 tiers: {list(V3_TIERS)}")
    return tiers


def v3_digests(args) -> Path:
    """The digests folder of a v3 command: ``--digests``, default ROOT/digests."""
    return Path(args.digests or Path(args.root) / "digests")


NO_ROOT = Path("<no --root>")  # status from the digests alone: no run folder is read


def status_v3(args) -> int:
    try:
        tiers = v3_tiers(args.tiers, "status")
    except InputError as exc:
        print(exc, file=sys.stderr)
        return 2
    if args.root is None and args.digests is None:
        print("online_study status: give --root (the study folder given to run), --digests (the committed "
              "digests, e.g. docs/results: the runs done only), or both", file=sys.stderr)
        return 2
    root = NO_ROOT if args.root is None else Path(args.root)
    digests = v3_digests(args)
    for ok, line in ((args.parallel >= 1, "--parallel must be >= 1"),
                     (root is NO_ROOT or root.is_dir(), f"--root: no study folder {root}"),
                     (root is NO_ROOT or (root.is_dir() and ((root / "study_log.jsonl").is_file()
                                                             or any((root / t).is_dir() for t in V3_TIERS))),
                      f"--root: {root} holds no v3 study (no tier folder {'/'.join(V3_TIERS)}, no study_log.jsonl): "
                      "give the --root the study runs with"),
                     (digests.is_dir(), f"--digests: no folder {digests} (give the --digests the study runs with)")):
        if not ok:
            print(f"online_study status: {line}", file=sys.stderr)
            return 2
    try:
        lines = study_status_v3(root, digests, tiers, args.parallel)
    except UserError as exc:  # a record or digest that cannot be read (RunError)
        print(f"online_study status: {exc}", file=sys.stderr)
        return 2
    print("\n".join(lines))
    return 0


def _init_worker(parent_pid: int) -> None:
    from focus_drake.locks import exit_with_parent
    from focus_drake.threads import use_thread_policy

    exit_with_parent(parent_pid)  # kill -9 of the study kills its runs too (they resume later)
    use_thread_policy(1)


def _job(job):
    from focus_drake.runs.sweep import run_one

    t0 = time.time()
    run_one(*job[:5])
    return job[0], time.time() - t0


def check_gamma() -> None:
    """The study's c was computed from the shipped checkpoint's gamma: refuse a different one."""
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.learning.thresholds import model_gamma
    from focus_drake.paths import resolve_model_path

    model = load_dynamics(resolve_model_path("source_rope"))
    gamma = float(model_gamma(model, model.domain))
    if abs(gamma - GAMMA_ROPE) > 5e-5:
        raise SystemExit(f"online_study: the shipped source_rope's gamma is {gamma:.4f}, the study was "
                         f"pre-registered with {GAMMA_ROPE} (phi constant c = ln 9 / gamma)")


def run(args) -> int:
    import multiprocessing as mp

    from tqdm import tqdm

    from focus_drake.runs.sweep import finished_rows

    check_gamma()
    root = Path(args.root)
    tiers = (args.tiers.split(",") if args.tiers
             else [t for t in TIERS if t != "water" and t not in EXPLORATORY])
    unknown = sorted(set(tiers) - set(TIERS))
    if unknown:
        print(f"online_study: --tiers: unknown {unknown}; known: {list(TIERS)}", file=sys.stderr)
        return 2
    jobs = study_jobs(root, args.iterations, tiers)
    todo = [j for j in jobs if finished_rows(j[0], j[1], j[2], j[4]) is None]
    log = root / "study_log.jsonl"
    root.mkdir(parents=True, exist_ok=True)
    print(f"online_study: {len(jobs)} runs, {len(jobs) - len(todo)} finished, {len(todo)} to do "
          f"(iterations {args.iterations}, evaluated {eval_iterations(args.iterations)})", flush=True)
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="online study", unit="run")
    from focus_drake.interrupts import children_ignore_ctrl_c

    ctx = mp.get_context("spawn")
    try:
        with children_ignore_ctrl_c():  # the runs' start-up (and each replacement's) ignores Ctrl-C too
            pool = ctx.Pool(max(1, min(args.parallel, len(todo) or 1)), initializer=_init_worker,
                            initargs=(os.getpid(),), maxtasksperchild=1)
        with pool:
            for run_dir, seconds in pool.imap(_job, todo, chunksize=1):
                with open(log, "a") as f:  # append-only log of finished runs (timings)
                    f.write(json.dumps({"run": run_dir, "seconds": round(seconds, 1), "finished": time.time()}) + "\n")
                bar.update(1)
                bar.set_postfix(last=f"{Path(run_dir).parent.name}/{Path(run_dir).name} {seconds / 60:.1f} min")
    finally:
        bar.close()  # before an interruption's line, not after it at exit
    return 0


# ------------------------------------------------------------------------------------------
# report
# ------------------------------------------------------------------------------------------
def read_eval(run_dir: Path) -> dict:
    """{(iteration, eval episode): row} of one run."""
    out = {}
    for p in sorted((run_dir / "evaluation").glob("eval_*.json")):
        r = json.loads(p.read_text())
        out[int(r["iteration"]), int(r["eval_episode"])] = r
    return out


def compare(a: dict, b: dict, iterations) -> dict:
    """Paired comparison of two arms ({seed: {(it, e): row}}) on success over the (seed, it, e)
    keys both have, at ``iterations``."""
    keys = sorted(k for s in a if s in b for k in ((s,) + ie for ie in a[s] if ie in b[s] and ie[0] in iterations))
    sa = [bool(a[k[0]][k[1:]]["success"]) for k in keys]
    sb = [bool(b[k[0]][k[1:]]["success"]) for k in keys]
    diff = defaultdict(list)
    for k, x, y in zip(keys, sa, sb):
        diff[k[0]].append(float(x) - float(y))
    d, lo, hi = two_level_bootstrap_ci(diff)
    a_only, b_only = discordant_pairs(sa, sb)
    return {"pairs": len(keys), "a": float(np.mean(sa)) if keys else float("nan"),
            "b": float(np.mean(sb)) if keys else float("nan"), "difference": d, "diff_low": lo, "diff_high": hi,
            "a_only": a_only, "b_only": b_only,
            "p_mcnemar": mcnemar_exact(sa, sb) if keys else float("nan"),
            "seeds": sorted({k[0] for k in keys})}


def arm_table(arms: dict, its) -> list[dict]:
    """Per arm and evaluated iteration: every metric of :func:`focus_drake.runs.stats.episode_metrics`
    (mean over the episodes of the finished seeds, 95 % two-level bootstrap CI: seeds, then
    episodes)."""
    rows = []
    for name, arm in arms.items():
        for it in its:
            per = {m: defaultdict(list) for m in EPISODE_METRICS}
            n, plan_total, actions_total = 0, 0.0, 0
            for s, ev in arm.items():
                for (i, e), r in ev.items():
                    if i != it:
                        continue
                    n += 1
                    for key, value in episode_metrics(r).items():
                        per[key][s].append(value)
                    plan_total += float(r.get("planning_seconds", 0.0))
                    actions_total += int(r.get("transitions", 0))
            if not n:
                continue
            # Planning cost per executed action (the closed-loop tier's cost): a ratio of sums.
            row = {"arm": name, "iteration": it, "episodes": n, "seeds": len(arm),
                   "planning_seconds_per_action": plan_total / actions_total if actions_total else float("nan")}
            for key, vals in per.items():
                m, lo, hi = two_level_bootstrap_ci(vals, samples=2000)
                row[key], row[key + "_low"], row[key + "_high"] = m, lo, hi
            rows.append(row)
    return rows


def tier_figure_arms(arms: dict, tier: str, base: str) -> tuple[dict, list[int]]:
    """The arms of one tier's figure: the tier's own arms, and the base tier's arms restricted to
    the seeds the tier has finished, so that a partial tier is drawn beside the same seeds (a tier
    on seeds of its own, like the exploratory ``dmax_gamma``, is drawn alone)."""
    own = {a: v for a, v in arms.items() if a.startswith(tier + "/")}
    seeds = sorted({s for v in own.values() for s in v})
    out = dict(own)
    for a, v in arms.items():
        if a.startswith(base + "/"):
            same = {s: ev for s, ev in v.items() if s in seeds}
            if same:
                out[a] = same
    return out, seeds


TIER_LINESTYLES = {"primary": "-", "water": "-", "closed_loop": "--", "phi_global": ":", "phi_const": "-.",
                   "dmax_gamma": (0, (6, 2, 1, 2, 1, 2))}
COMPARE_NAMES = {"focus": "FOCUS", "all_data": "AllData", "all_data_no_mde": "AllDataNoMDE"}
# What a figure's legend adds to the method's name for an arm of a variant tier (none for a primary tier).
TIER_NAMES = {"closed_loop": "closed loop", "dmax_gamma": "d_max = gamma", "phi_global": "phi on the global step",
              "phi_const": "phi = 0.5 j + 43"}


def arm_label(arm: str) -> str:
    """An arm ("tier/method") as the figures' legends name it: the paper's method name, and the
    variant for a variant tier's arm ("FOCUS", "AllData, closed loop")."""
    tier, method = arm.split("/", 1)
    name = COMPARE_NAMES.get(method, method)
    return f"{name}, {TIER_NAMES[tier]}" if tier in TIER_NAMES else name


def plot(rows: list[dict], path: Path, title: str, x: str = "iteration", error_unit: str = "m") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (("success", "success rate"), ("reach", "plans reaching the goal"),
              ("given", "success | a plan reaches the goal"), ("model_error", f"model error along actions ({error_unit})"))
    fig, axes = plt.subplots(1, 4, figsize=(17, 3.9))
    for ax, (key, label) in zip(axes, panels):
        for arm in sorted({r["arm"] for r in rows}):
            rs = sorted((r for r in rows if r["arm"] == arm), key=lambda r: r[x])
            xs = np.array([r[x] for r in rs], float)
            n = max(r["seeds"] for r in rs)
            tier, method = arm.split("/", 1)
            # Colour = method (as in every other report), line style = tier: a method's arms in
            # different tiers read as one family.
            (line,) = ax.plot(xs, [r[key] for r in rs], marker="o", ms=3, color=METHOD_COLORS.get(method),
                              linestyle=TIER_LINESTYLES.get(tier, "-"),
                              label=f"{arm_label(arm)} ({n} seed{'s' * (n != 1)})")
            ax.fill_between(xs, [r[key + "_low"] for r in rs], [r[key + "_high"] for r in rs],
                            color=line.get_color(), alpha=0.12, linewidth=0)
        ax.set_title(label, fontsize=9)
        ax.set_ylabel(label, fontsize=8)
        if x == "iteration":  # the evaluated iterations, not matplotlib's round numbers
            ax.set_xticks(sorted({int(r["iteration"]) for r in rows}))
        ax.set_xlabel("online iteration (evaluated)" if x == "iteration" else "target transitions used")
        ax.grid(alpha=0.3)
    # One legend for the four panels, below them (inside a panel it hid the curves).
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 4), fontsize=8, frameon=False)
    fig.suptitle(title + " (95 % two-level bootstrap CI)", fontsize=10)
    fig.tight_layout(rect=(0, 0.06 * ((len(labels) + 3) // 4), 1, 1))
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def online_data_table(root: Path, domain: str, finished=None) -> list[dict]:
    """Per arm and iteration (means over the runs that finished it): online success, contact
    share of the new transitions, fraction below gamma and MDE label mean after the fine-tune."""
    acc = defaultdict(lambda: defaultdict(list))
    for cfg_path in sorted(root.glob("*/*_seed*/config.json")):
        run_dir = cfg_path.parent
        tier = run_dir.parent.name
        if tier not in TIERS or (domain == "rope") == (tier == "water"):
            continue
        config = json.loads(cfg_path.read_text())["config"]
        method = config["method"]
        if finished is not None and (f"{tier}/{method}", int(config["seed"])) not in finished:
            continue
        episodes = defaultdict(list)
        for p in sorted((run_dir / "episodes").glob("episode_*.json")):
            r = json.loads(p.read_text())
            episodes[int(r["iteration"])].append(r)
        for p in sorted((run_dir / "iterations").glob("iteration_*.json")):
            rec = json.loads(p.read_text())
            it = int(rec["iteration"])
            rows = episodes.get(it, [])
            n = sum(int(r["transitions"]) for r in rows)
            key = (f"{tier}/{method}", it)
            acc[key]["online_success"].append(np.mean([bool(r["success"]) for r in rows]) if rows else np.nan)
            acc[key]["contact_share"].append(sum(int(r["contact_transitions"]) for r in rows) / n if n else np.nan)
            acc[key]["below_gamma"].append(float(rec.get("fraction_below_gamma", np.nan)))
            acc[key]["mde_label_mean"].append(float(rec.get("mde", {}).get("label_mean", np.nan)))
    out = []
    for (arm, it), vals in sorted(acc.items()):
        row = {"arm": arm, "iteration": it, "seeds": len(vals["online_success"])}
        for k, v in vals.items():
            v = np.asarray(v, float)
            row[k] = float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
        out.append(row)
    return out


def paired_test_rows(tests: list[dict]) -> list[str]:
    """The paired tests' table rows (both studies' reports)."""
    rows = []
    for t in tests:
        mark = " **(primary)**" if t["primary"] else ""
        rows.append(f"| {t['comparison']}{mark} | {t['iteration']} | {t['pairs']} | {fmt(t['a'])} | {fmt(t['b'])} | "
                    f"{fmt(t['difference'])} [{fmt(t['diff_low'])}, {fmt(t['diff_high'])}] | {t['a_only']} / {t['b_only']} | "
                    f"{fmt_p(t['p_mcnemar'])} | {fmt_p(t['p_holm']) if 'p_holm' in t else ''} |")
    return rows


def tree_table_rows(arms: dict, its) -> list[str]:
    """Per arm and evaluated iteration, over every plan of its evaluation episodes: the tree
    size's median and 90th percentile and how the plans stopped (both studies' reports)."""
    rows = []
    for arm, arm_runs in arms.items():
        for it in its:
            recs = [q for ev in arm_runs.values() for (i, _), r in ev.items() if i == it for q in r.get("plan_records", [])]
            if not recs:
                continue
            sizes = np.array([q["tree_size"] for q in recs], float)
            share = {k: np.mean([q["stop_reason"] == k for q in recs]) for k in
                     ("not_progressing", "time_limit", "max_extensions", "goal_reached")}
            rows.append(f"| {arm} | {it} | {len(recs)} | {np.median(sizes):.0f} / {np.percentile(sizes, 90):.0f} | "
                        f"{share['not_progressing']:.2f} | {share['time_limit']:.2f} | {share['max_extensions']:.2f} | "
                        f"{share['goal_reached']:.2f} |")
    return rows


def report(args) -> int:
    from focus_drake.data import atomic_write_bytes

    root, out = Path(args.root), Path(args.out)
    arms: dict[str, dict] = {}
    configs = {}
    in_progress = []
    for cfg_path in sorted(root.glob("*/*_seed*/config.json")):
        run_dir = cfg_path.parent
        tier = run_dir.parent.name
        if tier not in TIERS or (args.domain == "rope") == (tier == "water"):
            continue
        cfg = json.loads(cfg_path.read_text())
        method, seed = cfg["config"]["method"], int(cfg["config"]["seed"])
        ev = read_eval(run_dir)
        wanted = len(eval_iterations(int(cfg["config"]["iterations"]))) * EVAL_EPISODES
        if len(ev) < wanted:  # only finished runs count (every evaluation episode on disk)
            in_progress.append(f"{tier}/{run_dir.name} ({len(ev)}/{wanted} evaluation episodes)")
            continue
        arms.setdefault(f"{tier}/{method}", {})[seed] = ev
        configs[f"{tier}/{method}"] = cfg
    if not arms:
        print(f"online_study report: no evaluated runs under {root}", file=sys.stderr)
        return 2
    iterations = max(int(c["config"]["iterations"]) for c in configs.values())
    its = eval_iterations(iterations)
    last = its[-1]
    base = "water" if args.domain == "water" else "primary"
    comparisons = [
        # (label, arm a, arm b, primary?)
        ("FOCUS vs AllData", f"{base}/focus", f"{base}/all_data", True),
        ("FOCUS vs AllDataNoMDE", f"{base}/focus", f"{base}/all_data_no_mde", True),
        ("AllData vs AllDataNoMDE", f"{base}/all_data", f"{base}/all_data_no_mde", False),
    ]
    if args.domain == "rope":
        comparisons += [
            ("phi global vs FOCUS (per fine-tune)", "phi_global/focus", "primary/focus", False),
            ("phi global vs AllData", "phi_global/focus", "primary/all_data", False),
            (f"phi 0.5j+{PHI_CONST_C} vs FOCUS (0.5j)", "phi_const/focus", "primary/focus", False),
            (f"phi 0.5j+{PHI_CONST_C} vs AllData", "phi_const/focus", "primary/all_data", False),
            ("closed loop: FOCUS vs AllData", "closed_loop/focus", "closed_loop/all_data", False),
            ("closed loop: FOCUS vs AllDataNoMDE", "closed_loop/focus", "closed_loop/all_data_no_mde", False),
            ("FOCUS closed vs open loop", "closed_loop/focus", "primary/focus", False),
            ("AllData closed vs open loop", "closed_loop/all_data", "primary/all_data", False),
            ("AllDataNoMDE closed vs open loop", "closed_loop/all_data_no_mde", "primary/all_data_no_mde", False),
            ("EXPLORATORY d_max = gamma: FOCUS vs AllData", "dmax_gamma/focus", "dmax_gamma/all_data", False),
            ("EXPLORATORY d_max = gamma: FOCUS vs AllDataNoMDE", "dmax_gamma/focus", "dmax_gamma/all_data_no_mde", False),
        ]
    tests = []
    for label, a, b, primary in comparisons:
        if a not in arms or b not in arms:
            continue
        for it in its + ["pooled"]:
            sel = its if it == "pooled" else [it]
            c = compare(arms[a], arms[b], sel)
            if c["pairs"]:
                tests.append({"comparison": label, "a": a, "b": b, "iteration": it,
                              "primary": primary and it == last, **c})
    prim = [t for t in tests if t["primary"]]
    for t, adj in zip(prim, holm([t["p_mcnemar"] for t in prim])):
        t["p_holm"] = adj
    table = arm_table(arms, its)
    out.mkdir(parents=True, exist_ok=True)
    title = f"online study, {args.domain} ({ROPE_SCENARIO if args.domain == 'rope' else WATER_SCENARIO})"
    # The rope's distance is metres; the watering domain's a weighted L1 over position, angle and volumes.
    unit = "m" if args.domain == "rope" else "weighted L1"
    plot(table, out / "fig4_evaluation.png", title, error_unit=unit)
    plot(table, out / "fig4_vs_data.png", title + ", against data used", x="data_used", error_unit=unit)
    for tier in sorted({a.split("/")[0] for a in arms} - {base}):
        sub_arms, seeds = tier_figure_arms(arms, tier, base)
        plot(arm_table(sub_arms, its), out / f"fig4_{tier}.png",
             f"{title}: {tier} against {base}, seeds {seeds}", error_unit=unit)

    data_rows = online_data_table(root, args.domain, finished={(a, seed) for a, v in arms.items() for seed in v})
    complete = {a: sorted(v) for a, v in arms.items()}
    lines = [f"# {title}: pre-registered tests", "",
             f"Generated by `python experiments/online_study.py report --study v2 --root {root} --out {out}"
             + (f" --heldout {args.heldout}" if args.heldout else "") + (" --domain water" if args.domain == "water" else "") + "`.",
             f"Iterations {iterations}; evaluated after {its}; {EVAL_EPISODES} evaluation episodes per seed.",
             "Finished runs (seeds) per arm: " + "; ".join(f"{a} {s}" for a, s in complete.items()) + ".",
             "Not counted (unfinished): " + (", ".join(in_progress) if in_progress else "none") + ".", "",
             "## Evaluation success and Fig. 4 metrics (mean, 95 % two-level bootstrap CI)", "",
             f"| arm | iteration | episodes | data used | success | plans reaching goal | success given plan | model error ({unit}) | planning s / episode | planning s / action |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in table:
        lines.append(f"| {r['arm']} | {r['iteration']} | {r['episodes']} | {r['data_used']:.0f} | "
                     f"{fmt(r['success'])} [{fmt(r['success_low'])}, {fmt(r['success_high'])}] | "
                     f"{fmt(r['reach'])} [{fmt(r['reach_low'])}, {fmt(r['reach_high'])}] | "
                     f"{fmt(r['given'])} [{fmt(r['given_low'])}, {fmt(r['given_high'])}] | "
                     f"{fmt(r['model_error'], 3)} [{fmt(r['model_error_low'], 3)}, {fmt(r['model_error_high'], 3)}] | "
                     f"{fmt(r['planning_seconds'], 1)} | {fmt(r['planning_seconds_per_action'], 2)} |")
    lines += ["", "## Paired tests (exact two-sided McNemar over (seed, evaluation episode))", "",
              "| comparison | iteration | pairs | success a | success b | a - b [95 % CI] | a only / b only | p | Holm p |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    lines += paired_test_rows(tests)
    lines += ["", "## The online data (training episodes; descriptive, not a pre-registered test)", "",
              "Per arm and iteration, means over seeds: the online episodes' success, the share of the "
              "iteration's new transitions in contact, and after that iteration's fine-tune the share of "
              "all data so far below gamma and the MDE's mean label (the fine-tuned model's error).", "",
              "| arm | iteration | seeds | online success | contact share | below gamma after fine-tune | MDE label mean (m) |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in data_rows:
        lines.append(f"| {r['arm']} | {r['iteration']} | {r['seeds']} | {fmt(r['online_success'])} | "
                     f"{fmt(r['contact_share'])} | {fmt(r['below_gamma'])} | {fmt(r['mde_label_mean'], 3)} |")
    lines += ["", "## The evaluation planners' trees (descriptive)", "",
              "Per arm and evaluated iteration, over every plan of the finished runs' evaluation episodes: "
              "the median and 90th percentile of the tree size, and how the plans stopped.", "",
              "| arm | iteration | plans | tree size median / p90 | not progressing | time limit | extension limit | goal reached (in the model) |",
              "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    lines += tree_table_rows(arms, its)
    base_arms = [f"{base}/{m}" for m in METHODS]
    complete_tier = all(sorted(arms.get(a, {})) == list(SEEDS) for a in base_arms)
    holds = complete_tier and len(prim) == 2 and all(t["a"] > t["b"] and t["p_holm"] < 0.05 for t in prim)
    seeds_done = sorted(set.intersection(*(set(arms.get(a, {})) for a in base_arms)))
    lines += ["", f"**Pre-registered decision** (FOCUS above both baselines at iteration {last}, Holm p < 0.05, "
              f"on the complete tier of seeds {list(SEEDS)}): "
              + (("the paper's claim **holds**." if holds else "the paper's claim **does not hold** here.")
                 if complete_tier else
                 f"**not decided**: the {base} tier is incomplete (all three methods finished for seeds "
                 f"{seeds_done}); the tables above are interim and descriptive.")]
    text = "\n".join(lines) + "\n"
    atomic_write_bytes(out / "study.md", text.encode())
    atomic_write_bytes(out / "study.json", json.dumps({"iterations": iterations, "evaluated": its, "arms": complete,
                                                       "not_counted": in_progress,
                                                       "table": table, "tests": tests, "tier_complete": complete_tier,
                                                       "decision_holds": holds if complete_tier else None,
                                                       "online_data": data_rows},
                                                      indent=1, default=float).encode())
    print(text)
    return 0


# ------------------------------------------------------------------------------------------
# v3 report (from the digests)
# ------------------------------------------------------------------------------------------
def load_digests(digests: Path, domain: str) -> dict:
    """{(tier, method, seed): digest} of every v3 run of ``domain`` under ``digests``."""
    out = {}
    for path in sorted((Path(digests) / f"online_{domain}_v3" / "runs").glob("*/*_seed*.json.gz")):
        d = read_digest(path)
        cfg = d["config_json"]["config"]
        out[d["tier"], cfg["method"], int(cfg["seed"])] = d
    return out


def v3_arms(runs: dict) -> tuple[dict, list[str]]:
    """The evaluation rows as {arm: {seed: {(iteration, episode): row}}}; a run counts only with
    every pre-registered evaluation episode (the rest are listed as not counted)."""
    arms, missing = {}, []
    wanted = len(V3_EVAL_ITERATIONS) * V3_EVAL_EPISODES
    for (tier, method, seed), d in sorted(runs.items()):
        ev = {(int(r["iteration"]), int(r["eval_episode"])): r for r in d["evaluation"]
              if int(r["iteration"]) in V3_EVAL_ITERATIONS and int(r["eval_episode"]) < V3_EVAL_EPISODES}
        if len(ev) < wanted:
            missing.append(f"{tier}/{method}_seed{seed} ({len(ev)}/{wanted} evaluation episodes)")
            continue
        arms.setdefault(f"{tier}/{method}", {})[seed] = ev
    return arms, missing


def v3_comparisons(domain: str) -> list[tuple]:
    """(label, arm a, arm b, family): the family's comparisons after the last iteration are
    Holm-corrected together ("primary" is the decision's)."""
    if domain == "water":
        return [("FOCUS vs AllData", "water/focus", "water/all_data", "primary"),
                ("FOCUS vs AllDataNoMDE", "water/focus", "water/all_data_no_mde", "primary"),
                ("AllData vs AllDataNoMDE", "water/all_data", "water/all_data_no_mde", None)]
    return [("FOCUS vs AllData", "primary/focus", "primary/all_data", "primary"),
            ("FOCUS vs AllDataNoMDE", "primary/focus", "primary/all_data_no_mde", "primary"),
            ("AllData vs AllDataNoMDE", "primary/all_data", "primary/all_data_no_mde", None),
            ("closed loop: FOCUS vs AllData", "closed_loop/focus", "closed_loop/all_data", "closed_loop"),
            ("closed loop: FOCUS vs AllDataNoMDE", "closed_loop/focus", "closed_loop/all_data_no_mde", "closed_loop"),
            ("FOCUS closed vs open loop", "closed_loop/focus", "primary/focus", None),
            ("AllData closed vs open loop", "closed_loop/all_data", "primary/all_data", None),
            ("AllDataNoMDE closed vs open loop", "closed_loop/all_data_no_mde", "primary/all_data_no_mde", None),
            ("d_max = gamma: FOCUS vs AllData", "dmax_gamma/focus", "dmax_gamma/all_data", None),
            ("FOCUS d_max = gamma vs gamma / 2", "dmax_gamma/focus", "primary/focus", None),
            ("AllData d_max = gamma vs gamma / 2", "dmax_gamma/all_data", "primary/all_data", None)]


def v3_tests(arms: dict, domain: str) -> list[dict]:
    last = V3_EVAL_ITERATIONS[-1]
    tests = []
    for label, a, b, family in v3_comparisons(domain):
        if a not in arms or b not in arms:
            continue
        for it in list(V3_EVAL_ITERATIONS) + ["pooled"]:
            c = compare(arms[a], arms[b], list(V3_EVAL_ITERATIONS) if it == "pooled" else [it])
            if c["pairs"]:
                tests.append({"comparison": label, "a": a, "b": b, "iteration": it,
                              "family": family if it == last else None, "primary": family == "primary" and it == last, **c})
    for family in {t["family"] for t in tests if t["family"]}:
        group = [t for t in tests if t["family"] == family]
        for t, adj in zip(group, holm([t["p_mcnemar"] for t in group])):
            t["p_holm"] = adj
    return tests


def v3_decision(arms: dict, tests: list[dict], domain: str) -> tuple[bool, bool | None]:
    """(tier complete, claim holds): the pre-registered rule. The claim holds iff, on the complete
    primary tier of the domain, FOCUS's success after the last iteration is above both baselines'
    with Holm-adjusted exact McNemar p < 0.05; None while the tier is incomplete."""
    base = "water" if domain == "water" else "primary"
    complete = all(sorted(arms.get(f"{base}/{m}", {})) == list(V3_SEEDS) for m in METHODS)
    if not complete:
        return False, None
    prim = [t for t in tests if t["primary"]]
    return True, len(prim) == 2 and all(t["a"] > t["b"] and t["p_holm"] < 0.05 for t in prim)


def _mean_ci(values: list) -> tuple:
    from focus_drake.runs.stats import bootstrap_ci

    v = [x for x in values if x is not None and np.isfinite(x)]
    return bootstrap_ci(v, samples=2000) if v else (float("nan"),) * 3


def fix_counts(record: dict) -> tuple[int, int]:
    """(examples left out, steps skipped) by an iteration record's dynamics fine-tune because a
    rollout diverged: the study's two fixes (7230c11, 953bc5a); (0, 0) in records written
    before them."""
    budget = record.get("dynamics_budget") or {}
    return int(budget.get("nonfinite_examples_dropped", 0)), int(budget.get("nonfinite_steps_skipped", 0))


def v3_run_tables(runs: dict, complete: set) -> dict:
    """Per arm and iteration, over the complete runs (mean and 95 % CI over seeds): the online
    episodes, the fine-tune, the MDE's held-out calibration, the held-out one-step error, and
    the phases' seconds."""
    acc = defaultdict(lambda: defaultdict(list))
    held = defaultdict(lambda: defaultdict(list))
    for (tier, method, seed), d in runs.items():
        arm = f"{tier}/{method}"
        if (arm, seed) not in complete:
            continue
        eps = defaultdict(list)
        for r in d["episodes"]:
            eps[int(r["iteration"])].append(r)
        for rec in d["iterations"]:
            it = int(rec["iteration"])
            rows = eps.get(it, [])
            n = sum(int(r["transitions"]) for r in rows)
            a = acc[arm, it]
            a["online_success"].append(float(np.mean([bool(r["success"]) for r in rows])) if rows else None)
            a["contact_share"].append(sum(int(r["contact_transitions"]) for r in rows) / n if n else None)
            a["below_gamma"].append(rec.get("fraction_below_gamma"))
            a["transitions"].append(rec.get("transitions"))
            a["finetune_seconds"].append(rec.get("seconds"))
            # the study's fixes (7230c11, 953bc5a): examples left out and steps without an update
            # because a rollout diverged (absent in records written before them: none then)
            dropped, skipped = fix_counts(rec)
            a["nonfinite_dropped"].append(dropped)
            a["nonfinite_skipped"].append(skipped)
            a["planning_seconds"].append(sum(float(r.get("planning_seconds", 0.0)) for r in rows))
            a["simulation_seconds"].append(sum(float(r.get("sim_seconds", 0.0)) for r in rows))
            mde = rec.get("mde") or {}
            a["labels_below_d_max"].append(mde.get("labels_below_d_max"))
            cal = (rec.get("mde_calibration") or {}).get("held_out") or {}
            for part in ("free_space", "contact"):
                c = cal.get(part) or {}
                a[f"mde_{part}_label"].append(c.get("mean_label"))
                a[f"mde_{part}_predicted"].append(c.get("mean_predicted"))
                a[f"mde_{part}_ratio"].append(c.get("ratio_of_means"))
            a["mde_accepted_above_d_max"].append(cal.get("accepted_above_d_max"))
        for row in (d.get("heldout") or {}).get("rows", []):
            for k in ("free_mean", "contact_mean"):
                held[arm, int(row["iteration"])][k].append(row.get(k))
    out = {"iterations": [], "heldout": []}
    for (arm, it), vals in sorted(acc.items()):
        row = {"arm": arm, "iteration": it, "seeds": len(vals["online_success"])}
        for k, v in vals.items():
            row[k], row[k + "_low"], row[k + "_high"] = _mean_ci(v)
        out["iterations"].append(row)
    for (arm, it), vals in sorted(held.items()):
        row = {"arm": arm, "iteration": it, "seeds": len(vals["free_mean"])}
        for k, v in vals.items():
            row[k], row[k + "_low"], row[k + "_high"] = _mean_ci(v)
        out["heldout"].append(row)
    return out


def v3_seed_rows(runs: dict, arms: dict) -> list[dict]:
    """Per complete run (``arms``' seeds; descriptive): evaluation success after each evaluated
    iteration (the rows the tests count), the examples the fine-tunes left out and the steps they
    skipped (the study's fix, summed over iterations), and the last model's held-out error."""
    rows = []
    last = V3_EVAL_ITERATIONS[-1]
    for (tier, method, seed), d in sorted(runs.items()):
        arm = f"{tier}/{method}"
        if seed not in arms.get(arm, {}):
            continue
        success = defaultdict(list)
        for (it, _), r in arms[arm][seed].items():
            success[it].append(bool(r["success"]))
        counts = [fix_counts(rec) for rec in d["iterations"]]
        held = next((row for row in (d.get("heldout") or {}).get("rows", []) if int(row["iteration"]) == last), {})
        rows.append({"arm": arm, "seed": seed,
                     "success": {it: float(np.mean(success[it])) for it in V3_EVAL_ITERATIONS},
                     "nonfinite_dropped": sum(c[0] for c in counts),
                     "nonfinite_skipped": sum(c[1] for c in counts),
                     "first_iteration_left_out_or_skipped": next((int(rec["iteration"]) for rec, c in zip(d["iterations"], counts)
                                                                  if any(c)), None),
                     "heldout_free_last": held.get("free_mean"), "heldout_contact_last": held.get("contact_mean")})
    return rows


def plot_v3_seeds(seed_rows: list[dict], base: str, path: Path, title: str) -> None:
    """One panel per method of the base tier: each seed's evaluation success against the evaluated
    iteration (descriptive: where a mean hides seeds that differ)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(METHODS), figsize=(4.3 * len(METHODS), 3.4), sharey=True)
    for ax, method in zip(np.atleast_1d(axes), METHODS):
        ends = defaultdict(list)  # seeds ending at the same success share one label
        its = list(V3_EVAL_ITERATIONS)
        for r in (r for r in seed_rows if r["arm"] == f"{base}/{method}"):
            ax.plot(its, [r["success"][it] for it in its], marker="o", ms=3, color=METHOD_COLORS.get(method), alpha=0.8)
            ends[round(r["success"][its[-1]], 4)].append(str(r["seed"]))
        for y, seeds in ends.items():
            ax.annotate(", ".join(seeds), (its[-1], y), xytext=(4, 0), textcoords="offset points", fontsize=7, va="center")
        ax.set_title(COMPARE_NAMES.get(method, method), fontsize=9)
        ax.set_xticks(its)
        ax.set_xlim(its[0] - 1, its[-1] + 5)
        ax.set_xlabel("online iteration (labels: seeds)")
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("evaluation success (24 episodes)")
    fig.suptitle(title + ": evaluation success per seed", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def plot_v3_series(rows: list[dict], keys, path: Path, title: str) -> None:
    """One panel per (key, label): the mean over seeds against iteration, with its CI band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(keys), figsize=(4.3 * len(keys), 3.6))
    for ax, (key, label) in zip(np.atleast_1d(axes), keys):
        for arm in sorted({r["arm"] for r in rows}):
            rs = sorted((r for r in rows if r["arm"] == arm and np.isfinite(r.get(key, np.nan))), key=lambda r: r["iteration"])
            if not rs:
                continue
            tier, method = arm.split("/", 1)
            xs = [r["iteration"] for r in rs]
            (line,) = ax.plot(xs, [r[key] for r in rs], marker="o", ms=3, color=METHOD_COLORS.get(method),
                              linestyle=TIER_LINESTYLES.get(tier, "-"), label=arm_label(arm))
            ax.fill_between(xs, [r[key + "_low"] for r in rs], [r[key + "_high"] for r in rs],
                            color=line.get_color(), alpha=0.12, linewidth=0)
        ax.set_title(label, fontsize=9)
        ax.set_ylabel(label, fontsize=8)
        ax.set_xlabel("online iteration (-1: pre-trained)" if any(r["iteration"] < 0 for r in rows) else "online iteration")
        ax.grid(alpha=0.3)
    handles, labels = np.atleast_1d(axes)[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(max(len(labels), 1), 4), fontsize=8, frameon=False)
    fig.suptitle(title + " (mean over seeds, 95 % bootstrap CI)", fontsize=10)
    fig.tight_layout(rect=(0, 0.06 * ((len(labels) + 3) // 4), 1, 1))
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def _ci(r: dict, key: str, digits: int = 2) -> str:
    return f"{fmt(r[key], digits)} [{fmt(r[key + '_low'], digits)}, {fmt(r[key + '_high'], digits)}]"


def report_v3(args) -> int:
    from focus_drake.data import atomic_write_bytes

    domain, out = args.domain, Path(args.out)
    if out.exists() and not out.is_dir():
        print(f"online_study report: --out: {out} is a file; give a folder (the report writes study.md, "
              "study.json and its figures there)", file=sys.stderr)
        return 2
    runs = load_digests(Path(args.digests), domain)
    if not runs:
        print(f"online_study report: --digests: no v3 digests of the {domain} domain under "
              f"{Path(args.digests) / f'online_{domain}_v3' / 'runs'}", file=sys.stderr)
        return 2
    arms, missing = v3_arms(runs)
    complete = {(a, s) for a, v in arms.items() for s in v}
    its = list(V3_EVAL_ITERATIONS)
    last = its[-1]
    base = "water" if domain == "water" else "primary"
    table = arm_table(arms, its)
    tests = v3_tests(arms, domain)
    series = v3_run_tables(runs, complete)
    out.mkdir(parents=True, exist_ok=True)
    scenario = WATER_SCENARIO if domain == "water" else V3_ROPE_SCENARIO
    title = f"online study v3, {domain} ({scenario})"
    unit = "m" if domain == "rope" else "weighted L1"
    if table:  # no complete run yet: the per-iteration tables only
        plot(table, out / "fig4_evaluation.png", title, error_unit=unit)
        plot(table, out / "fig4_vs_data.png", title + ", against data used", x="data_used", error_unit=unit)
    for tier in sorted({a.split("/")[0] for a in arms} - {base}):
        sub_arms, seeds = tier_figure_arms(arms, tier, base)
        plot(arm_table(sub_arms, its), out / f"fig4_{tier}.png", f"{title}: {tier} against {base}, seeds {seeds}",
             error_unit=unit)
    if series["heldout"]:
        plot_v3_series(series["heldout"], (("free_mean", f"held-out free-space one-step error ({unit})"),
                                           ("contact_mean", f"held-out contact one-step error ({unit})")),
                       out / "heldout_error.png", title)
    plot_v3_series(series["iterations"], (("mde_free_space_ratio", "MDE held-out predicted / label, free space"),
                                          ("mde_contact_ratio", "MDE held-out predicted / label, contact"),
                                          ("below_gamma", "data below gamma after the fine-tune"),
                                          ("contact_share", "online transitions in contact")),
                   out / "mde_and_data.png", title)

    seeds_of = {a: sorted(v) for a, v in arms.items()}
    base_arms = [f"{base}/{m}" for m in METHODS]
    tier_complete, holds = v3_decision(arms, tests, domain)
    lines = [f"# {title}: pre-registered tests", "",
             f"Generated by `python experiments/online_study.py report --study v3 --digests {args.digests} "
             f"--domain {domain} --out {out}` from the runs' digests.",
             f"Iterations {V3_ITERATIONS}; evaluated after {its}; {V3_EVAL_EPISODES} evaluation episodes per seed.",
             "Complete runs (seeds) per arm: " + ("; ".join(f"{a} {s}" for a, s in seeds_of.items()) or "none") + ".",
             "Not counted (incomplete): " + (", ".join(missing) if missing else "none") + ".", "",
             "## Evaluation success and Fig. 4 metrics (mean, 95 % two-level bootstrap CI)", "",
             f"| arm | iteration | episodes | data used | success | plans reaching goal | success given plan | "
             f"model error ({unit}) | planning s / episode |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in table:
        lines.append(f"| {r['arm']} | {r['iteration']} | {r['episodes']} | {r['data_used']:.0f} | {_ci(r, 'success')} | "
                     f"{_ci(r, 'reach')} | {_ci(r, 'given')} | {_ci(r, 'model_error', 3)} | {fmt(r['planning_seconds'], 1)} |")
    lines += ["", "## Paired tests (exact two-sided McNemar over (seed, evaluation episode))", "",
              "Holm: over the primary pair (the decision), and over the closed-loop variant's pair, after "
              f"iteration {last}.", "",
              "| comparison | iteration | pairs | success a | success b | a - b [95 % CI] | a only / b only | p | Holm p |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    lines += paired_test_rows(tests)
    lines += ["", "## The online data, the fine-tune and the MDE (per iteration; descriptive)", "",
              "Means over the complete runs' seeds: the online episodes' success, the share of the iteration's "
              "new transitions in contact, the share of all data so far below gamma after the fine-tune, the "
              "MDE's held-out calibration (the previous iteration's MDE on this iteration's episodes: mean "
              "predicted / mean label, free space and contact; the share of its accepted edges whose label is "
              "above d_max), the examples the fine-tune left out of a step because their rollout diverged and the "
              "steps it made no update for a non-finite gradient (per seed; the study's two fixes, 7230c11 and 953bc5a, "
              "docs/online.md), and the "
              "seconds of the iteration's fine-tune, planning and simulation.", "",
              "| arm | iteration | seeds | transitions | online success | contact share | below gamma | MDE labels < d_max | "
              "MDE free pred / label | MDE contact pred / label | accepted above d_max | diverged examples / "
              "skipped steps | fine-tune s | planning s | simulation s |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in series["iterations"]:
        lines.append(f"| {r['arm']} | {r['iteration']} | {r['seeds']} | {fmt(r['transitions'], 0)} | {fmt(r['online_success'])} | "
                     f"{fmt(r['contact_share'])} | {fmt(r['below_gamma'])} | {fmt(r['labels_below_d_max'])} | "
                     f"{fmt(r['mde_free_space_predicted'], 3)} / {fmt(r['mde_free_space_label'], 3)} | "
                     f"{fmt(r['mde_contact_predicted'], 3)} / {fmt(r['mde_contact_label'], 3)} | "
                     f"{fmt(r['mde_accepted_above_d_max'])} | {fmt(r['nonfinite_dropped'], 1)} / "
                     f"{fmt(r['nonfinite_skipped'], 1)} | {fmt(r['finetune_seconds'], 1)} | "
                     f"{fmt(r['planning_seconds'], 1)} | {fmt(r['simulation_seconds'], 1)} |")
    if series["heldout"]:
        lines += ["", f"## Held-out one-step error ({unit}; iteration -1 = the pre-trained model)", "",
                  "| arm | iteration | seeds | free space [95 % CI] | contact [95 % CI] |", "| --- | --- | --- | --- | --- |"]
        for r in series["heldout"]:
            lines.append(f"| {r['arm']} | {r['iteration']} | {r['seeds']} | {_ci(r, 'free_mean', 3)} | {_ci(r, 'contact_mean', 3)} |")
    seed_rows = v3_seed_rows(runs, arms)
    if seed_rows:
        plot_v3_seeds(seed_rows, base, out / "per_seed_success.png", title)
    lines += ["", "## Per seed (descriptive)", "",
              f"Evaluation success after each evaluated iteration; the examples the fine-tunes left out of a step and "
              f"the steps they skipped because a rollout diverged (summed over the run's iterations; in brackets the "
              f"first fine-tune with either); the held-out one-step error ({unit}) of the model after iteration {last}.", "",
              "| arm | seed | " + " | ".join(f"success after {it}" for it in its)
              + " | diverged examples / skipped steps (first fine-tune with either) | held-out free / contact |",
              "| --- | --- | " + " | ".join("---" for _ in its) + " | --- | --- |"]
    for r in seed_rows:
        since = "" if r["first_iteration_left_out_or_skipped"] is None else f" (from {r['first_iteration_left_out_or_skipped']})"
        lines.append(f"| {r['arm']} | {r['seed']} | " + " | ".join(fmt(r["success"][it]) for it in its)
                     + f" | {r['nonfinite_dropped']} / {r['nonfinite_skipped']}{since} | "
                     f"{fmt(r['heldout_free_last'], 3)} / {fmt(r['heldout_contact_last'], 3)} |")
    lines += ["", "## The evaluation planners' trees (descriptive)", "",
              "| arm | iteration | plans | tree size median / p90 | not progressing | time limit | extension limit | goal reached (in the model) |",
              "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    lines += tree_table_rows(arms, its)
    never = None
    if domain == "rope" and f"{base}/all_data" in arms:
        ev = [r for v in arms[f"{base}/all_data"].values() for (i, _), r in v.items() if i == last]
        never = float(np.mean([int(r.get("plans_reaching_goal", 0)) > 0 for r in ev]))
        lines += ["", f"**\"AllData never finds paths\"** (pre-registered reading: at most 5 % of AllData's evaluation "
                      f"episodes after iteration {last} have a plan reaching the goal in the model): {never:.3f} of "
                      f"{len(ev)} episodes" + ("" if tier_complete else " (interim)") + "."]
    seeds_done = sorted(set.intersection(*(set(arms.get(a, {})) for a in base_arms)))
    lines += ["", f"**Pre-registered decision** (FOCUS above both baselines after iteration {last}, Holm p < 0.05, "
              f"on the complete {base} tier of seeds {list(V3_SEEDS)}): "
              + (("the paper's claim **holds**." if holds else
                  "the paper's claim is **not confirmed** here (the rule did not pass).")
                 if tier_complete else
                 f"**not decided**: the {base} tier is incomplete (all three methods complete for seeds "
                 f"{seeds_done}); the tables above are interim and descriptive.")]
    text = "\n".join(lines) + "\n"
    atomic_write_bytes(out / "study.md", text.encode())
    atomic_write_bytes(out / "study.json", json.dumps(
        {"study": "v3", "domain": domain, "evaluated": its, "arms": seeds_of, "not_counted": missing, "table": table,
         "tests": tests, "series": series, "per_seed": seed_rows, "all_data_episodes_with_a_path_at_last": never,
         "tier_complete": tier_complete, "decision_holds": holds},
        indent=1, default=float).encode())
    print(text)
    print(f"online_study report: wrote study.md, study.json and the figures to {out} (files of the same names "
          "are replaced)", file=sys.stderr)
    return 0


COMPARE_METRICS = (("success", "success"), ("reach", "plans reaching the goal"),
                   ("given", "success given such a plan"), ("model_error", "model error along executed actions"),
                   ("data_used", "online transitions used"))
COMPARE_DATA = (("contact_share", "online transitions in contact"), ("below_gamma", "data below gamma after the fine-tune"))


def _study_row(rows: list[dict], arm: str, it) -> dict:
    return next((r for r in rows if r["arm"] == arm and r["iteration"] == it), {})


def compare_studies(v2: dict, v3: dict, domain: str) -> list[str]:
    """The v2 and v3 studies side by side (issue 26 item 4), from their study.json: per method
    after each study's last iteration the Fig. 4 metrics (mean, 95 % CI), the primary tests, and
    the online data's contact share and share below gamma. Reads only the two files."""
    base = "water" if domain == "water" else "primary"
    last2, last3 = v2["evaluated"][-1], v3["evaluated"][-1]
    data = {id(d): d.get("series", {}).get("iterations") or d.get("online_data", []) for d in (v2, v3)}
    head = f"| figure | method | v2 (after iteration {last2}) | v3 (after iteration {last3}) |"
    lines = [head, "| --- | --- | --- | --- |"]

    def cell(row, key, digits):
        if not row or key not in row:
            return "n/a"
        text = fmt(row[key], digits)
        if key + "_low" in row:
            text += f" [{fmt(row[key + '_low'], digits)}, {fmt(row[key + '_high'], digits)}]"
        return text

    for key, label in COMPARE_METRICS:
        digits = 0 if key == "data_used" else 3 if key == "model_error" else 2
        for m in METHODS:
            arm = f"{base}/{m}"
            lines.append(f"| {label} | {COMPARE_NAMES[m]} | {cell(_study_row(v2['table'], arm, last2), key, digits)} | "
                         f"{cell(_study_row(v3['table'], arm, last3), key, digits)} |")
    for key, label in COMPARE_DATA:
        for m in METHODS:
            arm = f"{base}/{m}"
            lines.append(f"| {label} (iteration's mean over seeds) | {COMPARE_NAMES[m]} | "
                         f"{cell(_study_row(data[id(v2)], arm, last2), key, 2)} | "
                         f"{cell(_study_row(data[id(v3)], arm, last3), key, 2)} |")
    for label in ("FOCUS vs AllData", "FOCUS vs AllDataNoMDE"):
        t2 = next((t for t in v2["tests"] if t["comparison"] == label and t["primary"]), None)
        t3 = next((t for t in v3["tests"] if t["comparison"] == label and t["primary"]), None)

        def test_cell(t):
            if t is None:
                return "n/a"
            return (f"{fmt(t['difference'])} [{fmt(t['diff_low'])}, {fmt(t['diff_high'])}], "
                    f"{t['a_only']} / {t['b_only']}, Holm p {fmt_p(t.get('p_holm', t['p_mcnemar']))}")

        other = label.split(" vs ")[1]
        lines.append(f"| {label}: success difference [95 % CI], pairs won by FOCUS only / {other} only, p | | "
                     f"{test_cell(t2)} | {test_cell(t3)} |")

    def decision(d):
        if not d.get("tier_complete"):
            return "not decided (tier incomplete)"
        return "holds" if d.get("decision_holds") else "not confirmed (the rule did not pass)"

    lines.append(f"| pre-registered decision | | {decision(v2)} | {decision(v3)} |")
    return lines


def compare_command(args) -> int:
    from focus_drake.data import atomic_write_bytes
    from focus_drake.errors import one_line

    base = "water" if args.domain == "water" else "primary"
    studies = {}
    for flag, path in (("--v2", args.v2), ("--v3", args.v3)):
        problem = None
        if not Path(path).is_file():
            problem = "does not exist" if not Path(path).exists() else "is not a file"
        else:
            try:
                d = json.loads(Path(path).read_text())
            except (OSError, ValueError) as exc:
                d, problem = None, f"is not JSON ({one_line(exc)})"
            if problem is None and not isinstance(d, dict):
                problem = "is not a study.json of the report (not a JSON object)"
            elif problem is None:
                for key in ("table", "tests", "evaluated"):
                    if not isinstance(d.get(key), list) or (key == "evaluated" and not d[key]):
                        problem = f"is not a study.json of the report (no list '{key}')"
                        break
                else:
                    if (d.get("study") == "v3") != (flag == "--v3"):  # only the v3 report records its study
                        problem = ("is a v3 report's study.json ('study': 'v3'); are --v2 and --v3 swapped?"
                                   if flag == "--v2" else
                                   "is not a v3 report's study.json (no 'study': 'v3'); are --v2 and --v3 swapped?")
                    elif not any(r.get("arm", "").startswith(base + "/") for r in d["table"] if isinstance(r, dict)):
                        problem = (f"has no {args.domain} arms ('{base}/...'); is it the other domain's? "
                                   f"(--domain {args.domain})")
            studies[flag] = d
        if problem:
            print(f"online_study compare: {flag}: {path} {problem}", file=sys.stderr)
            return 2
    out = Path(args.out)
    if out.exists():
        print(f"online_study compare: --out: {out} exists; give a new file (nothing is overwritten)", file=sys.stderr)
        return 2
    lines = [f"# The v2 and v3 online studies side by side ({args.domain})", "",
             f"Generated by `python experiments/online_study.py compare --v2 {args.v2} --v3 {args.v3} "
             f"--domain {args.domain} --out {out}` from the two reports' study.json.", ""]
    lines += compare_studies(studies["--v2"], studies["--v3"], args.domain)
    atomic_write_bytes(out, ("\n".join(lines) + "\n").encode())
    print("\n".join(lines))
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="verb", required=True)
    r = sub.add_parser("run", help="run (or resume) the study's runs in the pre-registered order")
    r.add_argument("--study", choices=("v2", "v3"), required=True,
                   help="v2: issue 13's study (the online phase before issue 25); v3: issue 26's confirmatory study")
    r.add_argument("--root", required=True, help="study folder (one sub-folder per tier)")
    r.add_argument("--iterations", type=int, default=None,
                   help="v2 only: online iterations per run (pre-registered rule); v3's are fixed (20)")
    r.add_argument("--tiers", default=None, help=f"comma-separated subset of the study's tiers (v2: {','.join(TIERS)}, "
                                                  "default the pre-registered rope tiers, water and the exploratory "
                                                  f"dmax_gamma only when named; v3: {','.join(V3_TIERS)}, default all, in order)")
    r.add_argument("--parallel", type=int, default=2, help="runs at a time (one process each, one thread)")
    r.add_argument("--heldout-rope", default=None, help="v3: the rope's pre-registered held-out target set")
    r.add_argument("--heldout-water", default=None, help="v3: the watering domain's pre-registered held-out target set")
    r.add_argument("--digests", default=None, help="v3: where the runs' digests are written and looked up "
                                                   "(a checkout's docs/results; default ROOT/digests)")
    q = sub.add_parser("report", help="tables, tests and figures from the run folders (v2) or digests (v3)")
    q.add_argument("--study", choices=("v2", "v3"), required=True)
    q.add_argument("--root", default=None, help="v2: the study folder")
    q.add_argument("--digests", default=None, help="v3: the folder holding online_<domain>_v3/runs (docs/results)")
    q.add_argument("--out", required=True)
    q.add_argument("--domain", choices=("rope", "water"), default="rope")
    q.add_argument("--heldout", default=None, help="v2: (recorded in the command line; run experiments/online_report.py "
                                                   "--heldout per tier for the held-out error tables)")
    c = sub.add_parser("compare", help="the v2 and v3 studies side by side, from their reports' study.json")
    c.add_argument("--v2", required=True, help="the v2 report's study.json (docs/results/online_<domain>_v2)")
    c.add_argument("--v3", required=True, help="the v3 report's study.json (docs/results/online_<domain>_v3)")
    c.add_argument("--domain", choices=("rope", "water"), default="rope")
    c.add_argument("--out", required=True, help="the markdown file to write (must not exist)")
    s = sub.add_parser("status", help="v3: runs done, started and to start, and the work left (reads no outcome)")
    s.add_argument("--study", choices=("v3",), required=True)
    s.add_argument("--root", default=None,
                   help="the study folder given to run (default: none; then --digests alone says which runs are done)")
    s.add_argument("--digests", default=None, help="the digests folder given to run (default ROOT/digests)")
    s.add_argument("--tiers", default=None, help=f"comma-separated subset of {','.join(V3_TIERS)} (default all)")
    s.add_argument("--parallel", type=int, default=2, help="runs at a time, for the wall-time estimate")
    args = p.parse_args(argv)
    if args.verb == "status":
        return status_v3(args)
    if args.verb == "compare":
        return compare_command(args)
    if args.verb == "run":
        if args.study == "v2" and (args.iterations is None or args.iterations < 1):
            print("online_study: --iterations: v2 needs --iterations >= 1", file=sys.stderr)
            return 2
        if args.study == "v3" and args.iterations not in (None, V3_ITERATIONS):
            print(f"online_study: --iterations: v3's runs have {V3_ITERATIONS} iterations (pre-registered)", file=sys.stderr)
            return 2
        if args.parallel < 1:
            print("online_study: --parallel must be >= 1", file=sys.stderr)
            return 2
        from focus_drake.interrupts import ctrl_c_once

        # A second Ctrl-C during the clean-up is ignored (focus_drake.interrupts).
        with ctrl_c_once(keep_ignoring=argv is None):
            try:
                return run(args) if args.study == "v2" else run_v3(args)
            except KeyboardInterrupt as exc:  # Ctrl-C, SIGTERM: the pool's workers are ended,
                from focus_drake.interrupts import Terminated  # every file is atomic

                print(f"online_study: {'terminated (SIGTERM)' if isinstance(exc, Terminated) else 'interrupted'}; "
                      f"the same command resumes from {args.root}", file=sys.stderr, flush=True)
                return 143 if isinstance(exc, Terminated) else 130
    if args.study == "v2":
        if not args.root:
            print("online_study report: --root: v2 reads the study's run folders", file=sys.stderr)
            return 2
        return report(args)
    if not args.digests:
        print("online_study report: --digests: v3 reads the runs' digests (docs/results)", file=sys.stderr)
        return 2
    if args.heldout:
        print("online_study report: --heldout: v2 only (a v3 digest holds its run's held-out errors)", file=sys.stderr)
        return 2
    return report_v3(args)


if __name__ == "__main__":
    sys.exit(main())
