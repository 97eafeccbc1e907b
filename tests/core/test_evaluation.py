"""Metric and CI code on hand-made results."""

import numpy as np
import pytest

from focus_drake.runs.stats import bootstrap_ci, fisher_greater, mcnemar_exact, episode_summary, plot_online_results, read_csv, summarize, write_csv
from focus_drake.runs.online.config import OnlineConfig
from focus_drake.runs.sweep import parse_iterations, parse_seeds, sweep_jobs


def test_bootstrap_ci_brackets_the_mean_and_shrinks_with_data():
    rng = np.random.default_rng(0)
    small = rng.normal(1.0, 1.0, 20)
    large = rng.normal(1.0, 1.0, 2000)
    m, lo, hi = bootstrap_ci(small)
    assert lo < m < hi and m == pytest.approx(small.mean())
    m2, lo2, hi2 = bootstrap_ci(large)
    assert (hi2 - lo2) < (hi - lo) / 5
    # The 95 % interval of a normal mean is about +-1.96 sigma / sqrt(n).
    assert hi2 - lo2 == pytest.approx(2 * 1.96 / np.sqrt(2000), rel=0.15)
    assert bootstrap_ci([3.0]) == (3.0, 3.0, 3.0)
    assert all(np.isnan(bootstrap_ci([])))
    assert bootstrap_ci([1.0, np.nan, 3.0])[0] == 2.0


def test_episode_summary_by_hand():
    rows = [
        {"success": True, "plans": 1, "plans_reaching_goal": 1, "model_error": 0.01, "data_used": 10},
        {"success": False, "plans": 3, "plans_reaching_goal": 1, "model_error": 0.03, "data_used": 10},
        {"success": False, "plans": 2, "plans_reaching_goal": 0, "model_error": 0.05, "data_used": 10},
        {"success": True, "plans": 2, "plans_reaching_goal": 0, "model_error": 0.01, "data_used": 10},
    ]
    s = episode_summary(rows)
    assert s["success"] == 0.5
    assert s["plan_reaches_goal"] == pytest.approx(2 / 8)
    assert s["success_given_plan"] == 0.5  # episodes 0 and 1 had a plan to the goal; 0 succeeded
    assert s["model_error"] == pytest.approx(0.025)


def test_summarize_over_seeds_and_plot(tmp_path):
    rows = []
    for method, p in (("focus", 0.8), ("all_data", 0.2)):
        for seed in range(4):
            for it in range(3):
                for e in range(5):
                    ok = (seed + e + it) % 5 < p * 5
                    rows.append({"method": method, "seed": seed, "iteration": it, "success": ok,
                                 "plans": 1, "plans_reaching_goal": int(ok), "model_error": 0.1, "data_used": 50 * it})
    table = summarize(rows)
    assert len(table) == 6
    focus = [r for r in table if r["method"] == "focus"]
    assert all(r["units"] == 4 and r["episodes"] == 20 for r in table)
    assert all(r["success"] == pytest.approx(0.8) for r in focus)
    assert all(r["success_low"] <= r["success"] <= r["success_high"] for r in table)
    path = write_csv(table, tmp_path / "t.csv")
    back = read_csv(path)
    assert back[0]["iteration"] == table[0]["iteration"] and isinstance(back[0]["success"], float)
    fig = plot_online_results(table, tmp_path / "fig.png")
    assert fig.stat().st_size > 10000


def test_a_single_iteration_is_drawn_as_points_over_one_integer_tick(tmp_path, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures = []
    monkeypatch.setattr(plt, "close", figures.append)  # keep the figure to look at it
    rows = [{"method": m, "seed": s, "iteration": 2, "success": (s + k) % 2 == 0, "plans": 1,
             "plans_reaching_goal": 1, "model_error": 0.1, "data_used": 40}
            for m in ("focus", "all_data") for s in range(3) for k in range(2)]
    plot_online_results(summarize(rows), tmp_path / "one.png")
    (fig,) = figures
    for ax in fig.axes:
        assert list(ax.get_xticks()) == [2.0] and ax.get_xlim() == (1.0, 3.0)
        assert [t.get_text() for t in ax.get_xticklabels()] == ["2"]
        kinds = {type(c).__name__ for c in ax.collections}
        assert "LineCollection" in kinds and not any("Poly" in k for k in kinds)  # whiskers, no band
        markers = [line for line in ax.lines if line.get_marker() == "o"]
        assert len(markers) == 2  # one point per method, side by side
        assert markers[0].get_xdata()[0] != markers[1].get_xdata()[0]
    # Three iterations, but success given a plan reached the goal is defined at iteration 1 only
    # (no plan reached it at 0 and 2): that panel shows one point with whiskers, not a lone dot.
    rows = [{"method": "focus", "seed": s, "iteration": it, "success": False, "plans": 1,
             "plans_reaching_goal": int(it == 1), "model_error": 0.1, "data_used": 40}
            for it in range(3) for s in range(3)]
    table = summarize(rows)
    assert [np.isfinite(r["success_given_plan"]) for r in table] == [False, True, False]
    figures.clear()
    plot_online_results(table, tmp_path / "three.png")
    success, given_plan, reached = figures[0].axes
    assert "LineCollection" in {type(c).__name__ for c in given_plan.collections}
    assert [line.get_xdata()[0] for line in given_plan.lines if line.get_marker() == "o"] == [1.0]
    assert len(success.lines[0].get_xdata()) == 3  # a line over the three iterations
    # Two methods whose metric is defined at iteration 1 only: two points side by side, neither
    # hidden behind the other; their lines elsewhere are not shifted.
    rows = [{**r, "method": m} for r in rows for m in ("focus", "all_data")]
    figures.clear()
    plot_online_results(summarize(rows), tmp_path / "two.png")
    success, given_plan, reached = figures[0].axes
    xs = sorted(line.get_xdata()[0] for line in given_plan.lines if line.get_marker() == "o")
    assert len(xs) == 2 and xs[0] < 1.0 < xs[1] and xs[1] - xs[0] == pytest.approx(0.12)
    assert [list(line.get_xdata()) for line in success.lines] == [[0.0, 1.0, 2.0]] * 2


def test_parse_iterations_and_seed_major_jobs(tmp_path):
    assert parse_iterations(None) is None and parse_iterations("all") is None
    assert parse_iterations("7,0,3") == [0, 3, 7]
    assert parse_iterations("0-2,2") == [0, 1, 2]
    base = OnlineConfig(pretrained="model.pt")
    jobs = sweep_jobs(tmp_path, base, ["focus", "all_data"], [0, 1], eval_iterations=[0, 3])
    # A sweep stopped early has every method of its first seed.
    assert [(j[1]["method"], j[1]["seed"]) for j in jobs] == [("focus", 0), ("all_data", 0), ("focus", 1), ("all_data", 1)]
    assert jobs[1][0] == str(tmp_path / "all_data_seed0") and jobs[0][4] == [0, 3]
    with pytest.raises(ValueError, match="method"):
        sweep_jobs(tmp_path, base, ["focsu"], [0])
    # two runs would write one folder: a method or a seed listed twice is refused (the API too)
    with pytest.raises(ValueError, match="^methods: focus listed twice$"):
        sweep_jobs(tmp_path, base, ["focus", "all_data", "focus"], [0])
    with pytest.raises(ValueError, match="^seeds: 1 listed twice$"):
        sweep_jobs(tmp_path, base, ["focus"], [0, 1, 2, 1])
    # ...and sweep() refuses it before it makes its root
    from focus_drake.runs.sweep import sweep

    with pytest.raises(ValueError, match="^methods: focus listed twice$"):
        sweep(tmp_path / "root", base, ["focus", "focus"], [0], progress=False)
    assert not (tmp_path / "root").exists()


def test_parse_seeds():
    assert parse_seeds("0-3") == [0, 1, 2, 3]
    assert parse_seeds("2-4,7") == [2, 3, 4, 7]
    with pytest.raises(ValueError):
        parse_seeds("")


def test_paired_success_tests_by_hand():
    a = [True] * 5 + [False]
    b = [False] * 6
    assert mcnemar_exact(a, b) == pytest.approx(2 * 0.5 ** 5)  # 5 discordant pairs, all one way
    assert mcnemar_exact(b, a) == pytest.approx(2 * 0.5 ** 5)
    assert mcnemar_exact(a, a) == 1.0  # no discordant pair
    # Hypergeometric tail: 5 of 12 successes, all 5 in a's 6 draws: C(7,1) / C(12,6) = 7 / 924.
    assert fisher_greater(a, b) == pytest.approx(7 / 924)
    assert fisher_greater(b, a) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="equal lengths"):
        mcnemar_exact(a, b[:3])


def test_two_level_bootstrap_ci_resamples_seeds_then_episodes():
    from focus_drake.runs.stats import two_level_bootstrap_ci

    # Two seeds that disagree completely: the CI spans both (seeds are resampled).
    mean, lo, hi = two_level_bootstrap_ci({0: [1.0] * 10, 1: [0.0] * 10}, samples=2000)
    assert mean == 0.5 and lo == 0.0 and hi == 1.0
    # One seed: only the episodes vary; NaNs and empty seeds are dropped.
    mean, lo, hi = two_level_bootstrap_ci({0: [1, 0, 1, 0, np.nan], 1: []}, samples=2000)
    assert mean == 0.5 and 0.0 <= lo < 0.5 < hi <= 1.0
    assert all(np.isnan(two_level_bootstrap_ci({0: [np.nan]})))
    # Deterministic for a seed, different for another.
    data = {0: [0.1, 0.5, 0.2], 1: [0.3, 0.9], 2: [0.4]}
    assert two_level_bootstrap_ci(data, samples=300) == two_level_bootstrap_ci(data, samples=300)
    assert two_level_bootstrap_ci(data, samples=300) != two_level_bootstrap_ci(data, samples=300, seed=1)


def test_episode_metrics_holm_discordant_and_formatting():
    from focus_drake.runs.stats import discordant_pairs, episode_metrics, fmt, fmt_p, holm

    m = episode_metrics({"success": True, "plans": 4, "plans_reaching_goal": 1, "model_error": None})
    assert m["success"] == 1.0 and m["reach"] == 0.25 and m["given"] == 1.0
    assert np.isnan(m["model_error"]) and np.isnan(m["planning_seconds"]) and m["data_used"] == 0.0
    none = episode_metrics({"success": False, "plans": 0})
    assert none["reach"] == 0.0 and "given" not in none
    assert discordant_pairs([True, True, False, False], [True, False, True, False]) == (1, 1)
    assert discordant_pairs([True, True], [False, False]) == (2, 0)
    with pytest.raises(ValueError):
        discordant_pairs([True], [])
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert fmt(0.123) == "0.12" and fmt(float("nan")) == "-" and fmt(None, missing="nan") == "nan"
    assert fmt(3.14159, 3) == "3.142" and fmt(12, 0) == "12"
    assert fmt_p(0.0123) == "0.012" and fmt_p(3e-7) == "3.0e-07" and fmt_p(float("nan")) == "-"


def test_sweep_refuses_eval_iterations_beyond_its_runs_before_anything_runs(tmp_path, monkeypatch):
    """The Python API checks what the CLI checks (same message), before any run starts: an
    iteration the runs will not fine-tune would otherwise fail at evaluation after every run."""
    from focus_drake.errors import InputError
    from focus_drake.runs import sweep as sweep_module

    def no_jobs(*args, **kwargs):
        raise AssertionError("the sweep started")

    monkeypatch.setattr(sweep_module, "sweep_jobs", no_jobs)
    base = OnlineConfig(pretrained="model.pt", iterations=3)
    with pytest.raises(InputError, match=r"^--eval-iterations: 9 beyond the runs' 3 iterations "
                                         r"\(0\.\.2\)$"):
        sweep_module.sweep(tmp_path / "s", base, ["focus"], [0], progress=False,
                           eval_iterations=[0, 9])
    assert not (tmp_path / "s").exists()


def test_two_level_bootstrap_ci_matches_the_per_sample_procedure():
    """The vectorised two-level bootstrap draws the distribution the per-sample loop it replaced
    draws (groups with replacement, then values within each drawn group): same CI up to Monte
    Carlo noise, on groups of unequal sizes."""
    from focus_drake.runs.stats import two_level_bootstrap_ci

    gen = np.random.default_rng(5)
    data = {s: gen.normal(s * 0.3, 1.0, size=n) for s, n in enumerate((24, 10, 40, 3, 24))}
    rng = np.random.default_rng(1)
    arrays = list(data.values())
    stats = []
    for _ in range(20000):
        picks = rng.integers(0, len(arrays), len(arrays))
        stats.append(np.mean(np.concatenate([arrays[k][rng.integers(0, arrays[k].size, arrays[k].size)] for k in picks])))
    ref_lo, ref_hi = np.percentile(stats, [2.5, 97.5])
    mean, lo, hi = two_level_bootstrap_ci(data, samples=20000)
    assert mean == pytest.approx(np.mean(np.concatenate(arrays)))
    assert lo == pytest.approx(ref_lo, abs=0.03) and hi == pytest.approx(ref_hi, abs=0.03)
    assert hi - lo > 0.3  # the seeds' means differ: the CI is wide, not the episodes' alone
