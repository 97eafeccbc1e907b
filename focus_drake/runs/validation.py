"""The offline validation of the adaptation methods (paper Sec. V-A, Fig. 3 and Fig. 7).

Question: fine-tuned from the same pre-trained model on the same target data, which method has
the lowest one-step prediction error on D_ST, the transitions where source and target dynamics
agree? D_ST is measured on a held-out validation set of free-space transitions
(``contact == False``) from target trajectories not used for training.

Steps of :func:`run_validation` (everything goes into one run folder):

1. datasets: the given folders, or collected with ``focus_drake.runs.collect.collect_dataset`` into
   ``<run>/data/{source,target_train,target_validation}`` (scenarios ``source_rope`` and
   ``target_rope`` by default);
2. the pre-trained model: the given checkpoint, or pre-trained on the source data
   (``<run>/source_model.pt``, with a by-trajectory validation split and loss curves);
3. for every seed and every method (``focus``, ``all_data``, ``low_initial_error``): fine-tune a
   copy of the pre-trained model (the seed sets the mini-batch order), then the error
   ``domain.distance`` of every validation transition;
4. statistics: per method the mean error with a 95% bootstrap CI (resampling seeds and
   validation transitions), and paired Wilcoxon signed-rank tests of FOCUS against each baseline
   on the per-transition errors (pairs = same transition, same seed), plus the same test on the
   per-seed means;
5. ``config.json``, ``results.json``, ``report.txt``, ``errors.npz`` (the error matrices),
   ``histories.json`` (every epoch record) and figures: ``fig3_validation_error.png``,
   ``fig7_weights.png`` (weight histograms per epoch and the fraction of training transitions
   below gamma per epoch), ``validation_error_per_epoch.png``.

The per-epoch validation error is recorded for the curves only: nothing is selected or tuned on
the validation set (every method trains for the configured epochs and the last model counts).
``focus-drake validate --config <run>/config.json`` re-runs a run from its config.
"""


import json
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from focus_drake.checks.fields import load_json
from focus_drake.errors import DataError, ExistingOutputError, InputError
from focus_drake.data import atomic_save_npz, atomic_write_bytes, atomic_write_json, package_versions, save_figure
from focus_drake.learning.losses import METHODS
from focus_drake.yaml_config import KeepsTuples

BASELINES = ("all_data", "low_initial_error")
FINETUNE_TRAININGS = ("one_step", "trajectory")


@dataclass
class ValidationConfig(KeepsTuples):
    """Every setting of one validation run (written to ``config.json``; loads with pydrake's
    ``yaml_load_typed``, see :mod:`focus_drake.yaml_config`; the sequences are tuples at run
    time)."""

    _tuple_fields = ("collect_seeds", "hidden", "methods", "seeds")

    # datasets (None: collect into the run folder)
    source_data: str | None = None
    target_train_data: str | None = None
    target_validation_data: str | None = None
    pretrained_model: str | None = None  # None: pre-train on source_data
    source_scenario: str = "source_rope"
    target_scenario: str = "target_rope"  # the scene with the robot and the obstacles
    actions_per_trajectory: int | None = None  # None: the scenario's
    source_trajectories: int = 100
    target_train_trajectories: int = 63  # about 6288 transitions at 100 actions each
    target_validation_trajectories: int = 20
    collect_seeds: list[int] = (0, 1, 2)  # source, target train, target validation
    validation_transitions: int | None = 792  # free-space transitions kept (None: all)
    # model and training
    hidden: list[int] | None = None  # None: the library default
    pretrain_epochs: int = 50
    pretrain_batch_size: int = 64
    pretrain_validation_fraction: float = 0.1
    finetune_epochs: int = 20
    finetune_batch_size: int = 32
    lr: float = 1e-3
    grad_clip_norm: float | None = 0.01
    horizon: int = 1
    # "one_step": fine-tune on windows of `horizon` transitions (1: one-step, the validation as
    # it was); "trajectory": each target trajectory one example (pieces of at most
    # trajectory_window), rolled out open loop, the product of consecutive masks (the online
    # fine-tune's default, docs/online.md "The fine-tune"); finetune_repeat passes per epoch
    finetune_training: str = "one_step"
    finetune_repeat: int = 1
    trajectory_window: int = 100
    phi: str = "0.5j"
    gamma: float | None = None  # None: the pre-trained checkpoint's calibrated gamma (else the domain's)
    methods: list[str] = METHODS
    seeds: list[int] = (0, 1, 2, 3, 4)
    bootstrap_samples: int = 10000
    small: bool = False

    def __post_init__(self):
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown:
            raise InputError(f"unknown methods {unknown}; known: {list(METHODS)}")
        if "focus" not in self.methods:
            raise InputError("the validation compares 'focus' with baselines: include it in methods")
        if self.finetune_training not in FINETUNE_TRAININGS:
            raise InputError(f"finetune_training: unknown '{self.finetune_training}'; known: "
                             f"{', '.join(FINETUNE_TRAININGS)}")
        self.methods = tuple(self.methods)
        self.seeds = tuple(int(s) for s in self.seeds)
        self.collect_seeds = tuple(int(s) for s in self.collect_seeds)
        if self.hidden is not None:
            self.hidden = tuple(int(h) for h in self.hidden)

    def to_dict(self) -> dict:
        return json.loads(json.dumps(asdict(self)))

    @classmethod
    def from_dict(cls, d: dict) -> "ValidationConfig":
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise InputError(f"unknown validation config fields {unknown}")
        return cls(**d)

    @classmethod
    def from_file(cls, path) -> "ValidationConfig":
        """A run's ``config.json``: every field known, of its type and in its range
        (InputError, one line naming the file and the field, e.g. ``config.json:
        actions_per_trajectory: expected int, got str 'many'``)."""
        from focus_drake.runs.domain_configs import check_fields

        try:
            d = load_json(Path(path).read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"cannot read validation config {path}: {exc}") from exc
        check_fields(d, cls, str(path))
        try:
            return cls.from_dict(d)
        except InputError as exc:  # the methods rules of __post_init__
            raise InputError(f"{path}: methods: {exc}") from None


def small_config(**overrides) -> ValidationConfig:
    """A quick end-to-end run: few short trajectories, a small model, 2 seeds, few epochs."""
    base = dict(source_trajectories=8, target_train_trajectories=6, target_validation_trajectories=3,
                actions_per_trajectory=25, validation_transitions=None, hidden=(128, 128),
                pretrain_epochs=15, finetune_epochs=5, seeds=(0, 1), bootstrap_samples=2000,
                small=True)
    base.update(overrides)
    return ValidationConfig(**base)


# -- statistics -------------------------------------------------------------------------------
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


def initial_error_breakdown(errors: dict, pretrained_errors: np.ndarray, gamma: float) -> list:
    """Method errors on validation transitions grouped by the pre-trained model's error e0:
    e0 < gamma (source and target dynamics agree: D_ST in the paper's own definition),
    gamma <= e0 < 2 gamma, and e0 >= 2 gamma. Free space is only a proxy for D_ST; this says
    how good a proxy it was and where each method wins. Reporting only: nothing is tuned on it."""
    groups = [("e0 < gamma", pretrained_errors < gamma),
              ("gamma <= e0 < 2 gamma", (pretrained_errors >= gamma) & (pretrained_errors < 2 * gamma)),
              ("e0 >= 2 gamma", pretrained_errors >= 2 * gamma)]
    out = []
    for name, mask in groups:
        row = {"group": name, "transitions": int(mask.sum()),
               "pretrained_mean_error": float(pretrained_errors[mask].mean()) if mask.any() else None,
               "mean_error": {m: float(e[:, mask].mean()) if mask.any() else None for m, e in errors.items()},
               "focus_vs": {}}
        if mask.any():
            for b in errors:
                if b != "focus":
                    t = paired_tests(errors["focus"][:, mask], errors[b][:, mask])
                    row["focus_vs"][b] = {k: t[k] for k in ("p_two_sided", "mean_difference", "fraction_focus_lower")}
        out.append(row)
    return out


# -- the run ---------------------------------------------------------------------------------
def _collect(scenario, n, out_dir, seed, actions, progress) -> str:
    from focus_drake.runs.collect import collect_dataset

    collect_dataset(scenario, n, out_dir, seed=seed, actions_per_trajectory=actions,
                    progress=progress, resume=True)
    return str(out_dir)


def prepare_datasets(config: ValidationConfig, run_dir: Path, progress: bool = True) -> dict:
    """The three dataset folders, collecting those not given into ``run_dir/data``."""
    data = run_dir / "data"
    folders = {}
    plan = [
        ("source", config.source_data, config.source_scenario, config.source_trajectories, 0),
        ("target_train", config.target_train_data, config.target_scenario, config.target_train_trajectories, 1),
        ("target_validation", config.target_validation_data, config.target_scenario,
         config.target_validation_trajectories, 2),
    ]
    for key, given, scenario, n, which in plan:
        if key == "source" and given is None and config.pretrained_model is not None:
            folders[key] = None  # not needed: the model is given
            continue
        if given is not None:
            folders[key] = str(given)
        else:
            folders[key] = _collect(scenario, n, data / key, config.collect_seeds[which],
                                    config.actions_per_trajectory, progress)
    if folders["target_train"] and folders["target_validation"] and \
            Path(folders["target_train"]).resolve() == Path(folders["target_validation"]).resolve():
        raise DataError("the target validation data must come from trajectories not used for "
                         "training: give two different folders")
    return folders


def validation_set(transitions, limit: int | None, seed: int):
    """Free-space (contact == False), executed transitions, at most ``limit`` of them."""
    from focus_drake.learning.rollouts import usable_mask

    keep = np.flatnonzero(~np.asarray(transitions.contact, bool) & usable_mask(transitions))
    if limit is not None and keep.size > limit:
        keep = np.sort(np.random.default_rng(seed).choice(keep, size=limit, replace=False))
    if keep.size == 0:
        raise DataError("the target validation data has no free-space (contact == False) transitions")
    return transitions.subset(keep)


def run_validation(config: ValidationConfig, run_dir, progress: bool = True, log=print) -> dict:
    """Run the whole experiment into ``run_dir`` (see module docstring); returns results."""
    from focus_drake.learning.checkpoint import load_dynamics
    from focus_drake.learning.dynamics import DynamicsConfig
    from focus_drake.learning.rollouts import usable_mask
    from focus_drake.learning.trainer import (
        fine_tune, finetune_config, one_step_errors, pretrain_config, split_by_trajectory,
    )
    from focus_drake.learning.thresholds import checkpoint_thresholds, resolve_thresholds
    from focus_drake.learning.workflow import dataset_domain, load_folders, pretrain_from_folders

    run_dir = Path(run_dir)
    if run_dir.exists() and (run_dir / "results.json").exists():
        raise ExistingOutputError(f"{run_dir} already holds a finished validation run; choose another --out")
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(run_dir / "config.json", config.to_dict())
    t_start = time.time()

    folders = prepare_datasets(config, run_dir, progress)
    domain_name = dataset_domain([folders["target_train"], folders["target_validation"]])
    timings = {"datasets": time.time() - t_start}

    # -- the pre-trained model
    t0 = time.time()
    if config.pretrained_model:
        model = load_dynamics(config.pretrained_model, domain_name)
        model_path = str(config.pretrained_model)
    else:
        dyn = DynamicsConfig() if config.hidden is None else DynamicsConfig(hidden=config.hidden)
        cfg = pretrain_config(epochs=config.pretrain_epochs, batch_size=config.pretrain_batch_size,
                              lr=config.lr, grad_clip_norm=config.grad_clip_norm,
                              horizon=config.horizon, seed=config.collect_seeds[0])
        model_path = str(run_dir / "source_model.pt")
        model, _ = pretrain_from_folders(folders["source"], model_path, cfg, dyn,
                                         validation_fraction=config.pretrain_validation_fraction,
                                         split_seed=config.collect_seeds[0], progress=progress)
    domain = model.domain
    u = _unit_suffix(domain.error_unit)
    # gamma: --gamma if given, else the pre-trained checkpoint's calibrated value (the p97 of its
    # held-out source error), else the domain's (a checkpoint from before calibration)
    thresholds = resolve_thresholds(model, domain, gamma=config.gamma, checkpoint=model_path)
    gamma = thresholds["gamma"]
    log(f"gamma {gamma:.4g} ({thresholds['gamma_source']})")
    timings["pretrain"] = time.time() - t0

    # -- data
    train = load_folders([folders["target_train"]])
    train = train.subset(usable_mask(train))
    val = validation_set(load_folders([folders["target_validation"]]), config.validation_transitions,
                         seed=config.collect_seeds[2])
    source_reference = {}
    if folders.get("source"):
        src = load_folders([folders["source"]])
        _, src_val = split_by_trajectory(src, config.pretrain_validation_fraction,
                                         seed=config.collect_seeds[0])
        if src_val is not None and not config.pretrained_model:
            e_src, _ = one_step_errors(model, src_val)
            source_reference = {
                "source_validation_transitions": int(len(src_val)),
                "source_validation_mean_error": float(e_src.mean()),
                "source_validation_error_p97": float(np.quantile(e_src, 0.97)),
            }
    e_train0, _ = one_step_errors(model, train)
    e_val0, _ = one_step_errors(model, val)
    log(f"target training transitions: {len(train)} ({int(train.contact.sum())} with contact); "
        f"validation (free space): {len(val)}")
    log(f"pre-trained model: mean error {e_val0.mean():.4f}{u} on validation; "
        f"{(e_train0 < gamma).mean():.0%} of training transitions below gamma = {gamma:g}")

    # -- fine-tune every method for every seed
    errors = {m: np.zeros((len(config.seeds), len(val))) for m in config.methods}
    histories: dict[str, list] = {m: [] for m in config.methods}
    t0 = time.time()
    trajectory = config.finetune_training == "trajectory"
    for si, seed in enumerate(config.seeds):
        for method in config.methods:
            cfg = finetune_config(epochs=config.finetune_epochs, batch_size=config.finetune_batch_size,
                                  lr=config.lr, grad_clip_norm=config.grad_clip_norm,
                                  horizon=config.horizon, phi=config.phi, gamma=gamma, seed=seed,
                                  examples="trajectories" if trajectory else "windows",
                                  trajectory_window=config.trajectory_window,
                                  repeat=config.finetune_repeat)
            tuned, history = fine_tune(model, train, method, domain, cfg, validation=val,
                                       progress=progress, in_place=False)
            errors[method][si], _ = one_step_errors(tuned, val)
            histories[method].append({"seed": seed, **history.to_dict()})
            log(f"seed {seed} {method:>17}: validation mean error {errors[method][si].mean():.4f}{u} "
                f"({history.seconds:.1f} s)")
    timings["fine_tune"] = time.time() - t0

    # -- statistics
    summary = {}
    for m in config.methods:
        lo, hi = bootstrap_mean_ci(errors[m], config.bootstrap_samples, seed=0)
        last = [h["epochs"][-1] for h in histories[m]]
        summary[m] = {
            "mean_error": float(errors[m].mean()),
            "ci95": [lo, hi],
            "median_error": float(np.median(errors[m])),
            "per_seed_mean_error": errors[m].mean(axis=1).tolist(),
            "fraction_below_gamma_validation": float((errors[m] < gamma).mean()),
            "fraction_below_gamma_train_final": float(np.mean([r["fraction_below_gamma"] for r in last])),
        }
    tests = {b: paired_tests(errors["focus"], errors[b]) for b in config.methods if b != "focus"}
    by_initial = initial_error_breakdown(errors, e_val0, gamma)
    holds = all(summary["focus"]["mean_error"] < summary[b]["mean_error"] and
                tests[b]["p_two_sided"] < 1e-4 for b in tests)
    focus_hist = histories["focus"]
    results = {
        "question": "one-step prediction error on free-space target transitions (D_ST) after "
                    "fine-tuning from the same pre-trained model",
        "domain": domain.name,
        "gamma": gamma,
        "gamma_source": thresholds["gamma_source"],
        "pretrained_thresholds": checkpoint_thresholds(model),
        "phi": config.phi,
        "finetune_training": config.finetune_training,
        "finetune_repeat": int(config.finetune_repeat),
        "step_counter": "optimiser step within each fine-tune (restarts at 0)",
        "pretrained_model": model_path,
        "datasets": folders,
        "train_transitions": int(len(train)),
        "train_contact_transitions": int(train.contact.sum()),
        "validation_transitions": int(len(val)),
        "pretrained": {
            "validation_mean_error": float(e_val0.mean()),
            "train_fraction_below_gamma": float((e_train0 < gamma).mean()),
            "train_contact_fraction_below_gamma": float((e_train0[train.contact] < gamma).mean())
            if train.contact.any() else None,
            "train_free_fraction_below_gamma": float((e_train0[~train.contact] < gamma).mean())
            if (~train.contact).any() else None,
            **source_reference,
        },
        "methods": summary,
        "focus_vs": tests,
        "by_pretrained_error": by_initial,
        "focus_fraction_below_gamma_per_epoch": np.mean(
            [[r["fraction_below_gamma"] for r in h["epochs"]] for h in focus_hist], axis=0).tolist(),
        **({"focus_rollout_fraction_below_gamma_per_epoch": np.mean(
            [[r["rollout_fraction_below_gamma"] for r in h["epochs"]] for h in focus_hist], axis=0).tolist()}
           if trajectory else {}),
        "claim_holds": bool(holds),
        "claim": "FOCUS mean error below both baselines with two-sided Wilcoxon p < 1e-4",
        "seeds": list(config.seeds),
        "timings_seconds": {k: round(v, 2) for k, v in timings.items()},
        "versions": package_versions(),
    }
    atomic_save_npz(run_dir / "errors.npz", **{m: errors[m] for m in config.methods},
                    seeds=np.asarray(config.seeds), pretrained=e_val0)
    atomic_write_json(run_dir / "histories.json", histories)
    atomic_write_json(run_dir / "results.json", results)
    make_figures(run_dir, errors, histories, summary, gamma, e_val0, domain.error_unit)
    report = format_report(results, config)
    atomic_write_bytes(run_dir / "report.txt", report.encode())
    log(report)
    return results


# -- output ----------------------------------------------------------------------------------
def _fmt_p(p: float) -> str:
    return f"{p:.2e}" if p < 1e-3 else f"{p:.4f}"


def _unit_suffix(unit: str, brackets: bool = False) -> str:
    """" m" / " (m)" after a number or a label; "" for a unitless error (water)."""
    if not unit:
        return ""
    return f" ({unit})" if brackets else f" {unit}"


def format_report(results: dict, config: ValidationConfig) -> str:
    from focus_drake.domains.base import get_domain

    unit = get_domain(results["domain"]).error_unit
    u = _unit_suffix(unit)
    lines = [
        "Offline validation of the adaptation methods (paper Fig. 3)",
        f"domain {results['domain']}, gamma {results['gamma']:.4g} ({results.get('gamma_source', 'not recorded')}), "
        f"phi(j) = {results['phi']} "
        f"(j = {results['step_counter']}), seeds {results['seeds']}, fine-tuning "
        f"{results.get('finetune_training', 'one_step')} x{results.get('finetune_repeat', 1)} per epoch"
        + (" [--small run: not a result]" if config.small else ""),
        f"target training transitions {results['train_transitions']} "
        f"({results['train_contact_transitions']} with contact), free-space validation "
        f"transitions {results['validation_transitions']}",
        f"pre-trained model: validation mean error {results['pretrained']['validation_mean_error']:.4f}{u}, "
        f"training transitions below gamma {results['pretrained']['train_fraction_below_gamma']:.0%}",
    ]
    ref = results["pretrained"]
    if "source_validation_error_p97" in ref:
        lines.append(f"source validation error: mean {ref['source_validation_mean_error']:.4f}{u}, "
                     f"97th percentile {ref['source_validation_error_p97']:.4f}{u} (paper: gamma may be "
                     f"chosen there)")
    lines += ["", f"{'method':<18} {'mean error' + _unit_suffix(unit, brackets=True):>14} {'95% CI':>20} {'median':>8}   per-seed means"]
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
    lines.append(f"claim ({results['claim']}): {'HOLDS' if results['claim_holds'] else 'DOES NOT HOLD'}"
                 + (" - but this is a --small run, not a result" if config.small else ""))
    return "\n".join(lines) + "\n"


def make_figures(run_dir: Path, errors: dict, histories: dict, summary: dict, gamma: float,
                 pretrained_errors: np.ndarray, error_unit: str = "m") -> None:
    from focus_drake.learning.plots import _plt, draw_weight_histograms

    plt = _plt()
    unit = _unit_suffix(error_unit, brackets=True)
    methods = list(errors)
    # Fig. 3: per-transition validation errors per method (all seeds), mean and 95% CI
    fig, ax = plt.subplots(figsize=(6, 4.2))
    data = [errors[m].ravel() for m in methods] + [pretrained_errors]
    labels = methods + ["pre-trained\n(no adaptation)"]
    ax.boxplot(data, showfliers=False, widths=0.5)
    ax.set_xticks(range(1, len(labels) + 1), labels=labels)
    for i, m in enumerate(methods, start=1):
        mean = summary[m]["mean_error"]
        lo, hi = summary[m]["ci95"]
        ax.errorbar([i], [mean], yerr=[[mean - lo], [hi - mean]], fmt="o", color="C3", capsize=4,
                    label="mean, 95% CI" if i == 1 else None)
    ax.plot([len(labels)], [pretrained_errors.mean()], "o", color="C3")
    ax.axhline(gamma, color="k", ls="--", lw=0.8, label=f"gamma = {gamma:g}")
    ax.set_ylabel(f"one-step model error on free-space validation{unit}")
    ax.set_title("Validation error on D_ST after fine-tuning")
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
    axes[1].set_ylabel("fraction of training transitions with e < gamma")
    axes[1].set_ylim(0, 1)
    axes[1].legend(fontsize=8)
    axes[1].set_title("training data below gamma (mean, range: seeds)")
    fig.tight_layout()
    save_figure(fig, run_dir / "fig7_weights.png", dpi=130)
    plt.close(fig)

    # validation error per epoch (monitoring only)
    fig, ax = plt.subplots(figsize=(6, 4))
    for m in methods:
        curves = np.array([[r["val_mean_error"] for r in h["epochs"]] for h in histories[m]])
        ax.plot(curves.mean(axis=0), marker="o", ms=3, label=m)
    ax.set_xlabel("epoch")
    ax.set_ylabel(f"mean validation error{unit}")
    ax.set_title("Validation error during fine-tuning (mean over seeds)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, run_dir / "validation_error_per_epoch.png", dpi=130)
    plt.close(fig)
