"""How well an MDE's predictions match their labels: accuracy on either side of d_max and the
calibration table (docs/online.md, "The MDE")."""

import numpy as np


def accuracy_at_threshold(predicted, labels, d_max: float) -> float | None:
    """Share of edges on the same side of ``d_max`` in prediction and label; None (undefined)
    when no label is below ``d_max``: then an MDE that rejects everything scores 1.0 and the
    figure says nothing about the region the planner needs."""
    predicted, labels = np.asarray(predicted, float), np.asarray(labels, float)
    if labels.size == 0 or not np.any(labels < d_max):
        return None
    return float(np.mean((predicted < d_max) == (labels < d_max)))


def _summary(predicted, labels) -> dict:
    if labels.size == 0:
        return {"edges": 0}
    mean_label = float(labels.mean())
    return {"edges": int(labels.size),
            "mean_predicted": float(predicted.mean()), "mean_label": mean_label,
            "median_predicted": float(np.median(predicted)),
            "median_label": float(np.median(labels)),
            # > 1: over-predicts (rejects edges it could accept); < 1: under-predicts
            "ratio_of_means": float(predicted.mean() / mean_label) if mean_label > 0 else None}


def calibration(predicted, labels, d_max: float, contact=None, bins: int = 4) -> dict:
    """Predicted vs label error of an MDE on a set of edges (for the iteration record).

    ``contact`` (N,) bool splits the figures into free space and contact (the earlier study's
    free-space under-prediction: 0.004 vs 0.044 m). ``bins``: label quantile bins, each with
    its mean label and mean prediction (the calibration curve). Shares below ``d_max`` in
    prediction and label, the share of accepted edges (predicted < d_max) whose label is not,
    and :func:`accuracy_at_threshold`."""
    predicted = np.asarray(predicted, dtype=float).reshape(-1)
    labels = np.asarray(labels, dtype=float).reshape(-1)
    out = _summary(predicted, labels)
    if labels.size == 0:
        out["accuracy_at_d_max"] = None
        return out
    accept = predicted < d_max
    out.update({
        "d_max": float(d_max),
        "labels_below_d_max": float(np.mean(labels < d_max)),
        "predicted_below_d_max": float(np.mean(accept)),
        "accepted_above_d_max": (float(np.mean(labels[accept] >= d_max)) if accept.any()
                                 else None),
        "accuracy_at_d_max": accuracy_at_threshold(predicted, labels, d_max),
        "mean_absolute_error": float(np.mean(np.abs(predicted - labels))),
    })
    if contact is not None:
        contact = np.asarray(contact, dtype=bool).reshape(-1)
        out["free_space"] = _summary(predicted[~contact], labels[~contact])
        out["contact"] = _summary(predicted[contact], labels[contact])
    edges = np.unique(np.quantile(labels, np.linspace(0.0, 1.0, bins + 1)))
    which = np.clip(np.searchsorted(edges, labels, side="right") - 1, 0, len(edges) - 2) \
        if len(edges) > 1 else np.zeros(labels.size, dtype=int)
    out["by_label_quantile"] = [
        {"label_low": float(edges[b]) if len(edges) > 1 else float(labels.min()),
         "mean_label": float(labels[which == b].mean()),
         "mean_predicted": float(predicted[which == b].mean()), "edges": int(np.sum(which == b))}
        for b in range(max(len(edges) - 1, 1)) if np.any(which == b)]
    return out
