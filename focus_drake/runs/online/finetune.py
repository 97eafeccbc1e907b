"""Fine-tuning after an iteration (dynamics with the run's method, then the MDE): a plain function
so that a background process can run it.

Part of the package :mod:`focus_drake.runs.online` (also importable as ``focus_drake.online``)."""

import time
from pathlib import Path

import numpy as np

from focus_drake.data import atomic_write_json
from focus_drake.runs.online.config import OnlineConfig
from focus_drake.runs.online.episode import load_dynamics_checkpoint, load_mde_checkpoint
from focus_drake.runs.online.run_folder import (
    RunError,
    dynamics_path,
    _episode_transitions,
    iteration_record_path,
    mde_path,
    phi_steps_before,
    read_config,
)
from focus_drake.threads import use_thread_policy


def finetune_iteration(run_dir, iteration: int, progress: bool = False) -> dict:
    """Fine-tune the dynamics and the MDE after ``iteration``'s episodes; writes
    models/dynamics_III.pt, models/mde_III.pt and iterations/iteration_III.json."""
    from focus_drake.domains import get_domain
    from focus_drake.learning.checkpoint import save_dynamics
    from focus_drake.learning.mde import MDEConfig, MDEDataset, ModelDeviationEstimator
    from focus_drake.learning.thresholds import model_d_max, model_gamma
    from focus_drake.learning.trainer import fine_tune

    run_dir = Path(run_dir)
    cfg = read_config(run_dir)
    use_thread_policy(cfg.torch_threads)
    t0 = time.time()
    n_episodes = (iteration + 1) * cfg.episodes_per_iteration
    transitions = _episode_transitions(run_dir, n_episodes)
    prev = dynamics_path(run_dir, iteration - 1) if iteration > 0 else Path(cfg.pretrained)
    model = load_dynamics_checkpoint(prev, None)
    domain = model.domain
    # every fine-tuned checkpoint carries the pre-trained model's calibrated thresholds
    gamma = model_gamma(model, domain) if cfg.gamma is None else cfg.gamma
    d_max = model_d_max(model, domain) if cfg.d_max is None else cfg.d_max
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
                                     "steps": int(history.steps), "seconds": round(history.seconds, 2)}
        # fine-tuning steps of the run so far (the global phi counter of the next iteration)
        if before is not None:
            record["phi_steps_total"] = before + int(history.steps)
        record["phi_step_offset"] = int(j0)
        last = history.epochs[-1]
        record["dynamics"] = {k: last[k] for k in ("train_loss", "train_mean_error", "fraction_below_gamma",
                                                   "mean_weight", "phi", "step", "rollout_mean_error",
                                                   "rollout_fraction_below_gamma", "weights_of") if k in last}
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
        prev_mde = mde_path(run_dir, iteration - 1)
        first = not prev_mde.exists()
        if first:
            mde = ModelDeviationEstimator(domain, MDEConfig(lr=cfg.mde_lr), scene=_scene_grid(cfg),
                                          seed=cfg.seed)
        else:
            mde = load_mde_checkpoint(prev_mde, domain)
        # Labels from the CURRENT (just fine-tuned) dynamics model.
        dataset = MDEDataset.from_transitions(transitions, domain, model.predict)
        hist = mde.train(dataset, epochs=cfg.mde_epochs_at(iteration, first),
                         seed=cfg.seed * 1000 + iteration, from_scratch=first, progress=progress)
        predicted = mde.predict_error(dataset.states, dataset.actions, dataset.predicted_next)
        record["mde"] = {
            "train_loss": float(hist["train_loss"][-1]) if hist.get("train_loss") else float("nan"),
            "label_mean": float(dataset.labels.mean()),
            "accuracy_at_d_max": float(np.mean((predicted < d_max) == (dataset.labels < d_max))),
            "from_scratch": first,
        }
        mde.save(mde_path(run_dir, iteration), {"iteration": iteration, "method": cfg.method})
    record["seconds"] = round(time.time() - t0, 2)
    atomic_write_json(iteration_record_path(run_dir, iteration), record)
    return record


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
        from focus_drake.runs.registry import make_environment

        env = make_environment(cfg.scenario)
        _SCENE_GRIDS[cfg.scenario] = env.scene_voxels()  # None: a scene without obstacles
    return _SCENE_GRIDS[cfg.scenario]


def _background_finetune(run_dir, iteration, parent_pid):
    """The asynchronous fine-tuning child: dies with the run's process (kill -9 included)."""
    from focus_drake.locks import exit_with_parent

    exit_with_parent(parent_pid)
    finetune_iteration(run_dir, iteration)
