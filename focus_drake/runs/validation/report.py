"""The offline validation's report.txt: the methods' errors, tests and the claim, in words."""

from focus_drake.domains.base import unit_suffix
from focus_drake.learning.defaults import METHODS
from focus_drake.runs.validation.config import ValidationConfig


def _fmt_p(p: float) -> str:
    return f"{p:.2e}" if p < 1e-3 else f"{p:.4f}"


CLAIM = "FOCUS mean error below both baselines with two-sided Wilcoxon p < 1e-4"


def untested_baselines(compared, diverged) -> dict:
    """The paper's baselines (learning.defaults.METHODS) left out of a comparison, each with why:
    {baseline: "diverged" | "not run"}. ``compared``: the methods compared (a run's summary)."""
    return {b: "diverged" if b in diverged else "not run"
            for b in METHODS if b != "focus" and b not in compared}


def rule_failures(summary: dict, tests: dict) -> dict:
    """Where the claim's rule (:data:`CLAIM`) fails, per baseline compared (``tests``):
    {baseline: (phrase, against)}, ``against`` True where FOCUS's mean error is above the
    baseline's at the rule's p < 1e-4. A baseline passing the rule is absent, and so is one
    without a mean error in ``summary`` (an early results.json may lack one)."""
    failures = {}
    for b, t in tests.items():
        if b not in summary or "focus" not in summary:
            continue
        p = t["p_two_sided"]
        if not summary["focus"]["mean_error"] < summary[b]["mean_error"]:
            failures[b] = (f"FOCUS's mean error is not below {b}'s, p = {_fmt_p(p)}", bool(p < 1e-4))
        elif not p < 1e-4:
            failures[b] = (f"against {b} p = {_fmt_p(p)}, not < 1e-4", False)
    return failures


def claim_verdict(summary: dict, tests: dict, diverged: dict):
    """The claim over the baselines compared (``tests``): False if it fails against any of them
    (:func:`rule_failures`); otherwise True only if every baseline of the paper was compared,
    else None (held where tested, but not tested as stated)."""
    if rule_failures(summary, tests):
        return False
    return None if untested_baselines(summary, diverged) else True


def recorded_verdict(results: dict):
    """claim_verdict of a finished run's results.json. Also right for a run written before
    "diverged" was recorded, whose claim_holds said True when it had been run without a baseline."""
    return claim_verdict(results["methods"], results["focus_vs"], results.get("diverged", {}))


def claim_words(results: dict) -> str:
    """HOLDS; DOES NOT HOLD where FOCUS's mean error is above a baseline's at p < 1e-4; else NOT
    CONFIRMED (a small run misses p < 1e-4 with FOCUS ahead: not confirmed is not refuted), each
    with where the rule failed; or, where a baseline was not run or diverged, what was tested."""
    holds = results["claim_holds"]
    if holds is not None:
        if holds:
            return "HOLDS"
        failures = rule_failures(results.get("methods", {}), results.get("focus_vs", {})).values()
        against = any(a for _, a in failures)
        why = "; ".join(phrase for phrase, _ in failures)
        return ("DOES NOT HOLD" if against else "NOT CONFIRMED") + (f" ({why})" if why else "")
    untested = untested_baselines(results["methods"], results.get("diverged", {}))
    tested = ", ".join(results["focus_vs"]) or "no baseline"
    return (f"NOT TESTED as stated: holds against {tested}; not compared with "
            + ", ".join(f"{b} ({why})" for b, why in untested.items()))


def _or_unknown(value) -> str:
    return "?" if value is None else str(value)


def _validation_cap(results: dict, config: ValidationConfig) -> str:
    """The validation_transitions cap, where it kept fewer than there were or there were fewer."""
    available, cap = results.get("validation_transitions_available"), config.validation_transitions
    if available is None or cap is None:
        return ""
    if available > cap:
        return f" (of {available}: validation_transitions {cap} keeps a random subset)"
    return f" (all there were; validation_transitions {cap} is a cap)" if available < cap else ""


def format_report(results: dict, config: ValidationConfig) -> str:
    from focus_drake.domains.base import get_domain

    unit = get_domain(results["domain"]).error_unit
    u = unit_suffix(unit)
    lines = [
        "Offline validation of the adaptation methods (paper Fig. 3)",
        f"domain {results['domain']}, gamma {results['gamma']:.4g} ({results.get('gamma_source', 'not recorded')}), "
        f"phi(j) = {results['phi']} "
        f"(j = {results['step_counter']}), seeds {results['seeds']}, fine-tuning "
        f"{results.get('finetune_training', 'one_step')} x{results.get('finetune_repeat', 1)} per epoch"
        + (" [--small run: not a result]" if config.small else ""),
        f"target training transitions {results['train_transitions']} "
        f"({results['train_contact_transitions']} with contact), free-space validation "
        f"transitions {results['validation_transitions']}" + _validation_cap(results, config),
        f"pre-trained model: validation mean error {results['pretrained']['validation_mean_error']:.4f}{u}, "
        f"training transitions below gamma {results['pretrained']['train_fraction_below_gamma']:.0%}",
    ]
    used = results.get("datasets_used")
    if used:
        lines.append("data: " + "; ".join(
            f"{k.replace('_', ' ')} {d['folder']} ({d['scenario'] or 'scenario not recorded'}, "
            f"{_or_unknown(d['trajectories'])} trajectories, seed {_or_unknown(d['seed'])})"
            for k, d in used.items()))
    if results.get("unused_settings"):
        lines.append("not used by this run (data or model given; config.json keeps them for --config): "
                     + ", ".join(results["unused_settings"]))
    ref = results["pretrained"]
    if "source_validation_error_p97" in ref:
        lines.append(f"source validation error: mean {ref['source_validation_mean_error']:.4f}{u}, "
                     f"97th percentile {ref['source_validation_error_p97']:.4f}{u} (paper: gamma may be "
                     f"chosen there)")
    lines += ["", f"{'method':<18} {'mean error' + unit_suffix(unit, brackets=True):>14} {'95% CI':>20} {'median':>8}   per-seed means"]
    for m, s in results["methods"].items():
        seeds = " ".join(f"{v:.4f}" for v in s["per_seed_mean_error"])
        lines.append(f"{m:<18} {s['mean_error']:>14.4f}   [{s['ci95'][0]:.4f}, {s['ci95'][1]:.4f}] "
                     f"{s['median_error']:>8.4f}   {seeds}")
    lines.append("")
    for b, t in results["focus_vs"].items():
        extra = ""
        if "per_seed_p_two_sided" in t:
            extra = (f"; per-seed means: FOCUS lower in {t['per_seed_focus_lower']}/{t['seeds']} seeds, "
                     f"p = {_fmt_p(t['per_seed_p_two_sided'])}")
        lines.append(f"FOCUS vs {b}: Wilcoxon signed-rank on {t['pairs']} paired errors, two-sided "
                     f"p = {_fmt_p(t['p_two_sided'])}, one-sided (FOCUS lower) p = {_fmt_p(t['p_focus_lower'])}, "
                     f"median difference {t['median_difference']:+.4f}{u}, FOCUS lower on "
                     f"{t['fraction_focus_lower']:.0%} of pairs{extra}")
    lines.append("")
    lines.append("by the pre-trained model's error e0 on each validation transition (e0 < gamma: "
                 "the dynamics agree):")
    for row in results.get("by_pretrained_error", []):
        if not row["transitions"]:
            continue
        means = ", ".join(f"{m} {v:.4f}" for m, v in row["mean_error"].items())
        vs = "; ".join(f"vs {b}: p = {_fmt_p(t['p_two_sided'])}, FOCUS lower on {t['fraction_focus_lower']:.0%}"
                       for b, t in row["focus_vs"].items())
        lines.append(f"  {row['group']:<22} n = {row['transitions']:<4} pre-trained {row['pretrained_mean_error']:.4f}; "
                     f"{means} ({vs})")
    frac = results["focus_fraction_below_gamma_per_epoch"]
    if len(frac) > 1:
        lines.append(f"FOCUS: training transitions with e < gamma: {frac[1]:.0%} after epoch 1, "
                     f"{frac[-1]:.0%} after epoch {len(frac) - 1} (paper: 52% -> 80%)")
    rollout = results.get("focus_rollout_fraction_below_gamma_per_epoch")
    if rollout and len(rollout) > 1:
        lines.append(f"FOCUS: open-loop rollout steps of the training trajectories with e < gamma: "
                     f"{rollout[0]:.0%} before, {rollout[1]:.0%} after epoch 1, {rollout[-1]:.0%} "
                     f"after epoch {len(rollout) - 1}")
    for b, d in results.get("diverged", {}).items():
        finished = ", ".join(f"seed {s} {e:.4g}{u}" for s, e in zip(d["finished_seeds"], d["finished_mean_error"]))
        lines.append(f"{b}: the fine-tune diverged in seeds {', '.join(map(str, d['seeds']))} "
                     f"({d['errors'][0]}); left out of the comparison"
                     + (f" (finished: {finished})" if finished else ""))
    lines.append(f"claim ({results['claim']}): {claim_words(results)}"
                 + (" - but this is a --small run, not a result" if config.small else ""))
    return "\n".join(lines) + "\n"
