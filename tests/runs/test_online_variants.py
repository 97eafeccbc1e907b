"""The online study's variants (issue 13): the global phi counter and closed-loop execution."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from focus_drake.errors import UserError
from focus_drake.runs.online.config import OnlineConfig
from focus_drake.runs.online.loop import OnlineRun
from focus_drake.runs.online.run_folder import read_episode_rows

from test_online import pretrained, tiny_config  # noqa: F401  (module fixture, small real model)
from repo_scripts import load_script  # tests/support


def _record(run_dir, it):
    return json.loads((run_dir / "iterations" / f"iteration_{it:03d}.json").read_text())


def test_phi_step_offset_moves_the_focus_schedule(pretrained):  # noqa: F811
    """TrainConfig.phi_step_offset: the schedule is evaluated at j0 + step, so fine-tuning
    with offset j0 gives the same weights as phi(j) = 0.5 (j + j0) without one."""
    from focus_drake.data import load_transitions
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.learning.trainer import TrainConfig, fine_tune

    model = load_dynamics(pretrained)
    data = load_transitions(pretrained.parent / "source")
    a, ha = fine_tune(model, data, "focus", model.domain,
                      TrainConfig(epochs=1, phi="0.5j", phi_step_offset=40, gamma=0.02), in_place=False)
    b, hb = fine_tune(model, data, "focus", model.domain,
                      TrainConfig(epochs=1, phi="0.5j + 20", gamma=0.02), in_place=False)
    assert ha.epochs[0]["step"] == 40 and hb.epochs[0]["step"] == 0
    assert ha.epochs[-1]["phi"] == pytest.approx(hb.epochs[-1]["phi"])
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.allclose(pa, pb, atol=1e-6)
    with pytest.raises(ValueError, match="phi_step_offset"):
        fine_tune(model, data, "focus", model.domain, TrainConfig(epochs=1, phi_step_offset=-1, gamma=0.02),
                  in_place=False)


@pytest.fixture(scope="module")
def three_iteration_run(pretrained, tmp_path_factory):  # noqa: F811
    """``run(counter)``: the folder of the tiny run with 3 iterations and that phi counter, made
    on first use and then kept (test_phi_counter checks both; the resume test compares its
    resumed run with the global one). None of the tests writes into it."""
    made = {}

    def run(counter):
        if counter not in made:
            path = tmp_path_factory.mktemp(f"phi_{counter}") / "run"
            OnlineRun(path, tiny_config(pretrained, iterations=3, phi_counter=counter)).run(progress=False)
            made[counter] = path
        return made[counter]

    return run


@pytest.mark.parametrize("counter", ["fine_tune", "global"])
def test_phi_counter(three_iteration_run, counter):
    run_dir = three_iteration_run(counter)
    recs = [_record(run_dir, it) for it in range(3)]
    steps = [r["phi_steps_total"] for r in recs]
    local = np.diff([0] + steps)
    assert all(n > 0 for n in local)  # every fine-tune took steps
    for it, r in enumerate(recs):
        first = r["dynamics_history"][0]["step"]  # j at the fine-tune's first record
        expected = (steps[it - 1] if it else 0) if counter == "global" else 0
        assert r["phi_step_offset"] == expected and first == expected
        assert r["dynamics"]["phi"] == pytest.approx(0.5 * (expected + local[it]))


def test_global_counter_survives_resume(pretrained, three_iteration_run, tmp_path):  # noqa: F811
    """A resumed run reads the counter from the iteration records: same weights as one go."""
    cfg = tiny_config(pretrained, iterations=3, phi_counter="global")
    one_go = three_iteration_run("global")  # OnlineRun(..., cfg).run() in one go
    OnlineRun(tmp_path / "b", cfg).run(progress=False, stop_after_episodes=3)
    OnlineRun(tmp_path / "b", resume=True).run(progress=False)
    for it in range(3):
        ra, rb = _record(one_go, it), _record(tmp_path / "b", it)
        assert ra["phi_steps_total"] == rb["phi_steps_total"] and ra["dynamics"] == rb["dynamics"]
    a = torch.load(one_go / "models" / "dynamics_002.pt", weights_only=False)
    b = torch.load(tmp_path / "b" / "models" / "dynamics_002.pt", weights_only=False)
    for k, v in a["state_dict"].items():
        assert torch.equal(v, b["state_dict"][k]), k


def test_closed_loop_replans_within_the_same_action_budget(pretrained, tmp_path):  # noqa: F811
    every = 2
    cfg = tiny_config(pretrained, iterations=1, execution="closed_loop", closed_loop_every=every,
                      method="all_data_no_mde")
    OnlineRun(tmp_path / "run", cfg).run(progress=False)
    budget = cfg.attempts_per_episode * cfg.max_actions_per_plan
    rows = read_episode_rows(tmp_path / "run")
    data = np.load(tmp_path / "run" / "data" / "traj_000000.npz")
    for r in rows:
        assert r["transitions"] <= budget
        assert r["plans"] <= -(-budget // every)
    # no plan ran more than `every` actions: count actions per attempt index
    counts = np.bincount(data["attempt"]) if len(data["attempt"]) else np.zeros(0)
    assert counts.max(initial=0) <= every


@pytest.mark.parametrize("field, value, words", [
    ("phi_counter", "per_epoch", "OnlineConfig.phi_counter"),
    ("execution", "mpc", "OnlineConfig.execution"),
    ("closed_loop_every", 0, "OnlineConfig.closed_loop_every"),
    ("closed_loop_deviation", -0.1, "OnlineConfig.closed_loop_deviation"),
])
def test_bad_variant_settings_are_named(pretrained, field, value, words):  # noqa: F811
    with pytest.raises(UserError, match=words):
        tiny_config(pretrained, **{field: value}).validate()


def _study():
    return load_script("experiments/online_study.py")


def test_study_statistics():
    """The study report's Holm correction, paired comparison and two-level bootstrap (the
    statistics are focus_drake.runs.stats's; the study script keeps none of its own)."""
    from focus_drake.runs import stats

    s = _study()
    assert s.holm is stats.holm and s.two_level_bootstrap_ci is stats.two_level_bootstrap_ci
    assert not hasattr(s, "two_level_ci") and not hasattr(s, "_f") and not hasattr(s, "_p")
    assert s.holm([0.01, 0.04]) == pytest.approx([0.02, 0.04])
    assert s.holm([0.04, 0.01]) == pytest.approx([0.04, 0.02])
    assert s.holm([0.6, 0.7]) == pytest.approx([1.0, 1.0])
    # arm a succeeds on every episode of iteration 7, arm b on none: 2 seeds x 5 episodes
    a = {seed: {(7, e): {"success": True} for e in range(5)} for seed in (0, 1)}
    b = {seed: {(7, e): {"success": False} for e in range(5)} for seed in (0, 1)}
    b[1][(3, 0)] = {"success": True}  # not in a: unpaired, ignored
    c = s.compare(a, b, [7])
    assert c["pairs"] == 10 and c["a_only"] == 10 and c["b_only"] == 0
    assert c["difference"] == 1.0 and c["p_mcnemar"] == pytest.approx(2 * 0.5 ** 10)
    assert s.compare(a, b, [3])["pairs"] == 0
    mean, lo, hi = s.two_level_bootstrap_ci({0: [1, 1, 0, 0], 1: [1, 0, 0, 0]}, samples=500)
    assert mean == pytest.approx(3 / 8) and 0.0 <= lo <= mean <= hi <= 1.0 and lo < hi
    assert s.eval_iterations(8) == [0, 3, 7] and s.eval_iterations(1) == [0]


def test_study_jobs_follow_the_preregistration(tmp_path):
    s = _study()
    jobs = s.study_jobs(tmp_path, 8)
    names = [(j[5], j[1]["method"], j[1]["seed"]) for j in jobs]
    assert names[:3] == [("primary", "focus", 0), ("primary", "all_data", 0), ("primary", "all_data_no_mde", 0)]
    assert len(jobs) == 70 and {j[2] for j in jobs} == {20} and {tuple(j[4]) for j in jobs} == {(0, 3, 7)}
    by = {(j[5], j[1]["method"], j[1]["seed"]): j[1] for j in jobs}
    # the exploratory arm (written after the primary tier): fresh seeds, d_max = gamma
    explore = {k: by.pop(k) for k in list(by) if k[0] == "dmax_gamma"}
    assert sorted({k[2] for k in explore}) == [100, 101, 102, 103, 104] and len(explore) == 15
    assert {c["d_max"] for c in explore.values()} == {s.GAMMA_ROPE}
    assert not {k[2] for k in explore} & {k[2] for k in by}
    assert by["phi_global", "focus", 2]["phi_counter"] == "global"
    assert by["phi_const", "focus", 2]["phi"] == "0.5j+43.0"
    assert by["closed_loop", "all_data", 4]["execution"] == "closed_loop"
    assert by["water", "focus", 0]["episodes_per_iteration"] == 27 and by["water", "focus", 0]["phi"] == "5j+3"
    assert all(c["gamma"] is None and c["d_max"] is None for c in by.values())  # the checkpoint's


def test_v3_study_jobs_follow_the_preregistration(tmp_path):
    """Issue 26's study (docs/online.md, "Pre-registered: the confirmatory online study"): the
    tiers in order, seed-major, fresh seeds, the pinned online phase, and each variant changing
    only what the pre-registration says."""
    from dataclasses import asdict

    from focus_drake.runs.online.config import OnlineConfig

    s = _study()
    jobs = s.study_jobs_v3(tmp_path)
    names = [(j["tier"], j["method"], j["seed"]) for j in jobs]
    assert names[:4] == [("primary", "focus", 200), ("primary", "all_data", 200),
                         ("primary", "all_data_no_mde", 200), ("primary", "focus", 201)]
    assert [t for t in dict.fromkeys(j["tier"] for j in jobs)] == ["primary", "water", "closed_loop", "dmax_gamma"]
    assert len(jobs) == 15 + 15 + 15 + 10
    # fresh seeds: none of the v2 study's (0-4, 100-104), its pilot's (90) or issue 25's pilots' (0)
    assert {j["seed"] for j in jobs} == {200, 201, 202, 203, 204}
    assert not {j["seed"] for j in jobs} & ({k[1]["seed"] for k in s.study_jobs(tmp_path, 8)} | {90})
    assert {j["eval_episodes"] for j in jobs} == {24} and {tuple(j["eval_iterations"]) for j in jobs} == {(0, 6, 13, 19)}
    assert {j["eval_plan_limit_s"] for j in jobs} == {300.0}  # the training planner's safety cap
    by = {(j["tier"], j["method"], j["seed"]): j["config"] for j in jobs}
    pinned = {k: v for k, v in by["primary", "focus", 200].items() if k in s.V3_ONLINE_PHASE}
    assert pinned == s.V3_ONLINE_PHASE
    assert by["primary", "focus", 200]["scenario"] == "target_rope_bay2" and by["primary", "focus", 200]["iterations"] == 20
    assert by["water", "all_data", 203]["episodes_per_iteration"] == 27 and by["water", "focus", 200]["phi"] == "5j+3"
    differ = lambda a, b: {k for k in by[a] if by[a][k] != by[b][k]}  # noqa: E731
    assert differ(("closed_loop", "all_data", 202), ("primary", "all_data", 202)) == {"execution"}
    assert differ(("dmax_gamma", "focus", 204), ("primary", "focus", 204)) == {"d_max"}
    assert by["dmax_gamma", "focus", 204]["d_max"] == s.GAMMA_ROPE
    assert {k[1] for k in by if k[0] == "dmax_gamma"} == {"focus", "all_data"}
    # every field is pinned or set by the study: a later change of a default cannot reach it
    free = set(asdict(OnlineConfig())) - set(s.V3_ONLINE_PHASE)
    assert free == {"method", "scenario", "pretrained", "iterations", "episodes_per_iteration", "seed", "phi"}
    assert s.v3_digest_path(tmp_path, "water", "focus", 201) == \
        tmp_path / "online_water_v3" / "runs" / "water" / "focus_seed201.json.gz"


def test_tier_figure_compares_the_same_seeds():
    """A partial tier's figure draws the base tier on the tier's own finished seeds only, and a
    tier on seeds of its own (the exploratory dmax_gamma, seeds 100-104) is drawn alone."""
    s = _study()
    ev = {(7, 0): {"success": True}}
    arms = {"primary/focus": {k: ev for k in range(5)}, "primary/all_data": {k: ev for k in range(5)},
            "closed_loop/focus": {0: ev, 1: ev}, "closed_loop/all_data": {0: ev},
            "dmax_gamma/focus": {100: ev}}
    sub, seeds = s.tier_figure_arms(arms, "closed_loop", "primary")
    assert seeds == [0, 1]
    assert sorted(sub) == ["closed_loop/all_data", "closed_loop/focus", "primary/all_data", "primary/focus"]
    assert sorted(sub["primary/focus"]) == [0, 1] and sorted(sub["closed_loop/all_data"]) == [0]
    sub, seeds = s.tier_figure_arms(arms, "dmax_gamma", "primary")
    assert seeds == [100] and sorted(sub) == ["dmax_gamma/focus"]


def test_study_figures_style_every_tier():
    """Every tier has a line style of its own within a domain (colour is the method's), so a
    method's arms in different tiers are told apart in the combined figure."""
    s = _study()
    assert set(s.TIER_LINESTYLES) == set(s.TIERS)
    rope = [s.TIER_LINESTYLES[t] for t in s.TIERS if t != "water"]
    assert len({str(v) for v in rope}) == len(rope)


def test_online_report_states_the_thresholds_the_runs_used():
    """The per-tier report names gamma and d_max as the runs resolved them (config.json's
    "thresholds", the checkpoint's calibration when no flag was given), not "domain default"."""
    report = load_script("experiments/online_report.py")
    resolved = {"gamma": 0.0511, "gamma_source": "checkpoint source_rope", "d_max": 0.02554,
                "d_max_source": "checkpoint source_rope x 0.5"}
    runs = {"a": {"config": {"gamma": None, "d_max": None}, "thresholds": resolved},
            "b": {"config": {"gamma": None, "d_max": None}, "thresholds": dict(resolved)}}
    text = report._thresholds(runs)
    assert text == "gamma 0.0511 (checkpoint source_rope), d_max 0.02554 (checkpoint source_rope x 0.5)"
    old = {"a": {"config": {"gamma": 0.08, "d_max": None}, "thresholds": {}}}
    assert report._thresholds(old) == "gamma 0.08, d_max not recorded"


def _synthetic_digest(tier, method, seed, success):
    """A v3 digest with hand-made records (the report's input format): evaluation success from
    ``success(iteration, episode)``; AllData's plans never reach the goal."""
    reach = 0 if method == "all_data" else 1
    evaluation = [{"iteration": it, "eval_episode": e, "success": bool(success(it, e)), "plans": 1,
                   "plans_reaching_goal": reach, "model_error": 0.1, "data_used": 10 * it, "planning_seconds": 1.0,
                   "transitions": 5, "plan_records": [{"tree_size": 10 + e, "stop_reason": "goal_reached"}]}
                  for it in (0, 6, 13, 19) for e in range(24)]
    cal = {"free_space": {"mean_label": 0.02, "mean_predicted": 0.01, "ratio_of_means": 0.5},
           "contact": {"mean_label": 0.2, "mean_predicted": 0.05, "ratio_of_means": 0.25}, "accepted_above_d_max": 0.1}
    iterations = [{"iteration": i, "fraction_below_gamma": 0.5, "transitions": 10 * (i + 1), "seconds": 2.0,
                   "mde": {"labels_below_d_max": 0.3}, "mde_calibration": {"held_out": cal if i else None}}
                  for i in range(20)]
    if method == "all_data_no_mde":  # the study's fix counted diverged rollouts (older records: none)
        iterations[19]["dynamics_budget"] = {"nonfinite_examples_dropped": 8, "nonfinite_steps_skipped": 6}
    episodes = [{"iteration": i, "success": k < 5, "transitions": 4, "contact_transitions": 1, "planning_seconds": 1.0,
                 "sim_seconds": 2.0} for i in range(20) for k in range(10)]
    heldout = {"rows": [{"iteration": i, "free_mean": 0.05 - 0.001 * i, "contact_mean": 0.3} for i in range(-1, 20)]}
    return {"format": 1, "study": "v3", "tier": tier, "run": f"{method}_seed{seed}",
            "config_json": {"config": {"method": method, "seed": seed}}, "iterations": iterations,
            "episodes": episodes, "evaluation": evaluation, "heldout": heldout}


V3_FIGURES = ("fig4_evaluation.png", "fig4_vs_data.png", "heldout_error.png", "mde_and_data.png",
              "per_seed_success.png")
COMMITTED_RESULTS = Path(__file__).resolve().parents[2] / "docs" / "results"  # this checkout's


def _write_tier(s, root, tier, success):
    """Hand-made digests of every seed and method of ``tier`` under ``root`` (success: per method)."""
    for seed in s.V3_SEEDS:
        for method in s.METHODS:
            s.write_digest(s.v3_digest_path(root, tier, method, seed),
                           _synthetic_digest(tier, method, seed, success[method]))


def test_v3_report_applies_the_preregistered_decision(tmp_path):
    """The v3 report from digests: the primary pair after iteration 19 with exact McNemar and
    Holm, the decision only on the complete tier, "AllData never finds paths" as pre-registered,
    and the per-iteration tables."""
    import json

    s = _study()
    success = {"focus": lambda it, e: it == 19 or e < 6, "all_data": lambda it, e: e < 6,
               "all_data_no_mde": lambda it, e: e < 12}
    _write_tier(s, tmp_path, "primary", success)
    out = tmp_path / "report"
    assert s.main(["report", "--study", "v3", "--digests", str(tmp_path), "--out", str(out)]) == 0
    res = json.loads((out / "study.json").read_text())
    prim = {t["comparison"]: t for t in res["tests"] if t["primary"]}
    assert set(prim) == {"FOCUS vs AllData", "FOCUS vs AllDataNoMDE"}
    assert prim["FOCUS vs AllData"]["pairs"] == 120 and prim["FOCUS vs AllData"]["a_only"] == 90
    assert prim["FOCUS vs AllDataNoMDE"]["a_only"] == 60 and prim["FOCUS vs AllDataNoMDE"]["b_only"] == 0
    assert prim["FOCUS vs AllData"]["a"] == 1.0 and prim["FOCUS vs AllData"]["b"] == 0.25
    assert all(t["p_holm"] < 1e-6 for t in prim.values())
    assert res["tier_complete"] and res["decision_holds"] is True
    assert res["all_data_episodes_with_a_path_at_last"] == 0.0
    text = (out / "study.md").read_text()
    assert "the paper's claim **holds**" in text and "AllData never finds paths" in text
    # the trees table (shared with the v2 report): 5 seeds x 24 plans of sizes 10-33, all "goal_reached"
    sizes = np.arange(10, 34)
    row = (f"| primary/focus | 19 | 120 | {np.median(sizes):.0f} / {np.percentile(sizes, 90):.0f} | "
           "0.00 | 0.00 | 0.00 | 1.00 |")
    assert row in text.splitlines()
    held = [r for r in res["series"]["heldout"] if r["arm"] == "primary/focus"]
    assert [r["iteration"] for r in held][:2] == [-1, 0] and held[0]["free_mean"] == pytest.approx(0.051)
    it1 = next(r for r in res["series"]["iterations"] if r["arm"] == "primary/focus" and r["iteration"] == 1)
    assert it1["mde_free_space_ratio"] == pytest.approx(0.5) and it1["contact_share"] == pytest.approx(0.25)
    last = {r["arm"]: r for r in res["series"]["iterations"] if r["iteration"] == 19}
    assert (last["primary/all_data_no_mde"]["nonfinite_dropped"], last["primary/all_data_no_mde"]["nonfinite_skipped"],
            last["primary/focus"]["nonfinite_dropped"]) == (8.0, 6.0, 0.0)
    assert "| 8.0 / 6.0 |" in text and "diverged examples / skipped steps" in text
    # per seed: success after each evaluated iteration, the fix's counts (from which iteration), held-out error
    no_mde = next(r for r in res["per_seed"] if r["arm"] == "primary/all_data_no_mde" and r["seed"] == 200)
    assert no_mde["success"] == {"0": 0.5, "6": 0.5, "13": 0.5, "19": 0.5}  # e < 12 of 24 (JSON keys)
    assert (no_mde["nonfinite_dropped"], no_mde["nonfinite_skipped"], no_mde["first_iteration_left_out_or_skipped"]) == (8, 6, 19)
    assert "| primary/all_data_no_mde | 200 | 0.50 | 0.50 | 0.50 | 0.50 | 8 / 6 (from 19) | 0.031 / 0.300 |" in text
    assert "| primary/focus | 204 | 0.25 | 0.25 | 0.25 | 1.00 | 0 / 0 | 0.031 / 0.300 |" in text
    for name in V3_FIGURES:
        assert (out / name).stat().st_size > 10_000, name
    # compare: beside the committed v2 rope study (read from this checkout's docs/results)
    v2 = COMMITTED_RESULTS / "online_rope_v2" / "study.json"
    side = tmp_path / "v2_v3.md"
    assert s.main(["compare", "--v2", str(v2), "--v3", str(out / "study.json"), "--out", str(side)]) == 0
    rows = side.read_text().splitlines()
    assert "| figure | method | v2 (after iteration 7) | v3 (after iteration 19) |" in rows
    success_focus = next(r for r in rows if r.startswith("| success | FOCUS |"))
    assert success_focus.startswith("| success | FOCUS | 0.01 [") and success_focus.endswith("| 1.00 [1.00, 1.00] |")
    contact = next(r for r in rows if r.startswith("| online transitions in contact") and "| FOCUS |" in r)
    assert contact.endswith("| 0.39 | 0.25 [0.25, 0.25] |")  # v3: 1 of 4 transitions per synthetic episode
    assert "| pre-registered decision | | not confirmed (the rule did not pass) | holds |" in rows
    vs_all_data = next(r for r in rows if r.startswith("| FOCUS vs AllData: "))
    assert "| -0.01 [-0.06, 0.04], 1 / 2, Holm p 1 |" in vs_all_data and ", 90 / 0, Holm p " in vs_all_data
    assert s.main(["compare", "--v2", str(v2), "--v3", str(out / "study.json"), "--out", str(side)]) == 2
    # the other domain's arms: refused, not a table of n/a
    assert s.main(["compare", "--v2", str(v2), "--v3", str(out / "study.json"), "--domain", "water",
                   "--out", str(tmp_path / "w.md")]) == 2 and not (tmp_path / "w.md").exists()
    assert s.main(["compare", "--v2", str(tmp_path / "none.json"), "--v3", str(out / "study.json"),
                   "--out", str(tmp_path / "x.md")]) == 2 and not (tmp_path / "x.md").exists()
    # A baseline as good as FOCUS: the claim does not hold (the rule itself, without figures).
    for seed in s.V3_SEEDS:
        s.write_digest(s.v3_digest_path(tmp_path, "primary", "all_data_no_mde", seed),
                       _synthetic_digest("primary", "all_data_no_mde", seed, success["focus"]))

    def decide():
        arms, _ = s.v3_arms(s.load_digests(tmp_path, "rope"))
        return s.v3_decision(arms, s.v3_tests(arms, "rope"), "rope")

    assert decide() == (True, False)
    # One run missing: interim, no decision.
    s.v3_digest_path(tmp_path, "primary", "all_data", 204).unlink()
    assert decide() == (False, None)
    # ... also when its digest lacks evaluation episodes (an unfinished evaluation is not counted)
    d = _synthetic_digest("primary", "all_data", 204, success["all_data"])
    d["evaluation"] = d["evaluation"][:-1]
    s.write_digest(s.v3_digest_path(tmp_path, "primary", "all_data", 204), d)
    arms, missing = s.v3_arms(s.load_digests(tmp_path, "rope"))
    assert missing == ["primary/all_data_seed204 (95/96 evaluation episodes)"] and decide() == (False, None)


def test_a_failed_v3_run_is_one_line_in_the_log_and_the_study_goes_on(tmp_path, monkeypatch):
    import focus_drake.runs.sweep as sweep

    study = _study()

    def broken(*args, **kwargs):
        raise RuntimeError("training stopped: the loss is inf\nTraceback-like second line")

    monkeypatch.setattr(sweep, "run_one", broken)
    job = {"run_dir": str(tmp_path / "primary" / "focus_seed200"), "config": {}, "eval_episodes": 1,
           "eval_plan_limit_s": 1.0, "eval_iterations": [0], "tier": "primary", "heldout": None,
           "digest": str(tmp_path / "digest.json.gz")}
    run_dir, seconds, error = study._job_v3(job)
    assert error == "RuntimeError: training stopped: the loss is inf" and seconds >= 0
    assert not (tmp_path / "digest.json.gz").exists()
    log = tmp_path / "study_log.jsonl"
    line = study.log_v3_result(log, run_dir, seconds, error)
    assert line.startswith(f"online_study: run {run_dir} failed after ") and line.endswith(error)
    assert "\n" not in line
    assert study.log_v3_result(log, run_dir, 60.0, None) is None  # a finished run prints nothing
    entries = [json.loads(x) for x in log.read_text().splitlines()]
    assert entries[0]["failed"] == error and "finished" not in entries[0]
    assert entries[1]["seconds"] == 60.0 and "failed" not in entries[1]


def test_v3_water_report_and_comparison_with_v2(tmp_path, capsys):
    """The water tier's report from digests: its own primary pair and decision (no "AllData
    never finds paths", a rope reading), its figures, and the side-by-side table with the
    committed v2 water study."""
    import json

    s = _study()
    success = {"focus": lambda it, e: e < 12, "all_data": lambda it, e: e < 12,
               "all_data_no_mde": lambda it, e: e < 6}
    _write_tier(s, tmp_path, "water", success)
    out = tmp_path / "water_report"
    assert s.main(["report", "--study", "v3", "--digests", str(tmp_path), "--domain", "water", "--out", str(out)]) == 0
    res = json.loads((out / "study.json").read_text())
    assert res["domain"] == "water" and sorted(res["arms"]) == ["water/all_data", "water/all_data_no_mde", "water/focus"]
    prim = {t["comparison"]: t for t in res["tests"] if t["primary"]}
    assert set(prim) == {"FOCUS vs AllData", "FOCUS vs AllDataNoMDE"}
    assert (prim["FOCUS vs AllData"]["a_only"], prim["FOCUS vs AllData"]["b_only"]) == (0, 0)
    assert prim["FOCUS vs AllDataNoMDE"]["a_only"] == 30 and prim["FOCUS vs AllDataNoMDE"]["b_only"] == 0
    # FOCUS ties AllData: the claim does not hold in this domain
    assert res["tier_complete"] and res["decision_holds"] is False
    assert res["all_data_episodes_with_a_path_at_last"] is None
    text = (out / "study.md").read_text()
    assert "online study v3, water (target_watering)" in text and "AllData never finds paths" not in text
    assert "on the complete water tier" in text and "the paper's claim is **not confirmed** here (the rule did not pass)" in text
    assert "| water/all_data_no_mde | 200 | 0.25 | 0.25 | 0.25 | 0.25 | 8 / 6 (from 19) |" in text
    for name in V3_FIGURES:
        assert (out / name).stat().st_size > 10_000, name
    v2 = COMMITTED_RESULTS / "online_water_v2" / "study.json"
    side = tmp_path / "water_v2_v3.md"
    assert s.main(["compare", "--v2", str(v2), "--v3", str(out / "study.json"), "--domain", "water",
                   "--out", str(side)]) == 0
    rows = side.read_text().splitlines()
    assert rows[0] == "# The v2 and v3 online studies side by side (water)"
    no_mde = next(r for r in rows if r.startswith("| success | AllDataNoMDE |"))
    assert no_mde.startswith("| success | AllDataNoMDE | 0.57 [") and "| 0.25 [" in no_mde  # v2's, then v3's 6 of 24
    assert "| pre-registered decision | | not confirmed (the rule did not pass) | not confirmed (the rule did not pass) |" in rows
    # the rope's study.json is not the water's
    assert s.main(["compare", "--v2", str(v2), "--v3", str(out / "study.json"), "--domain", "rope",
                   "--out", str(tmp_path / "x.md")]) == 2 and not (tmp_path / "x.md").exists()
    capsys.readouterr()
    # swapped files, an --out that is a file, v2's --heldout given to v3: one line each, nothing written
    assert s.main(["compare", "--v2", str(out / "study.json"), "--v3", str(v2), "--domain", "water",
                   "--out", str(tmp_path / "x.md")]) == 2 and not (tmp_path / "x.md").exists()
    assert capsys.readouterr().err.strip() == (f"online_study compare: --v2: {out / 'study.json'} is a v3 report's "
                                               "study.json ('study': 'v3'); are --v2 and --v3 swapped?")
    assert s.main(["compare", "--v2", str(v2), "--v3", str(v2), "--domain", "water", "--out", str(tmp_path / "x.md")]) == 2
    assert capsys.readouterr().err.strip() == (f"online_study compare: --v3: {v2} is not a v3 report's study.json "
                                               "(no 'study': 'v3'); are --v2 and --v3 swapped?")
    report = ["report", "--study", "v3", "--digests", str(tmp_path), "--domain", "water"]
    assert s.main([*report, "--out", str(side)]) == 2
    assert capsys.readouterr().err.strip() == (f"online_study report: --out: {side} is a file; give a folder (the "
                                               "report writes study.md, study.json and its figures there)")
    assert s.main([*report, "--out", str(tmp_path / "r2"), "--heldout", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == ("online_study report: --heldout: v2 only (a v3 digest holds its run's "
                                               "held-out errors)")
    assert not (tmp_path / "r2").exists() and side.read_text().splitlines() == rows
    assert s.main([*report, "--out", str(out)]) == 0  # again, in place: said on stderr
    assert capsys.readouterr().err.strip() == (f"online_study report: wrote study.md, study.json and the figures to "
                                               f"{out} (files of the same names are replaced)")


def _write_records(run_dir, iterations, episodes, evaluation, outcome=True):
    """A v3 run folder in the making: config.json and records with the fields ``status``
    reads (and ``outcome`` as their success, which it must not read). ``episodes``: per
    iteration, the episodes written (27 = the water tier's whole iteration); ``evaluation``:
    per evaluated iteration, the episodes written."""
    for sub in ("iterations", "episodes", "evaluation"):
        (run_dir / sub).mkdir(parents=True)
    (run_dir / "config.json").write_text("{}")
    for i in range(iterations):
        (run_dir / "iterations" / f"iteration_{i:03d}.json").write_text(json.dumps({"iteration": i, "seconds": 3.0}))
    k = 0
    for i, n in enumerate(episodes):
        for _ in range(n):
            (run_dir / "episodes" / f"episode_{k:06d}.json").write_text(
                json.dumps({"iteration": i, "episode_seconds": 2.0, "success": outcome}))
            k += 1
    for it, n in evaluation.items():
        for e in range(n):
            (run_dir / "evaluation" / f"eval_{it:03d}_{e:03d}.json").write_text(
                json.dumps({"iteration": it, "eval_episode": e, "episode_seconds": 0.5, "success": outcome,
                            "model_error": 0.1 if outcome else 9.0}))


def _status_study(s, top, outcome=True):
    """A v3 study in the making under ``top``: the rope tier digested (2 s fine-tune and 10
    episodes of 1 s per iteration, 24 s per evaluation), water/focus_seed200 digested, and three
    water runs started; every success is ``outcome``. Returns (root, digests)."""
    root, digests = top / "study", top / "digests"

    def timed(tier, method, seed):
        d = _synthetic_digest(tier, method, seed, lambda it, e: outcome)
        for r in d["episodes"] + d["evaluation"]:
            r["episode_seconds"] = 1.0
            r["model_error"] = 0.1 if outcome else 9.0
        d.update(commit="953bc5a70d3c5cd6fe78c11b9be2cc9f5e89eb43", dirty=False, check_run_folder="passed")
        return d

    for seed in s.V3_SEEDS:
        for method in s.METHODS:
            s.write_digest(s.v3_digest_path(digests, "primary", method, seed), timed("primary", method, seed))
    s.write_digest(s.v3_digest_path(digests, "water", "focus", 200), timed("water", "focus", 200))
    # all_data: 5 iterations of 3 + 27 x 2 = 57 s, 10 episodes into its sixth
    _write_records(root / "water" / "all_data_seed200", 5, [27] * 5 + [10], {}, outcome)
    # all_data_no_mde: 20 iterations of 57 s; evaluation after 0 complete (12 s), after 6 begun
    _write_records(root / "water" / "all_data_no_mde_seed200", 20, [27] * 20, {0: 24, 6: 6}, outcome)
    _write_records(root / "water" / "focus_seed201", 3, [27] * 4, {}, outcome)  # its fourth iteration's episodes done
    return root, digests


def _status(s, capsys, *args):
    code = s.main(["status", "--study", "v3", *args])
    out = capsys.readouterr()
    return code, out.out.splitlines(), out.err


def test_v3_status_counts_runs_and_paces_the_work_left(tmp_path, capsys):
    """``status``: per tier the runs done (digest), started (folder) and to start, where each
    started run is, and the work left at the recorded pace: the same method's seconds at the
    same iteration where recorded, else the tier's, else (a tier nobody ran) its domain's
    other tier's; the wall time waits for each tier to finish."""
    s = _study()
    root, digests = _status_study(s, tmp_path)
    code, lines, _ = _status(s, capsys, "--root", str(root), "--digests", str(digests))
    assert code == 0
    # water left, at the same method's pace where recorded, else the tier's (focus iterations 0-2:
    # (12 + 57) / 2; all_data iterations 5-19: (12 + 57) / 2; evaluation after 0: (24 + 12) / 2):
    # all_data_seed200 15 x 34.5 + 18 + 3 x 24, all_data_no_mde_seed200 3 x 24, focus_seed201 17 x 12 + 96;
    # to start: focus 3 x (3 x 34.5 + 17 x 12 + 96), all_data 4 x (5 x 57 + 15 x 34.5 + 90),
    # all_data_no_mde 4 x (20 x 57 + 12 + 72): 10,656 s; closed_loop 15 x 336, dmax_gamma 10 x 336.
    # Wall: each tier's half (no run of a tier is longer): 5,328 + 2,520 + 1,680 s.
    paced = "(at the primary tier's pace where this tier has no record; a variant need not keep it)"
    whole = "whole (run-folder check passed, clean checkout, every iteration, episode and evaluation episode)"
    assert lines == [
        f"online study v3 in {root} (digests in {digests}): 16 of 55 runs done",
        "  primary (rope): 15/15 done, 0 started, 0 to start",
        f"    digests: 15 of 15 {whole}; at 953bc5a",
        "  water (water): 1/15 done, 3 started, 11 to start; work left about 3.0 h of one worker",
        f"    digests: 0 of 1 {whole}; at 953bc5a",
        "    focus_seed200: digest: 200 of 540 episodes",  # the hand-made digest has 10 an iteration
        "    all_data_seed200: in iteration 5 (0-19), 10 of 27 episodes",
        "    all_data_no_mde_seed200: evaluating: 30 of 96 episodes",
        "    focus_seed201: in iteration 3 (0-19), its 27 episodes done: fine-tuning",
        f"  closed_loop (rope): 0/15 done, 0 started, 15 to start; work left about 1.4 h of one worker {paced}",
        f"  dmax_gamma (rope): 0/10 done, 0 started, 10 to start; work left about 0.9 h of one worker {paced}",
        "work left: about 5.3 h of one worker, 2.6 h of wall time with 2 workers (tiers one after the other); "
        "recorded seconds at the load they ran under, a started iteration counted as left in full"]
    # From the digests alone (a fresh clone: no study folder): the runs done; the three started
    # water runs count as to start, and no run folder is read (the path guard would name it).
    code, lines, _ = _status(s, capsys, "--digests", str(digests), "--tiers", "primary,water")
    assert code == 0
    assert lines[0] == (f"online study v3 from the digests in {digests} alone (no --root: runs in progress "
                        "count as to start): 16 of 55 runs done")
    assert lines[1:4] == ["  primary (rope): 15/15 done, 0 started, 0 to start", f"    digests: 15 of 15 {whole}; at 953bc5a",
                          lines[3]] and lines[3].startswith("  water (water): 1/15 done, 0 started, 14 to start; work left about ")
    # a digest from a dirty checkout whose folder check did not pass, one from another commit
    for seed, change in ((203, {"dirty": True, "check_run_folder": None}), (204, {"commit": "7230c11" + "0" * 33})):
        path = s.v3_digest_path(digests, "primary", "focus", seed)
        s.write_digest(path, {**s.read_digest(path), **change})
    code, lines, _ = _status(s, capsys, "--root", str(root), "--digests", str(digests), "--tiers", "primary")
    assert lines[2:] == [f"    digests: 14 of 15 {whole}; at 7230c11, 953bc5a",
                         "    focus_seed203: digest: check_run_folder None; not from a clean checkout"]
    # one tier asked for: its pace still comes from the primary tier; one worker: the whole 1.4 h
    code, lines, _ = _status(s, capsys, "--root", str(root), "--digests", str(digests), "--tiers", "closed_loop",
                             "--parallel", "1")
    assert lines[1:] == [f"  closed_loop (rope): 0/15 done, 0 started, 15 to start; work left about 1.4 h of one "
                         f"worker {paced}", "work left: about 1.4 h of one worker, 1.4 h of wall time with 1 workers "
                         "(tiers one after the other); recorded seconds at the load they ran under, a started "
                         "iteration counted as left in full"]
    # a run that has finished but has no digest (being digested, its digest failed, or another --digests)
    s.v3_digest_path(digests, "water", "focus", 200).rename(tmp_path / "elsewhere.json.gz")
    _write_records(root / "water" / "focus_seed200", 20, [27] * 20, {k: 24 for k in s.V3_EVAL_ITERATIONS})
    code, lines, _ = _status(s, capsys, "--root", str(root), "--digests", str(digests), "--tiers", "water")
    assert code == 0
    # every water iteration is now 57 s and every evaluation 12 s: 903 + 36 + 1,017 + 11 x 1,188 s
    assert lines[1] == ("  water (water): 0/15 done, 1 finished without a digest, 3 started, 11 to start; "
                        "work left about 4.2 h of one worker")
    assert "    focus_seed200: finished, no digest in --digests" in lines
    assert lines[-2] == (f"1 run(s) finished without a digest in {digests}: being digested now, or their digest "
                         f"failed ({root / 'study_log.jsonl'} says), or --digests is not the folder the study "
                         "writes to")
    # without any complete evaluation after 6, 13 or 19 in the tier: no figure, and no total
    shutil.rmtree(root / "water" / "focus_seed200")
    code, lines, _ = _status(s, capsys, "--root", str(root), "--digests", str(digests), "--tiers", "water")
    assert lines[1] == "  water (water): 0/15 done, 3 started, 12 to start; work left: not enough recorded yet to say"
    assert len(lines) == 5  # the three started runs, and no total without a figure


def test_v3_status_reads_no_outcome(tmp_path, capsys):
    """Two studies that differ only in their outcomes (success, model error) give the same
    status, word for word."""
    s = _study()
    outs = []
    for outcome in (True, False):
        root, digests = _status_study(s, tmp_path / str(outcome), outcome)
        code, lines, _ = _status(s, capsys, "--root", str(root), "--digests", str(digests))
        assert code == 0
        outs.append([line.replace(str(tmp_path / str(outcome)), "TOP") for line in lines])
    assert outs[0] == outs[1] and len(outs[0]) == 12


def test_v3_status_bad_input_is_one_line(tmp_path, capsys):
    """Every bad flag, folder, digest or record: one line naming it, exit 2, nothing written."""
    s = _study()
    root, digests = _status_study(s, tmp_path)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    ok = ["--root", str(root), "--digests", str(digests)]
    for args, line in [
        (["--root", str(tmp_path / "nowhere"), "--digests", str(digests)],
         f"online_study status: --root: no study folder {tmp_path / 'nowhere'}"),
        (["--root", str(root / "water"), "--digests", str(digests)],
         f"online_study status: --root: {root / 'water'} holds no v3 study (no tier folder "
         "primary/water/closed_loop/dmax_gamma, no study_log.jsonl): give the --root the study runs with"),
        (["--root", str(root)],
         f"online_study status: --digests: no folder {root / 'digests'} (give the --digests the study runs with)"),
        ([*ok, "--tiers", "water,wet"],
         "online_study status: --tiers: unknown ['wet']; v3 tiers: ['primary', 'water', 'closed_loop', 'dmax_gamma']"),
        ([*ok, "--tiers", ","],
         "online_study status: --tiers: no tier named in ','; v3 tiers: ['primary', 'water', 'closed_loop', 'dmax_gamma']"),
        ([*ok, "--parallel", "0"], "online_study status: --parallel must be >= 1"),
        ([], "online_study status: give --root (the study folder given to run), --digests (the committed digests, "
             "e.g. docs/results: the runs done only), or both"),
    ]:
        code, lines, err = _status(s, capsys, *args)
        assert (code, lines, err.strip()) == (2, [], line)
    # a digest that is not one (a truncated copy), a record without its iteration
    digest = s.v3_digest_path(digests, "primary", "focus", 203)
    good = digest.read_bytes()
    digest.write_bytes(good[:100])
    code, lines, err = _status(s, capsys, *ok)
    assert code == 2 and lines == [] and err.startswith(f"online_study status: {digest}: not a readable v3 digest (")
    assert len(err.strip().splitlines()) == 1
    digest.write_bytes(good)
    record = root / "water" / "focus_seed201" / "iterations" / "iteration_001.json"
    record.write_text(json.dumps({"seconds": 3.0}))
    code, lines, err = _status(s, capsys, *ok)
    assert (code, err.strip()) == (2, f"online_study status: {record}: a record without an integer 'iteration' "
                                      "(not what focus-drake wrote); restore it, or remove the run")
    record.write_text("{trunc")
    code, lines, err = _status(s, capsys, *ok)
    assert code == 2 and err.strip().startswith(f"online_study status: corrupt iteration record {record}:")
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before


def test_the_figures_name_the_arms_as_the_paper():
    s = _study()
    assert s.arm_label("primary/all_data_no_mde") == "AllDataNoMDE"
    assert s.arm_label("water/focus") == "FOCUS"
    assert s.arm_label("closed_loop/all_data") == "AllData, closed loop"
    assert s.arm_label("dmax_gamma/focus") == "FOCUS, d_max = gamma"
