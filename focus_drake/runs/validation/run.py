"""The offline validation run (:func:`run_validation`): pre-train or load, fine-tune every method
for every seed, measure, and write the run folder."""

import time
from pathlib import Path

import numpy as np

from focus_drake.data import (
    atomic_save_npz,
    atomic_write_bytes,
    atomic_write_json,
    staged_writes,
    package_versions,
)
from focus_drake.domains.base import unit_suffix
from focus_drake.errors import ExistingOutputError, TrainingError, one_line
from focus_drake.runs.validation.config import ValidationConfig, unused_settings
from focus_drake.runs.validation.data import dataset_summary, figure_scene, prepare_datasets, validation_set
from focus_drake.runs.validation.figures import make_figures
from focus_drake.runs.validation.report import CLAIM, claim_verdict, format_report
from focus_drake.runs.stats import bootstrap_mean_ci, paired_tests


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


def run_validation(config: ValidationConfig, run_dir, progress: bool = True, log=print,
                   pretrained=None) -> dict:
    """Run the whole experiment into ``run_dir`` (see module docstring); returns results.
    ``pretrained``: the model of ``config.pretrained_model`` already loaded (the command's
    check loaded it): used, not loaded again (its domain must be the target data's); None:
    loaded here."""
    from focus_drake.learning.checkpoint import CheckpointError, load_dynamics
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
    if config.pretrained_model is not None:  # as dataset_plan
        if pretrained is None:
            model = load_dynamics(config.pretrained_model, domain_name)
        elif pretrained.domain.name != domain_name:  # load_dynamics's refusal, in its words
            from focus_drake.paths import resolve_model_path

            raise CheckpointError(f"{resolve_model_path(config.pretrained_model)}: field 'domain' is "
                                  f"'{pretrained.domain.name}' but a '{domain_name}' model was "
                                  f"asked for")
        else:
            model = pretrained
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
    u = unit_suffix(domain.error_unit)
    # gamma: --gamma if given, else the pre-trained checkpoint's calibrated value (the p97 of its
    # held-out source error), else the domain's (a checkpoint from before calibration)
    thresholds = resolve_thresholds(model, domain, gamma=config.gamma, checkpoint=model_path)
    gamma = thresholds["gamma"]
    log(f"gamma {gamma:.4g} ({thresholds['gamma_source']})")
    timings["pretrain"] = time.time() - t0

    # -- data
    train = load_folders([folders["target_train"]])
    train = train.subset(usable_mask(train))
    val, available_validation = validation_set(load_folders([folders["target_validation"]]),
                                               config.validation_transitions, seed=config.collect_seeds[2])
    source_reference = {}
    if folders.get("source"):
        src = load_folders([folders["source"]])
        _, src_val = split_by_trajectory(src, config.pretrain_validation_fraction,
                                         seed=config.collect_seeds[0])
        if src_val is not None and config.pretrained_model is None:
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
    diverged: dict[str, list] = {}  # baseline -> [{"seed", "error"}]: fine-tunes that stopped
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
            try:
                tuned, history = fine_tune(model, train, method, domain, cfg, validation=val,
                                           progress=progress, in_place=False)
            except TrainingError as err:
                if method == "focus":  # the comparison is FOCUS's: nothing left to compare
                    raise
                diverged.setdefault(method, []).append({"seed": seed, "error": one_line(err)})
                log(f"seed {seed} {method:>17}: diverged ({one_line(err)})")
                continue
            errors[method][si], _ = one_step_errors(tuned, val)
            histories[method].append({"seed": seed, **history.to_dict()})
            log(f"seed {seed} {method:>17}: validation mean error {errors[method][si].mean():.4f}{u} "
                f"({history.seconds:.1f} s)")
    timings["fine_tune"] = time.time() - t0
    # A baseline whose fine-tune diverged in any seed is left out of the statistics, the tests
    # and the figures (its finished seeds would be a selected subset), and recorded in
    # results["diverged"] with what finished; the claim is then not tested against it.
    diverged_record = {}
    for m, seeds_failed in diverged.items():
        failed = {d["seed"] for d in seeds_failed}
        finished = [(s, float(errors[m][si].mean())) for si, s in enumerate(config.seeds) if s not in failed]
        diverged_record[m] = {"seeds": [d["seed"] for d in seeds_failed], "errors": [d["error"] for d in seeds_failed],
                              "finished_seeds": [s for s, _ in finished],
                              "finished_mean_error": [e for _, e in finished]}
        del errors[m], histories[m]
    compared = [m for m in config.methods if m not in diverged]

    # -- statistics
    summary = {}
    for m in compared:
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
    tests = {b: paired_tests(errors["focus"], errors[b]) for b in compared if b != "focus"}
    by_initial = initial_error_breakdown(errors, e_val0, gamma)
    holds = claim_verdict(summary, tests, diverged_record)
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
        "datasets_used": {k: dataset_summary(f) for k, f in folders.items() if f},
        "unused_settings": unused_settings(config),
        "validation_transitions_available": int(available_validation),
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
        # True / False; None: it held against every baseline compared, but a baseline was not
        # run (config methods) or diverged, so the claim as stated was not tested
        "claim_holds": holds,
        "claim": CLAIM,
        "diverged": diverged_record,
        "seeds": list(config.seeds),
        "timings_seconds": {k: round(v, 2) for k, v in timings.items()},
        "versions": package_versions(),
    }
    report = format_report(results, config)
    # The outputs are one step (data.staged_writes): a full disk at the last figure replaces
    # none of them; results.json, which says the run finished, becomes visible last.
    with staged_writes():
        atomic_save_npz(run_dir / "errors.npz", **{m: errors[m] for m in compared},
                        seeds=np.asarray(config.seeds), pretrained=e_val0)
        atomic_write_json(run_dir / "histories.json", histories)
        make_figures(run_dir, errors, histories, summary, gamma, e_val0, domain.error_unit,
                     scene=figure_scene(results["datasets_used"].get("target_validation"), config))
        atomic_write_bytes(run_dir / "report.txt", report.encode())
        atomic_write_json(run_dir / "results.json", results)
    log(report)
    return results
