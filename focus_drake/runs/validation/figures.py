"""The offline validation's figures: Fig. 3 (validation error per method), Fig. 7 (FOCUS weights
per epoch) and the validation error per epoch."""

from pathlib import Path

import numpy as np

from focus_drake.data import save_figure
from focus_drake.domains.base import unit_suffix


def make_figures(run_dir: Path, errors: dict, histories: dict, summary: dict, gamma: float,
                 pretrained_errors: np.ndarray, error_unit: str = "m", scene: str = "") -> None:
    """``scene``: what the titles say of the data (e.g. "target_rope_soft, 5 seeds")."""
    from matplotlib.ticker import MaxNLocator

    from focus_drake.learning.plots import _plt, draw_weight_histograms

    plt = _plt()
    unit = unit_suffix(error_unit, brackets=True)
    of = f"\n({scene})" if scene else ""
    methods = list(errors)
    # Fig. 3: per-transition validation errors per method (all seeds), mean and 95% CI
    fig, ax = plt.subplots(figsize=(6, 4.4))
    data = [errors[m].ravel() for m in methods] + [pretrained_errors]
    labels = methods + ["pre-trained\n(no adaptation)"]
    ax.boxplot(data, showfliers=False, widths=0.5, whis=(5, 95))
    ax.set_xticks(range(1, len(labels) + 1), labels=labels)
    for i, m in enumerate(methods, start=1):
        mean = summary[m]["mean_error"]
        lo, hi = summary[m]["ci95"]
        ax.errorbar([i], [mean], yerr=[[mean - lo], [hi - mean]], fmt="o", color="C3", capsize=4,
                    label="mean, 95% CI" if i == 1 else None)
    ax.plot([len(labels)], [pretrained_errors.mean()], "o", color="C3")
    ax.axhline(gamma, color="k", ls="--", lw=0.8, label=f"gamma = {gamma:.4g}{unit_suffix(error_unit)}")
    ax.set_ylabel(f"one-step model error on free-space validation{unit}")
    ax.set_xlabel("box: quartiles and median; whiskers: 5th-95th percentile (every seed's transitions)",
                  fontsize=7)
    ax.set_title(f"Validation error on D_ST after fine-tuning{of}", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, run_dir / "fig3_validation_error.png", dpi=130)
    plt.close(fig)

    # Fig. 7: FOCUS weight histograms per epoch (first seed) and fraction below gamma
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    draw_weight_histograms(axes[0], histories["focus"][0])
    axes[0].set_title(f"FOCUS weights per epoch (seed {histories['focus'][0]['seed']})")
    for m in methods:
        frac = np.array([[r["fraction_below_gamma"] for r in h["epochs"]] for h in histories[m]])
        ep = np.arange(frac.shape[1])
        axes[1].plot(ep, frac.mean(axis=0), marker="o", ms=3, label=m)
        if frac.shape[0] > 1:
            axes[1].fill_between(ep, frac.min(axis=0), frac.max(axis=0), alpha=0.2)
    axes[1].set_xlabel("epoch (0 = pre-trained model)")
    axes[1].xaxis.set_major_locator(MaxNLocator(integer=True))
    axes[1].set_ylabel("fraction of training transitions with e < gamma")
    axes[1].set_ylim(0, 1)
    axes[1].legend(fontsize=8)
    axes[1].set_title(f"training data below gamma, mean and range over seeds{of}", fontsize=10)
    fig.tight_layout()
    save_figure(fig, run_dir / "fig7_weights.png", dpi=130)
    plt.close(fig)

    # validation error per epoch (monitoring only)
    fig, ax = plt.subplots(figsize=(6, 4))
    for m in methods:
        curves = np.array([[r["val_mean_error"] for r in h["epochs"]] for h in histories[m]])
        ax.plot(curves.mean(axis=0), marker="o", ms=3, label=m)
    ax.set_xlabel("epoch")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel(f"mean validation error{unit}")
    ax.set_title(f"Validation error during fine-tuning (mean over seeds){of}", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, run_dir / "validation_error_per_epoch.png", dpi=130)
    plt.close(fig)
