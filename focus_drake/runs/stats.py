"""Metrics, bootstrap confidence intervals and the online-learning figures (pure numpy).

Per episode the online loop and the evaluation record: ``success`` (the goal test holds at the
end), ``plans`` and ``plans_reaching_goal`` (how many of the episode's plans reached the goal
in the model), ``model_error`` (mean one-step model error along the executed actions) and the
amount of target data the models had been trained on (``data_used``).

Figure 4 of the paper shows, over the iterations of online learning, (1) the success rate,
(2) the success rate given that the plan reaches the goal and (3) the percentage of plans that
reach the goal, each with the 95 % bootstrap CI of the mean (seaborn's method: resample the
units with replacement, take the percentile interval of the resampled means).

The one implementation of each statistic the command line and the experiments scripts
(``experiments/online_report.py``, ``experiments/online_study.py``) report:

==============================  ===============================================================
:func:`bootstrap_ci`            mean and percentile CI, resampling values (one level)
:func:`two_level_bootstrap_ci`  the same for grouped values: resample groups (seeds), then the
                                values (episodes) within each drawn group
:func:`episode_metrics`         one episode row's Fig. 4 values (success, plans reaching the
                                goal, success given such a plan, model error, data, timings)
:func:`episode_summary`         those metrics of a set of episode rows
:func:`discordant_pairs`        (a only, b only) counts of paired binary outcomes
:func:`mcnemar_exact`           the exact two-sided McNemar test on them
:func:`holm`                    Holm-Bonferroni adjusted p-values
:func:`fmt`, :func:`fmt_p`      numbers and p-values in report tables
==============================  ===============================================================
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from focus_drake.data import save_figure


def bootstrap_ci(values, level: float = 0.95, samples: int = 10000, seed: int = 0):
    """(mean, low, high): the mean of ``values`` and its percentile bootstrap CI.

    NaNs are dropped; an empty input gives (nan, nan, nan); a single value gives a zero-width
    interval.
    """
    x = np.asarray(values, dtype=float).ravel()
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float("nan"), float("nan"), float("nan")
    if x.size == 1:
        return float(x[0]), float(x[0]), float(x[0])
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, size=(samples, x.size))
    means = x[idx].mean(axis=1)
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    return float(x.mean()), float(lo), float(hi)


def finite_mean(values) -> float:
    """Mean of the finite values, NaN if there are none (episodes that executed nothing have no
    model error)."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else float("nan")


def two_level_bootstrap_ci(per_group: dict, samples: int = 10000, seed: int = 0):
    """(mean, low, high) of the pooled mean of grouped values (``{seed: [values]}``) with its
    95 % percentile CI: each bootstrap sample draws the groups with replacement, then the values
    within each drawn group. NaNs and empty groups are dropped; nothing left: (nan, nan, nan)."""
    keys = sorted(per_group)
    arrays = [np.asarray(per_group[k], float) for k in keys]
    arrays = [a[np.isfinite(a)] for a in arrays]
    arrays = [a for a in arrays if a.size]
    if not arrays:
        return float("nan"), float("nan"), float("nan")
    mean = float(np.mean(np.concatenate(arrays)))
    rng = np.random.default_rng(seed)
    # Vectorised over the samples (the loop is over the groups): slot j of sample i holds group
    # picks[i, j], whose values are redrawn with replacement; the sample's statistic is the mean of
    # all values its slots drew. (Before 23 Dec 2026 a Python loop over the samples drew the same
    # distribution from another random stream: recomputed CIs differ from older reports by
    # Monte Carlo noise only.)
    sizes = np.array([a.size for a in arrays])
    picks = rng.integers(0, len(arrays), size=(samples, len(arrays)))
    sums = np.zeros(picks.shape)
    for k, a in enumerate(arrays):
        slots = picks == k
        n = int(slots.sum())
        if n:
            sums[slots] = a[rng.integers(0, a.size, size=(n, a.size))].sum(axis=1)
    stats = sums.sum(axis=1) / sizes[picks].sum(axis=1)
    lo, hi = np.percentile(stats, [2.5, 97.5])
    return mean, float(lo), float(hi)


EPISODE_METRICS = ("success", "reach", "given", "model_error", "data_used", "planning_seconds",
                   "episode_seconds")


def episode_metrics(row: dict) -> dict:
    """The per-episode values of one episode row: ``success`` (0/1), ``reach`` (the share of its
    plans that reached the goal in the model; 0 without plans), ``given`` (its success if a plan
    reached the goal, else absent), ``model_error``, ``data_used``, ``planning_seconds`` and
    ``episode_seconds`` (NaN where not recorded)."""
    reaching = int(row.get("plans_reaching_goal", 0))
    out = {"success": float(bool(row["success"])),
           "reach": reaching / max(int(row.get("plans", 0)), 1)}
    if reaching > 0:
        out["given"] = float(bool(row["success"]))
    out["model_error"] = _number(row.get("model_error"))
    out["data_used"] = float(row.get("data_used", 0))
    out["planning_seconds"] = _number(row.get("planning_seconds"))
    out["episode_seconds"] = _number(row.get("episode_seconds"))
    return out


def _number(value) -> float:
    return float("nan") if value is None else float(value)


def episode_summary(rows: list[dict]) -> dict:
    """The Fig. 4 metrics of a set of episode rows (one group: a method and an iteration):
    success rate, the share of all plans that reached the goal, success given a plan reached
    it, mean finite model error, mean data used."""
    per = [episode_metrics(r) for r in rows]
    success = np.array([m["success"] for m in per], dtype=float)
    plans = np.array([int(r.get("plans", 0)) for r in rows], dtype=float)
    reaching = np.array([int(r.get("plans_reaching_goal", 0)) for r in rows], dtype=float)
    given = [m["given"] for m in per if "given" in m]
    out = {
        "episodes": len(rows),
        "success": float(success.mean()) if len(rows) else float("nan"),
        "plan_reaches_goal": float(reaching.sum() / plans.sum()) if plans.sum() else float("nan"),
        "success_given_plan": float(np.mean(given)) if given else float("nan"),
        "model_error": finite_mean([m["model_error"] for m in per]),
        "data_used": float(np.mean([m["data_used"] for m in per])) if rows else 0.0,
    }
    return out


def summarize(rows: list[dict], by=("method", "iteration"), unit: str = "seed") -> list[dict]:
    """Group episode rows by ``by``; per group the metric means over ``unit`` (seeds) with
    95 % bootstrap CIs. With one unit the CI is over episodes instead."""
    groups = defaultdict(list)
    for r in rows:
        groups[tuple(r[k] for k in by)].append(r)
    table = []
    for key in sorted(groups, key=lambda k: tuple(str(x) if not isinstance(x, (int, float)) else x for x in k)):
        group = groups[key]
        units = defaultdict(list)
        for r in group:
            units[r.get(unit, 0)].append(r)
        row = dict(zip(by, key))
        row["units"] = len(units)
        row["episodes"] = len(group)
        per_unit = [episode_summary(u) for u in units.values()]
        for metric in ("success", "plan_reaches_goal", "success_given_plan", "model_error", "data_used"):
            if len(units) > 1:
                values = [p[metric] for p in per_unit]
            else:  # one seed: the CI over episodes
                values = [episode_summary([r])[metric] for r in group] if metric != "plan_reaches_goal" \
                    else [r.get("plans_reaching_goal", 0) / r["plans"] for r in group if r.get("plans")]
            mean, lo, hi = bootstrap_ci(values)
            row[metric], row[f"{metric}_low"], row[f"{metric}_high"] = mean, lo, hi
        table.append(row)
    return table


def discordant_pairs(a: list[bool], b: list[bool]) -> tuple[int, int]:
    """(pairs where only a succeeded, pairs where only b succeeded) of paired binary outcomes."""
    if len(a) != len(b):
        raise ValueError(f"paired outcomes need equal lengths, got {len(a)} and {len(b)}")
    return (sum(1 for x, y in zip(a, b) if x and not y), sum(1 for x, y in zip(a, b) if y and not x))


def mcnemar_exact(a: list[bool], b: list[bool]) -> float:
    """Two-sided exact McNemar p-value for paired binary outcomes (a[i], b[i]: the same task
    and random stream): a binomial test on the discordant pairs."""
    from scipy.stats import binomtest

    if len(a) != len(b):
        raise ValueError(f"mcnemar_exact: paired outcomes need equal lengths, got {len(a)} and {len(b)}")
    n10, n01 = discordant_pairs(a, b)
    if n10 + n01 == 0:
        return 1.0
    return float(binomtest(n10, n10 + n01, 0.5).pvalue)


def holm(pvalues: list[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values, in the order given (monotone in the sorted order,
    capped at 1)."""
    order = np.argsort(pvalues)
    m = len(pvalues)
    adjusted = [0.0] * m
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * pvalues[i]))
        adjusted[i] = running
    return adjusted


def fmt(x, digits: int = 2, missing: str = "-") -> str:
    """A number for a report table with ``digits`` decimals; ``missing`` for None or a
    non-finite number."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return missing
    return f"{x:.{digits}f}"


def fmt_p(p: float, missing: str = "-") -> str:
    """A p-value: 2 significant digits, scientific below 1e-4."""
    if not math.isfinite(p):
        return missing
    return f"{p:.2g}" if p >= 1e-4 else f"{p:.1e}"


def fisher_greater(a: list[bool], b: list[bool]) -> float:
    """One-sided Fisher exact p-value that method a succeeds more often than b."""
    from scipy.stats import fisher_exact

    table = [[sum(a), len(a) - sum(a)], [sum(b), len(b) - sum(b)]]
    return float(fisher_exact(table, alternative="greater").pvalue)


def write_csv(rows: list[dict], path) -> Path:
    """Rows (dicts) to CSV, written atomically; the columns are the union of the keys."""
    from io import StringIO

    from focus_drake.data import atomic_write_bytes

    keys = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    buf = StringIO()
    writer = csv.DictWriter(buf, fieldnames=keys)
    writer.writeheader()
    for r in rows:
        writer.writerow(r)
    path = Path(path)
    atomic_write_bytes(path, buf.getvalue().encode())
    return path


def read_csv(path) -> list[dict]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k, v in r.items():
            try:
                r[k] = int(v)
            except (TypeError, ValueError):
                try:
                    r[k] = float(v)
                except (TypeError, ValueError):
                    pass
    return rows


FIG4_PANELS = (
    ("success", "success rate"),
    ("success_given_plan", "success | plan reaches goal"),
    ("plan_reaches_goal", "plans reaching the goal"),
)


# One colour per method in every figure, whichever subset of methods a figure shows.
METHOD_COLORS = {"all_data": "C0", "all_data_no_mde": "C1", "focus": "C2"}


def line_with_band(ax, xs, ys, lo, hi, method: str):
    """One method's mean line with its 95 % CI band (in the method's colour); returns the line."""
    (line,) = ax.plot(xs, ys, marker="o", ms=3, label=method, color=METHOD_COLORS.get(method))
    ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.2, linewidth=0)
    return line


def point_with_whiskers(ax, x, y, lo, hi, method: str):
    """One method's single value with its 95 % CI as whiskers (a band of one point is
    invisible); returns the marker's line."""
    container = ax.errorbar([x], [y], yerr=[[y - lo], [hi - y]], fmt="o", ms=7, capsize=6,
                            label=method, color=METHOD_COLORS.get(method))
    return container.lines[0]


def plot_online_results(table: list[dict], path, title: str = "", x: str = "iteration") -> Path:
    """Figure like the paper's Fig. 4: three panels over iterations, one line per method, the
    shaded band the 95 % bootstrap CI. A table of a single iteration (``focus-drake demo
    --iterations 1``, ``evaluate --iterations 4``) is drawn as points with CI whiskers over
    an axis with that one integer tick, and so is a method's metric that is defined at one
    iteration only; when several methods of a panel draw a point, they sit side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    methods = sorted({r["method"] for r in table})
    values = sorted({float(r[x]) for r in table})
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), sharex=True)
    for ax, (metric, label) in zip(axes, FIG4_PANELS):
        series = []
        for method in methods:
            rows = sorted((r for r in table if r["method"] == method), key=lambda r: r[x])
            ys = np.array([r[metric] for r in rows], dtype=float)
            series.append((method, np.array([r[x] for r in rows], dtype=float), ys,
                           np.array([r[f"{metric}_low"] for r in rows], dtype=float),
                           np.array([r[f"{metric}_high"] for r in rows], dtype=float),
                           np.flatnonzero(np.isfinite(ys))))
        # One value (one iteration; or the metric is defined at one only, e.g. success given a
        # plan reached the goal when one iteration's plans did): a point with whiskers. When
        # more than one method draws a point, each sits at its own offset (its place in the
        # method order) so that none hides another.
        single = [len(values) == 1 or len(finite) == 1 for *_, finite in series]
        spread = sum(single) > 1
        for k, ((method, xs, ys, lo, hi, finite), point) in enumerate(zip(series, single)):
            if point:
                i = finite[0] if len(finite) else 0
                offset = 0.12 * (k - (len(methods) - 1) / 2) if spread else 0.0
                point_with_whiskers(ax, xs[i] + offset, ys[i], lo[i], hi[i], method)
            else:
                line_with_band(ax, xs, ys, lo, hi, method)
        ax.set_title(label)
        ax.set_xlabel(x)
        if len(values) == 1:
            ax.set_xticks(values, [f"{v:g}" for v in values])
            ax.set_xlim(values[0] - 1.0, values[0] + 1.0)
        else:
            ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper left", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, dpi=130)
    plt.close(fig)
    return path


# -- the offline validation's statistics --------------------------------------------------
def bootstrap_mean_ci(errors: np.ndarray, samples: int, seed: int = 0, level: float = 0.95):
    """95% CI of the mean of an error matrix (seeds x transitions), resampling seeds and
    transitions independently with replacement (a two-level bootstrap)."""
    errors = np.atleast_2d(np.asarray(errors, dtype=float))
    n_s, n_t = errors.shape
    rng = np.random.default_rng(seed)
    means = np.empty(samples)
    for b in range(samples):
        ws = np.bincount(rng.integers(0, n_s, n_s), minlength=n_s)
        wt = np.bincount(rng.integers(0, n_t, n_t), minlength=n_t)
        means[b] = ws @ errors @ wt / (n_s * n_t)
    lo, hi = np.quantile(means, [(1 - level) / 2, 1 - (1 - level) / 2])
    return float(lo), float(hi)


def paired_tests(a: np.ndarray, b: np.ndarray) -> dict:
    """Wilcoxon signed-rank tests of errors ``a`` (FOCUS) against ``b`` (a baseline), both
    (seeds x transitions): on all pairs, and on the per-seed means."""
    from scipy.stats import wilcoxon

    a = np.atleast_2d(a)
    b = np.atleast_2d(b)
    diff = (a - b).ravel()
    out = {
        "pairs": int(diff.size),
        "mean_difference": float(diff.mean()),
        "median_difference": float(np.median(diff)),
        "fraction_focus_lower": float((diff < 0).mean()),
    }
    if np.all(diff == 0):
        out.update(p_two_sided=1.0, p_focus_lower=1.0, statistic=0.0)
    else:
        two = wilcoxon(a.ravel(), b.ravel(), alternative="two-sided")
        less = wilcoxon(a.ravel(), b.ravel(), alternative="less")
        out.update(p_two_sided=float(two.pvalue), p_focus_lower=float(less.pvalue),
                   statistic=float(two.statistic))
    ma, mb = a.mean(axis=1), b.mean(axis=1)
    if len(ma) >= 2 and not np.all(ma == mb):
        seed_test = wilcoxon(ma, mb, alternative="two-sided")
        out["per_seed_p_two_sided"] = float(seed_test.pvalue)
        out["per_seed_focus_lower"] = int((ma < mb).sum())
    out["seeds"] = int(len(ma))
    return out
