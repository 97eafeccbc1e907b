"""Calibrated thresholds: gamma (FOCUS) and d_max (planner) from the source model's held-out error.

The paper chooses gamma as the 97th percentile of the source model's validation error. ``focus-drake
pretrain`` does exactly that on a held-out source split (whole trajectories the model never saw, or a
separate calibration folder) and stores the result in the checkpoint's metadata under
``"thresholds"``::

    gamma               the ``percentile``-th percentile of the held-out one-step error
    d_max               gamma x ``d_max_ratio`` (the original's d_max / gamma for the domain:
                        rope 0.04 / 0.08 = 0.5, water 0.07 / 0.10 = 0.7)
    d_max_percentile    which percentile of the same held-out errors d_max is
    percentile, d_max_ratio, heldout_transitions, heldout_trajectories, data, heldout_mean,
    heldout_median, heldout_p97, how

Every command that uses a threshold (``adapt``, ``validate``, ``online``, ``plan``, ``demo``) takes
the checkpoint's value unless a flag overrides it (``--gamma``/``--d-max``), and falls back to the
domain's constants for a checkpoint written before calibration existed. :func:`resolve_thresholds`
applies that rule once, where the run, the validation or the command starts, and returns the values
together with a sentence saying where each came from, for reports; the floats are passed down (the
trainer and the planner take them as given and resolve nothing). :func:`model_gamma` and
:func:`model_d_max` are the same rule without a flag, for scripts that start from a model.

Pure numpy, no Drake, no torch.
"""

from __future__ import annotations

import numpy as np

DEFAULT_PERCENTILE = 97.0


def calibrate(errors, domain, percentile: float = DEFAULT_PERCENTILE, **provenance) -> dict:
    """Thresholds from held-out one-step errors (N,) of a source model.

    ``provenance`` (data folders, how the held-out set was chosen, ...) is stored alongside."""
    e = np.asarray(errors, dtype=float).reshape(-1)
    e = e[np.isfinite(e)]
    if e.size == 0:
        from focus_drake.errors import DataError

        raise DataError("cannot calibrate thresholds: no held-out transitions (more trajectories, "
                        "a larger --val-fraction or --calibration-data)")
    percentile = float(percentile)
    if not 0.0 < percentile < 100.0:
        raise ValueError(f"calibration percentile must be in (0, 100), got {percentile:g}")
    ratio = float(domain.d_max_ratio)
    gamma = float(np.percentile(e, percentile))
    d_max = gamma * ratio
    return {
        "gamma": gamma,
        "d_max": d_max,
        "percentile": percentile,
        "d_max_ratio": ratio,
        "d_max_percentile": float(100.0 * np.mean(e < d_max)),
        "heldout_transitions": int(e.size),
        "heldout_mean": float(e.mean()),
        "heldout_median": float(np.median(e)),
        "heldout_p97": float(np.percentile(e, 97.0)),
        **provenance,
    }


def checkpoint_thresholds(model) -> dict | None:
    """The calibrated thresholds a loaded (or freshly pre-trained) model carries, or None."""
    t = getattr(model, "thresholds", None)
    if t is None:
        meta = getattr(model, "checkpoint_metadata", None) or {}
        t = meta.get("thresholds")
    if isinstance(t, dict) and t.get("gamma") is not None:
        return t
    return None


def _from_checkpoint(t: dict) -> str:
    where = t.get("checkpoint") or "the checkpoint"
    return (f"checkpoint {where}: p{t['percentile']:g} of {t['heldout_transitions']} held-out source "
            f"transitions")


def resolve_thresholds(model, domain, gamma: float | None = None, d_max: float | None = None,
                       checkpoint: str | None = None) -> dict:
    """``{"gamma", "d_max", "gamma_source", "d_max_source"}`` for a run.

    A given value (a flag) wins; else the checkpoint's calibrated value; else the domain's constant
    (a checkpoint from before calibration: said so in the source). ``None`` means "not given"."""
    t = checkpoint_thresholds(model) if model is not None else None
    if t is not None and checkpoint is not None:
        t = {**t, "checkpoint": str(checkpoint)}
    out = {}
    for name, given in (("gamma", gamma), ("d_max", d_max)):
        if given is not None:
            out[name] = float(given)
            out[f"{name}_source"] = "flag"
        elif t is not None and t.get(name) is not None:
            out[name] = float(t[name])
            extra = "" if name == "gamma" else f" x {t['d_max_ratio']:g}"
            out[f"{name}_source"] = _from_checkpoint(t) + extra
        else:
            out[name] = float(getattr(domain, name))
            out[f"{name}_source"] = (f"domain default ({domain.name}); the model has no calibrated "
                                     "thresholds")
    return out


def model_d_max(dynamics, domain) -> float:
    """d_max when none is given (where a script starts): the dynamics checkpoint's calibrated value,
    else the domain's. ``dynamics`` may be any object; one without thresholds gives the domain's."""
    t = checkpoint_thresholds(dynamics)
    return float(t["d_max"]) if t is not None and t.get("d_max") is not None else float(domain.d_max)


def model_gamma(dynamics, domain) -> float:
    """gamma when none is given (where a script starts): the checkpoint's calibrated value, else the
    domain's."""
    t = checkpoint_thresholds(dynamics)
    return float(t["gamma"]) if t is not None and t.get("gamma") is not None else float(domain.gamma)


def describe(resolved: dict, unit: str = "", named: str | None = None) -> str:
    """One line for reports: ``gamma 0.081 m (checkpoint ...), d_max 0.040 m (...)``, with
    ``unit`` the model error's (the domain's ``error_unit``; "" for none). When both come from
    one checkpoint (d_max = gamma x the ratio) its source is said once: ``gamma 0.081 m, d_max
    0.040 m = gamma x 0.5 (checkpoint ...)``; ``named``: the checkpoint the line's reader was
    just told of (the run's pre-trained model), which the source then calls "its checkpoint"."""
    from focus_drake.domains.base import unit_suffix

    def shown(src: str) -> str:
        if named is not None and (src == f"checkpoint {named}" or src.startswith(f"checkpoint {named}: ")):
            return "its checkpoint" + src[len(f"checkpoint {named}"):]
        return src

    u = unit_suffix(unit)
    gamma, d_max = f"gamma {resolved['gamma']:.4g}{u}", f"d_max {resolved['d_max']:.4g}{u}"
    source, d_source = resolved["gamma_source"], resolved["d_max_source"]
    if not (source.startswith("checkpoint ") and d_source.startswith(source + " x ")):
        return f"{gamma} ({shown(source)}), {d_max} ({shown(d_source)})"
    ratio = d_source[len(source) + len(" x "):]
    return f"{gamma}, {d_max} = gamma x {ratio} ({shown(source)})"
