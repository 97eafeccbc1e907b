"""Figures of training runs (matplotlib, headless): loss curves and the paper's Fig. 7 panels."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from focus_drake.data import save_figure
from focus_drake.domains.base import unit_suffix


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _history_dict(history) -> dict:
    return history if isinstance(history, dict) else history.to_dict()


def plot_loss_curves(history, path, title: str = "pre-training", error_unit: str = "m") -> Path:
    """Train / validation squared error per epoch (log scale) and the mean model error e
    (``error_unit``: the domain's, "" for a unitless distance)."""
    plt = _plt()
    h = _history_dict(history)
    ep = [r["epoch"] for r in h["epochs"]]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    ax = axes[0]
    loss = [(r["epoch"], r["train_loss"]) for r in h["epochs"] if r.get("train_loss") is not None]
    if loss:
        ax.plot(*zip(*loss), label="train loss (running, during epoch)")
    ax.plot(ep, [r["train_mean_sq_error"] for r in h["epochs"]], label="train (end of epoch)")
    if "val_mean_sq_error" in h["epochs"][-1]:
        ax.plot(ep, [r.get("val_mean_sq_error") for r in h["epochs"]], label="validation")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("||s_hat - s||^2" + (f" ({error_unit}^2)" if error_unit else ""))
    ax.legend(fontsize=8)
    ax.set_title(f"{title}: squared error")
    ax = axes[1]
    ax.plot(ep, [r["train_mean_error"] for r in h["epochs"]], label="train")
    if "val_mean_error" in h["epochs"][-1]:
        ax.plot(ep, [r.get("val_mean_error") for r in h["epochs"]], label="validation")
    ax.axhline(h["gamma"], color="k", ls="--", lw=0.8, label=f"gamma = {h['gamma']:g}")
    ax.set_xlabel("epoch")
    ax.set_ylabel("mean model error e" + unit_suffix(error_unit, brackets=True))
    ax.legend(fontsize=8)
    ax.set_title(f"{title}: model error")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path


def draw_weight_histograms(ax, history, max_epochs: int | None = None) -> None:
    """Fig. 7 (centre): one weight histogram per epoch, staggered along y, colour by epoch."""
    plt = _plt()
    h = _history_dict(history)
    edges = np.asarray(h["weight_bin_edges"])
    centres = 0.5 * (edges[1:] + edges[:-1])
    recs = [r for r in h["epochs"] if r["epoch"] >= 1]
    if max_epochs:
        recs = recs[:max_epochs]
    cmap = plt.get_cmap("viridis")
    peak = max((max(r["weight_hist"]) for r in recs), default=1) or 1
    for k, r in enumerate(recs):
        counts = np.asarray(r["weight_hist"], dtype=float) / peak
        offset = 0.35 * k
        colour = cmap(k / max(len(recs) - 1, 1))
        ax.fill_between(centres, offset, offset + counts, step="mid", color=colour, alpha=0.8, lw=0)
        ax.step(centres, offset + counts, where="mid", color="k", lw=0.3)
    ax.set_xlabel("weight w")
    ax.set_ylabel("epoch (staggered histograms)")
    ax.set_yticks([0.35 * k for k in range(0, len(recs), max(1, len(recs) // 5))])
    ax.set_yticklabels([str(recs[k]["epoch"]) for k in range(0, len(recs), max(1, len(recs) // 5))])


def plot_training_weights(history, path, title: str = "fine-tuning") -> Path:
    """Weight histograms per epoch and the fraction of training transitions with e < gamma."""
    plt = _plt()
    h = _history_dict(history)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    draw_weight_histograms(axes[0], h)
    axes[0].set_title(f"{title} ({h['method']}): weights per epoch")
    ep = [r["epoch"] for r in h["epochs"]]
    axes[1].plot(ep, [r["fraction_below_gamma"] for r in h["epochs"]], marker="o", ms=3)
    axes[1].set_xlabel("epoch (0 = before fine-tuning)")
    axes[1].set_ylabel(f"fraction of training transitions with e < gamma ({h['gamma']:g})")
    axes[1].set_ylim(0, 1)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path
