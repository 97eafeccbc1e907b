"""The online loop end to end on tiny settings, and crash safety (resume after SIGKILL)."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict

import numpy as np
import pytest

from focus_drake.data import list_trajectories, load_transitions
from focus_drake.runs.online.config import OnlineConfig, RunError
from focus_drake.runs.online.loop import OnlineRun
from focus_drake.runs.online.run_folder import completed_episodes, read_config, read_episode_rows
from repo_scripts import load_script  # tests/support


@pytest.fixture(scope="module")
def pretrained(small_rope_model):
    """A small model pre-trained for real on a small source dataset (tests/conftest.py: one per
    session, shared with the other runs' tests)."""
    return small_rope_model


def test_mde_held_out_calibration(pretrained, tmp_path):
    """The iteration record's held-out calibration: the previous iteration's MDE (and the
    dynamics model it was trained for) on the new iteration's episodes; in-sample figures of
    the MDE just trained; both with open-loop labels (no simulation: recorded episodes)."""
    from mde_problems import free_space_dynamics, random_actions, random_ropes

    from focus_drake.data import (load_trajectory, save_trajectory, trajectories_to_transitions,
                                  trajectory_path)
    from focus_drake.learning.checkpoint import save_dynamics
    from focus_drake.runs.online.episode import load_dynamics_checkpoint
    from focus_drake.runs.online.finetune import finetune_mde
    from focus_drake.runs.online.run_folder import dynamics_path, mde_path

    cfg = tiny_config(pretrained, episodes_per_iteration=1, mde_crop_size=16,
                      mde_crop_resolution=0.05)
    rng = np.random.default_rng(0)
    for k in range(2):  # one episode per iteration, 6 actions each
        states = [random_ropes(rng, 1, spread=0.1)[0]]
        actions = random_actions(rng, np.repeat(states[0][None], 6, axis=0))
        for a in actions:
            states.append(free_space_dynamics(states[-1][None], a[None])[0])
        save_trajectory(tmp_path / "data", k, np.array(states), actions, np.zeros(6, bool))
    model = load_dynamics_checkpoint(pretrained, None)
    (tmp_path / "models").mkdir()
    save_dynamics(model, dynamics_path(tmp_path, 0))
    both = trajectories_to_transitions([load_trajectory(trajectory_path(tmp_path / "data", k))
                                        for k in range(2)])
    first = both.subset(np.arange(6))
    rec0 = finetune_mde(tmp_path, cfg, 0, model.domain, model, first, 0.04, None)
    assert rec0["mde"]["from_scratch"] and rec0["mde_calibration"]["held_out"] is None
    assert mde_path(tmp_path, 0).exists()
    rec1 = finetune_mde(tmp_path, cfg, 1, model.domain, model, both, 0.04, None)
    held = rec1["mde_calibration"]["held_out"]
    assert held["mde_iteration"] == 0 and held["edges"] == 6
    assert rec1["mde_calibration"]["in_sample"]["edges"] == 12 and not rec1["mde"]["from_scratch"]
    assert rec1["mde"]["held_out_ratio_of_means"] == held["ratio_of_means"]


def tiny_config(pretrained, **overrides):
    # Extension-limited (not time-limited) planning so that runs are deterministic.
    base = dict(method="focus", scenario="source_rope", pretrained=str(pretrained), iterations=2,
                episodes_per_iteration=2, attempts_per_episode=2, max_actions_per_plan=4,
                planner_time_limit_s=120.0, planner_max_extensions=40, planner_num_candidates=16,
                planner_smoothing_tries=3, dynamics_epochs=1, mde_epochs_initial=2, mde_epochs=1, seed=3)
    base.update(overrides)
    return OnlineConfig(**base)


def test_tiny_online_run(pretrained, reference, tmp_path):
    run_dir, summary = reference  # the tiny run (made once, also the multi-worker tests' reference)
    assert summary["episodes"] == 4 and summary["iterations_fine_tuned"] == 2
    for it in (0, 1):
        assert (run_dir / "models" / f"dynamics_{it:03d}.pt").exists()
        assert (run_dir / "models" / f"mde_{it:03d}.pt").exists()
        rec = json.loads((run_dir / "iterations" / f"iteration_{it:03d}.json").read_text())
        assert rec["transitions"] > 0
        acc = rec["mde"]["accuracy_at_d_max"]  # None: no label below d_max
        assert (acc is None) == (rec["mde"]["labels_below_d_max"] == 0.0)
        assert acc is None or 0.0 <= acc <= 1.0
        assert rec["mde"]["labels"] == "open_loop" and rec["mde"]["label_policy"] == "in_sample"
        cal = rec["mde_calibration"]  # predicted vs label: in-sample, and the previous MDE held out
        assert cal["in_sample"]["edges"] == rec["transitions"]
        assert {"free_space", "contact", "ratio_of_means"} <= set(cal["in_sample"])
        # iteration 1 checks iteration 0's MDE on iteration 1's episodes, which it never saw
        # (none if they executed nothing; test_mde_held_out_calibration makes sure they do)
        assert it == 1 or cal["held_out"] is None
    rows = read_episode_rows(run_dir)
    assert [r["iteration"] for r in rows] == [0, 0, 1, 1]
    assert all(r["plans"] >= 1 for r in rows)
    # Iteration 1 planned with the models fine-tuned on iteration 0's data.
    assert rows[2]["data_used"] == rec_transitions(run_dir, 0)
    data = load_transitions(run_dir / "data")
    assert len(data) == sum(r["transitions"] for r in rows)
    assert (run_dir / "metrics.csv").exists() and "method focus" in (run_dir / "report.txt").read_text()
    # report.txt explains each column of its table under it.
    report = (run_dir / "report.txt").read_text()
    header = next(line for line in report.splitlines() if line.startswith("iteration "))
    legend = report[report.index("columns (one row per online iteration"):]
    for column in header.split():
        assert f"\n  {column} " in legend, column
    assert "(m, the domain's distance)" in legend
    # A finished run does nothing more when resumed, and a second run in the folder is refused
    # (in a copy: the reference stays as it was made).
    shutil.copytree(run_dir, tmp_path / "run")
    assert OnlineRun(tmp_path / "run", resume=True).run(progress=False)["episodes"] == 4
    with pytest.raises(RunError, match="already holds a run"):
        OnlineRun(tmp_path / "run", tiny_config(pretrained))


def rec_transitions(run_dir, it):
    return json.loads((run_dir / "iterations" / f"iteration_{it:03d}.json").read_text())["transitions"]


def test_all_data_no_mde_trains_no_mde(pretrained, tmp_path):
    run = OnlineRun(tmp_path / "run", tiny_config(pretrained, method="all_data_no_mde", iterations=1))
    run.run(progress=False)
    assert (tmp_path / "run" / "models" / "dynamics_000.pt").exists()
    assert not (tmp_path / "run" / "models" / "mde_000.pt").exists()


def test_resume_after_sigkill_gives_the_same_data(pretrained, reference_run, tmp_path):
    cfg = tiny_config(pretrained)
    reference = reference_run

    crashed = tmp_path / "crashed"
    code = ("import sys; from focus_drake.runs.online.config import OnlineConfig; from focus_drake.runs.online.loop import OnlineRun; "
            f"OnlineRun(sys.argv[1], OnlineConfig(**{asdict(cfg)!r})).run(progress=False)")
    proc = subprocess.Popen([sys.executable, "-c", code, str(crashed)], env={**os.environ, "OMP_NUM_THREADS": "1"})
    deadline = time.time() + 240
    while completed_episodes(crashed) < 3 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = completed_episodes(crashed)
    assert 1 <= done < 4, f"kill came too late ({done} episodes finished)"

    OnlineRun(crashed, resume=True).run(progress=False)
    a, b = list_trajectories(reference / "data"), list_trajectories(crashed / "data")
    assert [p.name for p in a] == [p.name for p in b]
    for pa, pb in zip(a, b):
        za, zb = np.load(pa), np.load(pb)
        np.testing.assert_array_equal(za["states"], zb["states"])
        np.testing.assert_array_equal(za["actions"], zb["actions"])
    assert read_episode_rows(crashed)[-1]["episode"] == 3


TIMING_KEYS = {"planning_seconds", "sim_seconds", "episode_seconds"}


def without_timings(record: dict) -> str:
    """An episode record without its wall-clock fields (the only ones that may differ), as
    JSON text (so that NaN equals NaN)."""
    out = {k: v for k, v in record.items() if k not in TIMING_KEYS}
    if "plan_records" in out:
        out["plan_records"] = [{k: v for k, v in p.items() if k != "seconds"} for p in out["plan_records"]]
    return json.dumps(out, sort_keys=True)


def assert_same_run_data(a, b, episodes):
    """Equal episode data (every array, exactly) and episode records (but for timings)."""
    ta, tb = list_trajectories(a / "data"), list_trajectories(b / "data")
    assert [p.name for p in ta] == [p.name for p in tb] and len(ta) == episodes
    for pa, pb in zip(ta, tb):
        with np.load(pa) as za, np.load(pb) as zb:
            assert sorted(za.files) == sorted(zb.files)
            for name in za.files:
                np.testing.assert_array_equal(za[name], zb[name], err_msg=f"{pa.name}: {name}")
    for k in range(episodes):
        ra = json.loads((a / "episodes" / f"episode_{k:06d}.json").read_text())
        rb = json.loads((b / "episodes" / f"episode_{k:06d}.json").read_text())
        assert without_timings(ra) == without_timings(rb)


@pytest.fixture(scope="module")
def reference(pretrained, tmp_path_factory):
    """The tiny run, one process, and the summary its run() returned: made once (the tests that
    compare with it read it; none writes into it)."""
    path = tmp_path_factory.mktemp("reference") / "run"
    summary = OnlineRun(path, tiny_config(pretrained)).run(progress=False)
    return path, summary


@pytest.fixture(scope="module")
def reference_run(reference):
    """The tiny run's folder (the reference for the multi-worker, resume and extension tests)."""
    return reference[0]


def test_evaluation_plans_with_the_runs_cap_by_default(reference_run, tmp_path):
    """Without a plan limit, evaluation plans with the run's own planner_time_limit_s (a cap,
    120 s in the tiny config; it was a fixed 15 s), and each row records the cap it ran with."""
    from focus_drake.runs.online.evaluate import evaluate_run

    run = tmp_path / "run"
    shutil.copytree(reference_run, run, ignore=shutil.ignore_patterns("evaluation"))
    (row,) = evaluate_run(run, 1, iterations=[0], progress=False)
    assert row["plan_time_limit_s"] == read_config(run).planner_time_limit_s == 120.0
    (row,) = evaluate_run(run, 1, iterations=[1], plan_time_limit_s=60.0, progress=False)
    assert row["plan_time_limit_s"] == 60.0


def test_study_digest_of_a_finished_run(pretrained, reference_run, tmp_path):
    """experiments/online_study.py's digest, what the v3 study commits per run: every record of
    the run, the held-out error of each iteration's model, the run-folder check, and a round
    trip through the gzipped file."""
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.learning.trainer import one_step_errors

    study = load_script("experiments/online_study.py")
    run = tmp_path / "run"
    shutil.copytree(reference_run, run)
    heldout = pretrained.parent / "source"
    d = study.digest_run(run, "primary", heldout=heldout, seconds=1.5)
    assert d["check_run_folder"] == "passed" and d["tier"] == "primary" and d["seconds"] == 1.5
    assert d["config_json"] == json.loads((run / "config.json").read_text())
    assert [r["iteration"] for r in d["iterations"]] == [0, 1] and len(d["episodes"]) == 4
    assert [r["iteration"] for r in d["heldout"]["rows"]] == [-1, 0, 1]
    data = load_transitions(heldout)
    assert d["heldout"]["transitions"] == len(data)
    for row, model in zip(d["heldout"]["rows"], [pretrained, run / "models" / "dynamics_000.pt"]):
        e, _ = one_step_errors(load_dynamics(model), data)
        assert row["all_mean"] == pytest.approx(float(e.mean()))
    out = tmp_path / "digests" / "x.json.gz"
    study.write_digest(out, d)
    assert study.read_digest(out) == json.loads(json.dumps(d))
    # A folder that does not pass the run-folder check is not digested.
    (run / "models" / "dynamics_001.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(Exception, match="dynamics_001.pt"):
        study.digest_run(run, "primary", heldout=heldout)


def _processes_with(marker: str) -> list[int]:
    """Pids of live processes whose environment carries ``marker`` (a run and its workers)."""
    pids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/environ", "rb") as f:
                    if marker.encode() in f.read():
                        pids.append(int(entry))
            except OSError:
                pass
    return pids


@pytest.mark.slow  # 11-72 s on the shared 2-core machine; `make test` runs it, `make test-fast` does not
@pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs /proc to find the workers")
def test_two_workers_resume_after_sigkill_and_give_the_same_data_and_evaluation(pretrained, reference_run, tmp_path):
    # A run with two workers, killed (SIGKILL) after its first episode and resumed with two
    # workers, equals the one-process run: its episodes came from both pools (the resumed one
    # ran the rest of iteration 0 and all of iteration 1). Then evaluation: the same episodes
    # whether one process or two workers run them. (An uninterrupted two-worker run was a test
    # of its own until session 18; this covers what it asserted, a run's worth less.)
    from focus_drake.runs.online.evaluate import evaluate_run

    cfg = tiny_config(pretrained)
    crashed = tmp_path / "crashed"
    marker = f"FOCUS_DRAKE_TEST_RUN={os.getpid()}_{time.time_ns()}"
    code = ("import sys; from focus_drake.runs.online.config import OnlineConfig; from focus_drake.runs.online.loop import OnlineRun; "
            f"OnlineRun(sys.argv[1], OnlineConfig(**{asdict(cfg)!r})).run(progress=False, workers=2)")
    env = {**os.environ, "OMP_NUM_THREADS": "1", marker.split("=")[0]: marker.split("=")[1]}
    proc = subprocess.Popen([sys.executable, "-c", code, str(crashed)], env=env)
    deadline = time.time() + 240
    while completed_episodes(crashed) < 1 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.02)
    workers = [p for p in _processes_with(marker) if p != proc.pid]
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = completed_episodes(crashed)
    assert 1 <= done < 4, f"kill came too late ({done} episodes finished)"
    assert workers, "the run started no worker processes"
    # The workers exit with their parent.
    deadline = time.time() + 10
    while _processes_with(marker) and time.time() < deadline:
        time.sleep(0.1)
    assert not _processes_with(marker), "worker processes outlived the killed run"

    summary = OnlineRun(crashed, resume=True).run(progress=False, workers=2)
    assert summary["episodes"] == 4
    assert_same_run_data(reference_run, crashed, 4)
    for it in (0, 1):
        assert rec_transitions(crashed, it) == rec_transitions(reference_run, it)
    one_rows = evaluate_run(reference_run, 2, iterations=[1], plan_time_limit_s=120.0, progress=False)
    two_rows = evaluate_run(crashed, 2, iterations=[1], plan_time_limit_s=120.0, progress=False, workers=2)
    assert [without_timings(r) for r in one_rows] == [without_timings(r) for r in two_rows]
    with pytest.raises(ValueError, match="workers"):
        OnlineRun(tmp_path / "bad", tiny_config(pretrained)).run(progress=False, workers=0)


def test_runs_recorded_before_the_batched_planner_keep_the_sequential_one(pretrained):
    from focus_drake.runs.online.config import planner_config

    stored = asdict(tiny_config(pretrained))
    for key in ("planner_extensions_per_round", "planner_smoothing_parallel"):
        stored.pop(key)
    old = OnlineConfig.from_dict(stored)  # a config.json written before the fields existed
    assert (old.planner_extensions_per_round, old.planner_smoothing_parallel) == (1, 1)
    pc = planner_config(old)
    assert (pc.extensions_per_round, pc.smoothing_parallel) == (1, 1)
    new = OnlineConfig.from_dict(asdict(tiny_config(pretrained)))
    assert new.planner_extensions_per_round == OnlineConfig().planner_extensions_per_round > 1
    assert planner_config(new).extensions_per_round == new.planner_extensions_per_round


def test_extending_a_run_equals_a_longer_run(pretrained, reference_run, tmp_path):
    longer = reference_run  # tiny_config(pretrained, iterations=2), run in one go
    short = tmp_path / "short"
    OnlineRun(short, tiny_config(pretrained, iterations=1)).run(progress=False)
    with pytest.raises(RunError, match="seed"):  # other settings are refused, naming the field
        OnlineRun(short, tiny_config(pretrained, iterations=2, seed=4), resume=True)
    OnlineRun(short, tiny_config(pretrained, iterations=2), resume=True).run(progress=False)
    with pytest.raises(RunError, match="iterations"):  # shrinking is refused
        OnlineRun(short, tiny_config(pretrained, iterations=1), resume=True)
    rec = json.loads((short / "config.json").read_text())
    assert rec["config"]["iterations"] == 2 and rec["extended_from"] == [1]
    a, b = list_trajectories(longer / "data"), list_trajectories(short / "data")
    assert len(a) == len(b) == 4
    for pa, pb in zip(a, b):
        np.testing.assert_array_equal(np.load(pa)["states"], np.load(pb)["states"])
        np.testing.assert_array_equal(np.load(pa)["actions"], np.load(pb)["actions"])
    assert rec_transitions(short, 1) == rec_transitions(longer, 1)


def test_corrupt_checkpoint_is_named(pretrained, tmp_path):
    run_dir = tmp_path / "run"
    OnlineRun(run_dir, tiny_config(pretrained, iterations=2)).run(progress=False, stop_after_episodes=2)
    # Finish iteration 0's fine-tuning, then corrupt its checkpoint before iteration 1 loads it.
    from focus_drake.runs.online.finetune import finetune_iteration

    finetune_iteration(run_dir, 0)
    (run_dir / "models" / "dynamics_000.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(RunError, match="dynamics_000.pt"):
        OnlineRun(run_dir, resume=True).run(progress=False)


def test_asynchronous_fine_tuning(pretrained, tmp_path):
    # Iteration i's episodes plan with the models of iteration i-2 while i-1 fine-tunes in a
    # background process.
    run = OnlineRun(tmp_path / "run", tiny_config(pretrained, iterations=3, async_finetune=True))
    summary = run.run(progress=False)
    assert summary["episodes"] == 6 and summary["iterations_fine_tuned"] == 3
    rows = read_episode_rows(tmp_path / "run")
    used = {r["iteration"]: r["data_used"] for r in rows}
    assert used[0] == 0 and used[1] == 0
    assert used[2] == rec_transitions(tmp_path / "run", 0)


def test_recorded_episode_replay(pretrained, tmp_path):
    from focus_drake.domains.registry import make_environment
    from focus_drake.runs.online.episode import Models, _load_dynamics
    from focus_drake.runs.episode_replay import record_episode
    from focus_drake.viz import start_meshcat

    env = make_environment("source_rope", meshcat=start_meshcat())
    from focus_drake.runs.online.run_folder import run_thresholds, with_thresholds

    cfg = tiny_config(pretrained, attempts_per_episode=1)
    cfg = with_thresholds(cfg, run_thresholds(cfg))  # as a command resolves them when it starts
    metrics = record_episode(env, Models(_load_dynamics(pretrained, env.domain)), env.tasks()[0], cfg,
                             tmp_path / "episode.html", rng=np.random.default_rng(0))
    html = (tmp_path / "episode.html").read_text()
    assert metrics["plans"] == 1 and len(html) > 100_000 and "<html" in html[:1000].lower()


def test_the_environment_table_is_reused_in_the_loop_and_rebuilt_after_fine_tuning(
        pretrained, tmp_path, monkeypatch):
    """The MDE's environment table (focus_drake.learning.mde.sparse_layer.environment_table, kept per
    process by grid, weights and threads) inside a run: the episodes after a fine-tune load the
    MDE it saved and reuse the table the fine-tune's own predictions built; a fine-tune that
    changes the weights builds a new one. Each call is recorded with the digest of its weights
    and whether it built the table (its rows are not an array kept before the call)."""
    import hashlib

    from focus_drake.learning.mde import sparse_layer as mde_module

    calls = []
    real = mde_module.environment_table

    def spy(env, kernel, pad):
        kept = {id(entry[1]) for entry in mde_module._TABLES.values()}
        rows, shape = real(env, kernel, pad)
        digest = hashlib.sha1(kernel.detach().contiguous().numpy().tobytes()).hexdigest()
        calls.append((digest, id(rows) not in kept))
        return rows, shape

    monkeypatch.setattr(mde_module, "environment_table", spy)
    # source_rope's scene is empty, so fine-tuning never changes the environment channel's
    # weights (their gradient is 0) and one table serves the whole run; a slab of obstacles
    # under the rope (every voxel below the workspace's middle height) makes them learn.
    from focus_drake.runs.online import finetune
    from focus_drake.voxels.grid import VoxelGrid

    empty = finetune._scene_grid(tiny_config(pretrained))
    occupied = np.zeros_like(empty.occupancy)
    occupied[:, :, : occupied.shape[2] // 2] = True
    slab = VoxelGrid(empty.origin, empty.resolution, occupied, empty.key + "+test_slab")
    monkeypatch.setattr(finetune, "_scene_grid", lambda cfg: slab)
    mde_module._TABLES.clear()
    run = OnlineRun(tmp_path / "run", tiny_config(pretrained, iterations=3, episodes_per_iteration=1,
                                                  attempts_per_episode=1, planner_max_extensions=20))
    run.run(progress=False)
    digests = list(dict.fromkeys(d for d, _ in calls))  # the weights, in order of first use
    # (weights, built): fine-tune 0 builds W0's table, iteration 1's episode reuses it, fine-tune
    # 1 first checks W0 on iteration 1's episodes (the held-out calibration: W0's table again),
    # then changes the weights and builds W1's; iteration 2's episode and fine-tune 2's held-out
    # check reuse W1's, and fine-tune 2 builds W2's.
    assert [(digests.index(d), b) for d, b in calls] == [(0, True), (0, False), (0, False), (1, True),
                                                          (1, False), (1, False), (2, True)], calls
