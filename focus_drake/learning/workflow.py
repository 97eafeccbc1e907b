"""Dataset folders in, checkpoints and figures out: the steps behind ``focus-drake pretrain``
and ``focus-drake adapt`` (and the offline validation), without any command-line parsing.

Files written next to a checkpoint ``model.pt``: ``model.history.json`` (every epoch record and
the config) and ``model.loss.png`` (pre-training) or ``model.weights.png`` (fine-tuning).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from focus_drake.checks.fields import load_json
from focus_drake.data import Transitions, atomic_write_json, load_transitions, read_manifest, staged_writes
from focus_drake.domains.base import get_domain
from focus_drake.errors import DataError
from focus_drake.learning.checkpoint import load_dynamics, save_dynamics
from focus_drake.learning.dynamics import DynamicsConfig, DynamicsModel
from focus_drake.learning.plots import plot_loss_curves, plot_training_weights
from focus_drake.learning.thresholds import DEFAULT_PERCENTILE, calibrate, resolve_thresholds
from focus_drake.learning.rollouts import usable_mask
from focus_drake.learning.trainer import (
    TrainConfig, TrainHistory, fine_tune, one_step_errors, pretrain, split_by_trajectory,
)


def sidecar(checkpoint: str | Path, suffix: str) -> Path:
    """``runs/model.pt`` -> ``runs/model.<suffix>``."""
    checkpoint = Path(checkpoint)
    return checkpoint.with_name(checkpoint.stem + "." + suffix)


def dataset_domain(folders) -> str:
    """The domain recorded in the datasets' manifests ("rope" when a manifest does not say);
    folders of different domains are an error."""
    names = {read_manifest(f).get("domain", "rope") for f in folders}
    if len(names) != 1:
        raise DataError(f"datasets {list(map(str, folders))} mix domains {sorted(names)}")
    return names.pop()


def dataset_domain_object(folders):
    """The :class:`~focus_drake.domains.base.Domain` of the datasets: the manifests' domain with the
    parameters they record (rope: the number of points; water: the distance weights). A manifest
    written before parameters were recorded gives the domain's defaults. Folders that disagree
    are an error naming the folders."""
    name = dataset_domain(folders)
    domain = get_domain(name)
    recorded = {str(f): read_manifest(f).get("domain_parameters") or domain.parameters()
                for f in folders}
    distinct = {json.dumps(p, sort_keys=True) for p in recorded.values()}
    if len(distinct) != 1:
        raise DataError(f"datasets {list(map(str, folders))} record different {name} domain "
                        f"parameters (field 'domain_parameters' of their manifests)")
    first = next(iter(recorded))
    try:
        return domain.with_parameters(recorded[first])
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"{first}: manifest field 'domain_parameters': {exc}") from None


def load_folders(folders) -> Transitions:
    """All transitions of one or more dataset folders; trajectory ids stay distinct."""
    parts, offset, seen = [], 0, {}
    for folder in folders:
        tr = load_transitions(folder, seen)  # a trajectory given twice, across folders too
        tr.trajectory = tr.trajectory + offset
        offset = int(tr.trajectory.max()) + 1
        parts.append(tr)
    return parts[0] if len(parts) == 1 else Transitions.concatenate(parts)


def _seed_everything(seed: int) -> None:
    torch.manual_seed(int(seed))
    np.random.seed(int(seed) % (2**32))


def _folders(data) -> list[Path]:
    return [Path(d) for d in ([data] if isinstance(data, (str, Path)) else data)]


def calibrate_model(model: DynamicsModel, heldout: Transitions, percentile: float, **provenance) -> dict:
    """Calibrated thresholds of ``model`` on held-out source transitions (executed ones only);
    stored on the model (``model.thresholds``) and returned."""
    heldout = heldout.subset(usable_mask(heldout))
    errors, _ = one_step_errors(model, heldout)
    model.thresholds = calibrate(errors, model.domain, percentile,
                                 heldout_trajectories=int(len(np.unique(heldout.trajectory))),
                                 **provenance)
    return model.thresholds


def pretrain_from_folders(data, out, train_config: TrainConfig, dynamics_config: DynamicsConfig,
                          validation_fraction: float = 0.1, split_seed: int = 0,
                          progress: bool = True, calibration_data=None,
                          percentile: float = DEFAULT_PERCENTILE) -> tuple[DynamicsModel, TrainHistory]:
    """Pre-train on source dataset folder(s); writes the checkpoint ``out``, its history JSON and
    the loss-curve PNG next to it.

    Held-out data (validation curves and the calibration of gamma / d_max, see
    :mod:`focus_drake.learning.thresholds`): ``calibration_data`` folder(s) if given (then every
    transition of ``data`` trains), else a by-trajectory split of ``validation_fraction`` of the
    trajectories (seed ``split_seed``). With neither, the checkpoint has no thresholds."""
    folders = _folders(data)
    domain = dataset_domain_object(folders)
    transitions = load_folders(folders)
    if calibration_data:
        cal_folders = _folders(calibration_data)
        if dataset_domain(cal_folders) != domain.name:
            raise DataError(f"calibration data {list(map(str, cal_folders))} is not {domain.name} data")
        overlap = {f.resolve() for f in folders} & {f.resolve() for f in cal_folders}
        if overlap:
            raise DataError(f"calibration data must be held out: {sorted(map(str, overlap))} is also "
                             "training data")
        train, val = transitions, load_folders(cal_folders)
        how = f"calibration folder(s) {[str(f) for f in cal_folders]}"
    else:
        train, val = split_by_trajectory(transitions, validation_fraction, seed=split_seed)
        how = (f"{validation_fraction:g} of the trajectories of the training folders held out "
               f"(split seed {split_seed})")
    _seed_everything(train_config.seed)
    model = DynamicsModel(domain, dynamics_config)
    history = pretrain(model, train, domain, train_config, validation=val, progress=progress)
    if val is not None and len(val):
        calibrate_model(model, val, percentile, how=how,
                        data=[str(f) for f in folders],
                        calibration_data=[str(f) for f in _folders(calibration_data)] if calibration_data else None)
    meta = {
        "kind": "pretrain",
        "data": [str(f) for f in folders],
        "train_transitions": len(train),
        "validation_transitions": 0 if val is None else len(val),
        "validation_trajectories": [] if val is None else sorted(int(t) for t in np.unique(val.trajectory)),
        "train_config": train_config.to_dict(),
        "dynamics_config": model.config.to_dict(),
        "final_epoch": history.epochs[-1],
        "seconds": history.seconds,
    }
    if model.thresholds is not None:
        meta["thresholds"] = model.thresholds
    with staged_writes():  # the checkpoint, its history and figure replaced together, or none;
        atomic_write_json(sidecar(out, "history.json"), {**meta, "history": history.to_dict()})
        plot_loss_curves(history, sidecar(out, "loss.png"), title=f"pre-training {Path(out).name}",
                         error_unit=domain.error_unit)
        save_dynamics(model, out, meta)  # replaced last: never newer than its sidecars
    return model, history


def adapt_from_folders(model_path, data, out, method: str, train_config: TrainConfig,
                       progress: bool = True,
                       model: DynamicsModel | None = None) -> tuple[DynamicsModel, TrainHistory]:
    """Fine-tune a checkpoint on target dataset folder(s) with ``method``; writes ``out``, its
    history JSON and the weights figure next to it. ``model``: the checkpoint ``model_path``
    already loaded into the data's domain (the command's check loaded it), fine-tuned in
    place; None: loaded here."""
    folders = [Path(d) for d in ([data] if isinstance(data, (str, Path)) else data)]
    if model is None:
        model = load_dynamics(model_path, dataset_domain_object(folders))
    thresholds = resolve_thresholds(model, model.domain, gamma=train_config.gamma,
                                    checkpoint=str(model_path))
    train_config = TrainConfig(**{**train_config.to_dict(), "gamma": thresholds["gamma"]})
    transitions = load_folders(folders)
    _seed_everything(train_config.seed)
    model, history = fine_tune(model, transitions, method, model.domain, train_config, progress=progress)
    meta = {
        "kind": "adapt",
        "method": method,
        "gamma": thresholds["gamma"],
        "gamma_source": thresholds["gamma_source"],
        "source_model": str(model_path),
        "data": [str(f) for f in folders],
        "train_transitions": len(transitions),
        "train_config": train_config.to_dict(),
        "final_epoch": history.epochs[-1],
        "seconds": history.seconds,
    }
    with staged_writes():  # the checkpoint, its history and figure replaced together, or none;
        atomic_write_json(sidecar(out, "history.json"), {**meta, "history": history.to_dict()})
        plot_training_weights(history, sidecar(out, "weights.png"), title=f"adapt {Path(out).name}")
        save_dynamics(model, out, meta)  # replaced last: never newer than its sidecars
    history.thresholds = thresholds  # which gamma was used, and from where (for the command's output)
    return model, history


def read_history(checkpoint) -> dict:
    return load_json(sidecar(checkpoint, "history.json").read_text())
