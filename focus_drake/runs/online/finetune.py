"""Fine-tuning after an iteration (dynamics with the run's method, then the MDE): a plain function
so that a background process can run it.

Part of the package :mod:`focus_drake.runs.online`."""

import copy
import time
from pathlib import Path

import numpy as np

from focus_drake.data import atomic_write_json, staged_writes
from focus_drake.runs.online.config import OnlineConfig
from focus_drake.runs.online.episode import load_dynamics_checkpoint, load_mde_checkpoint
from focus_drake.runs.online.config import RunError
from focus_drake.runs.online.run_folder import (
    dynamics_path,
    _episode_transitions,
    iteration_record_path,
    mde_path,
    phi_steps_before,
    run_config,
)
from focus_drake.threads import use_thread_policy


def finetune_iteration(run_dir, iteration: int, progress: bool = False, pretrained=None) -> dict:
    """Fine-tune the dynamics and the MDE after ``iteration``'s episodes; writes
    models/dynamics_III.pt, models/mde_III.pt and iterations/iteration_III.json, replaced
    together when the step ends (data.staged_writes: on an error none is), the iteration
    record last: it marks the iteration done. A kill between the renames leaves checkpoints
    without a record, which the next run rolls back (run_folder.roll_back_unrecorded); nothing
    reads a checkpoint of an iteration without a record.

    ``pretrained``: the run's pre-trained model, loaded once by the run
    (:class:`~focus_drake.runs.online.loop.OnlineRun`); iteration 0 fine-tunes a copy of it
    (and each out-of-fold refit another), leaving it as it was. None: loaded from
    ``cfg.pretrained`` here (a background fine-tune's process)."""
    with staged_writes():
        return _finetune_iteration(run_dir, iteration, progress, pretrained)


def _finetune_iteration(run_dir, iteration: int, progress: bool = False, pretrained=None) -> dict:
    from focus_drake.domains.base import get_domain
    from focus_drake.learning.checkpoint import save_dynamics
    from focus_drake.learning.trainer import fine_tune

    run_dir = Path(run_dir)
    cfg = run_config(run_dir, pretrained)  # gamma and d_max: the run's resolved floats
    use_thread_policy(cfg.torch_threads)
    t0 = time.time()
    n_episodes = (iteration + 1) * cfg.episodes_per_iteration
    transitions = _episode_transitions(run_dir, n_episodes)
    prev = dynamics_path(run_dir, iteration - 1) if iteration > 0 else Path(cfg.pretrained)

    # The model this fine-tune starts from, read once; each fine-tune (this one, the MDE's
    # out-of-fold refits) trains a copy of it.
    start = pretrained if iteration == 0 and pretrained is not None else load_dynamics_checkpoint(prev, None)
    model = copy.deepcopy(start)
    domain = model.domain
    gamma, d_max = cfg.gamma, cfg.d_max
    record = {"iteration": iteration, "episodes": n_episodes,
              "transitions": 0 if transitions is None else len(transitions)}
    if transitions is not None:
        # Fine-tuning steps before this one, read once from the previous iteration's record. The
        # global counter needs it; with the per-fine-tune counter it is only recorded, so a run
        # folder written before the counter existed still resumes.
        try:
            before = phi_steps_before(run_dir, iteration)
        except RunError:
            if cfg.phi_counter == "global":
                raise
            before = None
        j0 = before if cfg.phi_counter == "global" else 0
        tc = dynamics_train_config(cfg, iteration, gamma, j0)
        model, history = fine_tune(model, transitions, cfg.finetune_method, domain, tc, progress=progress)
        record["dynamics_budget"] = {"epochs": tc.epochs, "repeat": tc.repeat, "examples": tc.examples,
                                     "trajectory_window": tc.trajectory_window,
                                     "steps": int(history.steps), "seconds": round(history.seconds, 2),
                                     # how the gradient through the rollouts was computed
                                     # (learning.bptt: "manual"; "autograd"; None: one-step)
                                     "backward": history.trajectory_backward_used,
                                     # non-finite batches (learning.trainer._finite_rows)
                                     "nonfinite_examples_dropped": int(history.nonfinite_examples_dropped),
                                     "nonfinite_steps_skipped": int(history.nonfinite_steps_skipped)}
        # fine-tuning steps of the run so far (the global phi counter of the next iteration)
        if before is not None:
            record["phi_steps_total"] = before + int(history.steps)
        record["phi_step_offset"] = int(j0)
        last = history.epochs[-1]
        record["dynamics"] = {k: last[k] for k in ("train_loss", "train_mean_error", "fraction_below_gamma",
                                                   "mean_weight", "phi", "step", "rollout_mean_error",
                                                   "rollout_fraction_below_gamma", "rollout_nonfinite_steps",
                                                   "weights_of") if k in last}
        # Per-epoch weight histograms and fractions below gamma (the paper's Fig. 7).
        record["dynamics_history"] = [
            {k: e.get(k) for k in ("step", "train_loss", "train_mean_error", "fraction_below_gamma",
                                   "mean_weight", "weight_hist", "rollout_mean_error",
                                   "rollout_fraction_below_gamma") if k in e} for e in history.epochs]
        record["fraction_below_gamma"] = float(
            np.mean(domain.distance(model.predict(transitions.states, transitions.actions),
                                    transitions.next_states) < gamma))
        record["gamma"] = float(gamma)
    save_dynamics(model, dynamics_path(run_dir, iteration), {"iteration": iteration, "method": cfg.method})
    if cfg.uses_mde and transitions is not None:
        def refit_dynamics(subset):
            """The fine-tune above on a subset of the data (the MDE's out-of-fold labels)."""
            return fine_tune(copy.deepcopy(start), subset, cfg.finetune_method, domain, tc)[0]

        record.update(finetune_mde(run_dir, cfg, iteration, domain, model, transitions, d_max,
                                   refit_dynamics, progress=progress))
    record["seconds"] = round(time.time() - t0, 2)
    atomic_write_json(iteration_record_path(run_dir, iteration), record)
    return record


# ---------------------------------------------------------------------------------------
# The MDE half (docs/online.md, "The MDE")
# ---------------------------------------------------------------------------------------
def finetune_mde(run_dir, cfg: OnlineConfig, iteration: int, domain, model, transitions, d_max,
                 refit_dynamics, progress: bool = False) -> dict:
    """Train (iteration 0 or no earlier MDE: from scratch) or fine-tune the MDE on labels from
    ``model``, the dynamics model just fine-tuned on ``transitions``; writes models/mde_III.pt.

    Before training, the previous iteration's MDE is checked on this iteration's episodes,
    which it has not seen (labelled with the dynamics model it was trained for, the one these
    episodes were planned with): the held-out calibration. ``refit_dynamics(transitions) ->
    model``: the same dynamics fine-tune on a subset (``mde_label_policy = "out_of_fold"``).
    Returns the record's ``mde`` (flat figures) and ``mde_calibration`` entries."""
    from focus_drake.learning.mde.estimator import ModelDeviationEstimator
    from focus_drake.learning.mde.calibration import calibration

    t0 = time.time()
    prev_mde = mde_path(run_dir, iteration - 1)
    first = not prev_mde.exists()
    held_out = None
    if first:
        mde = ModelDeviationEstimator(domain, cfg.mde_config(), _crop_spec(cfg, domain),
                                      scene=_scene_grid(cfg), seed=cfg.seed)
    else:
        mde = load_mde_checkpoint(prev_mde, domain)
        new = _iteration_transitions(run_dir, cfg, iteration)
        if new is not None:
            old_model = load_dynamics_checkpoint(dynamics_path(run_dir, iteration - 1), None)
            ds, contact, _ = mde_labels(cfg, domain, old_model.predict, new)
            held_out = calibration(mde.predict_on(ds), ds.labels, d_max, contact)
            held_out["mde_iteration"] = iteration - 1
    dataset, contact, info = mde_labels(cfg, domain, model.predict, transitions, refit_dynamics)
    hist = mde.train(dataset, epochs=cfg.mde_epochs_at(iteration, first),
                     seed=cfg.seed * 1000 + iteration, from_scratch=first, progress=progress)
    in_sample = calibration(mde.predict_on(dataset), dataset.labels, d_max, contact)
    # the model just fine-tuned, saved as dynamics_III beside it: the MDE's labels are its errors
    mde.save(mde_path(run_dir, iteration), {"iteration": iteration, "method": cfg.method},
             dynamics=model)
    summary = {
        "train_loss": float(hist["train_loss"][-1]) if hist.get("train_loss") else float("nan"),
        "label_mean": float(dataset.labels.mean()),
        # None (undefined) when no label is below d_max (learning.mde.calibration.accuracy_at_threshold)
        "accuracy_at_d_max": in_sample["accuracy_at_d_max"],
        "labels_below_d_max": in_sample["labels_below_d_max"],
        "predicted_below_d_max": in_sample["predicted_below_d_max"],
        "held_out_ratio_of_means": None if held_out is None else held_out.get("ratio_of_means"),
        "labels": cfg.mde_labels,
        "label_policy": cfg.mde_label_policy,
        "rollout_restarts": int(info.get("restarts", 0)),
        "from_scratch": first,
        "seconds": round(time.time() - t0, 2),
    }
    return {"mde": summary, "mde_calibration": {"in_sample": in_sample, "held_out": held_out}}


def mde_labels(cfg: OnlineConfig, domain, predict, transitions, refit_dynamics=None):
    """The MDE's training edges for ``transitions`` under the dynamics ``predict``: (dataset,
    contact (N,) of each edge, info). ``cfg.mde_labels``: "open_loop" rolls each episode out
    from its first state (:func:`focus_drake.learning.mde.dataset.open_loop_dataset`), "one_step"
    predicts each transition from its observed state. ``cfg.mde_label_policy = "out_of_fold"``
    labels the episodes of each of ``cfg.mde_label_folds`` folds with ``refit_dynamics`` of the
    other folds instead (None: in-sample)."""
    from focus_drake.learning.mde.dataset import MDEDataset, open_loop_dataset

    def label(sub, fn):
        if cfg.mde_labels == "open_loop":
            ds, info = open_loop_dataset(sub, domain, fn, window=cfg.dynamics_trajectory_window)
            return ds, np.asarray(sub.contact, bool)[info["rows"]], info
        return MDEDataset.from_transitions(sub, domain, fn), np.asarray(sub.contact, bool), {}

    episodes = np.unique(transitions.trajectory)
    if cfg.mde_label_policy != "out_of_fold" or refit_dynamics is None or len(episodes) < 2:
        return label(transitions, predict)
    folds = min(cfg.mde_label_folds, len(episodes))
    fold_of = {e: k % folds for k, e in enumerate(episodes)}  # interleaved: every fold spans the run
    which = np.array([fold_of[e] for e in transitions.trajectory])
    parts, contacts, restarts = [], [], 0
    for f in range(folds):
        fold_model = refit_dynamics(transitions.subset(which != f))
        ds, contact, info = label(transitions.subset(which == f), fold_model.predict)
        parts.append(ds)
        contacts.append(contact)
        restarts += int(info.get("restarts", 0))
    joined = MDEDataset(*(np.concatenate([getattr(p, k) for p in parts]) for k in
                          ("states", "actions", "next_states", "predicted_next", "labels")),
                        domain, np.concatenate([p.previous_errors for p in parts]))
    return joined, np.concatenate(contacts), {"restarts": restarts, "folds": folds}


def _iteration_transitions(run_dir, cfg: OnlineConfig, iteration: int):
    """The transitions of ``iteration``'s episodes alone (None if they executed nothing)."""
    from focus_drake.data import load_trajectory, trajectories_to_transitions, trajectory_path

    first = iteration * cfg.episodes_per_iteration
    trajs = [load_trajectory(trajectory_path(Path(run_dir) / "data", k))
             for k in range(first, first + cfg.episodes_per_iteration)]
    trajs = [{k: t[k] for k in ("states", "actions", "contact")} for t in trajs
             if t["actions"].shape[0] > 0]
    return trajectories_to_transitions(trajs) if trajs else None


def _crop_spec(cfg: OnlineConfig, domain):
    """The run's crop (mde_crop_size^3 at mde_crop_resolution) for a domain with voxels."""
    from focus_drake.learning.mde.config import resolve_config
    from focus_drake.voxels.crops import CropSpec

    if not resolve_config(cfg.mde_config(), domain).use_voxels:
        return None
    settings = dict(size=cfg.mde_crop_size, resolution=cfg.mde_crop_resolution,
                    env_oversample=CropSpec.oversample_for(cfg.mde_crop_resolution))
    return domain.crop_spec(**settings) or CropSpec.for_state_dim(domain.state_dim, **settings)


def dynamics_train_config(cfg: OnlineConfig, iteration: int, gamma: float, phi_step_offset: int = 0):
    """The TrainConfig of the dynamics fine-tune after ``iteration``: the run's budget
    (epochs at this iteration, repeats, batch) and kind of examples, the same for every method
    (docs/online.md "The fine-tune")."""
    from focus_drake.learning.trainer import TrainConfig

    trajectory = cfg.dynamics_training == "trajectory"
    return TrainConfig(epochs=cfg.dynamics_epochs_at(iteration), batch_size=cfg.dynamics_batch_size,
                       lr=cfg.dynamics_lr, phi=cfg.phi, gamma=gamma,
                       seed=cfg.seed * 1000 + iteration, phi_step_offset=phi_step_offset,
                       examples="trajectories" if trajectory else "windows", horizon=1,
                       trajectory_window=cfg.dynamics_trajectory_window, repeat=cfg.dynamics_repeat)


_SCENE_GRIDS = {}


def _scene_grid(cfg: OnlineConfig):
    """The voxel grid of the static target scene (cached on disk by focus_drake.voxels)."""
    if cfg.scenario not in _SCENE_GRIDS:
        from focus_drake.domains.registry import make_environment

        env = make_environment(cfg.scenario)
        _SCENE_GRIDS[cfg.scenario] = env.scene_voxels()  # None: a scene without obstacles
    return _SCENE_GRIDS[cfg.scenario]


def _background_finetune(run_dir, iteration, parent_pid):
    """The asynchronous fine-tuning child: dies with the run's process (kill -9 included)."""
    from focus_drake.locks import exit_with_parent

    exit_with_parent(parent_pid)
    finetune_iteration(run_dir, iteration)
