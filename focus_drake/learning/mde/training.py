"""Training an MDE: the paper's loss (:func:`mde_loss`), the first layer of a training batch
without dense crops, and mini-batch Adam (:func:`train_mde`)."""

from __future__ import annotations

import time

import numpy as np
import torch
from torch import nn

from focus_drake.learning.mde.features import mde_features
from focus_drake.voxels.crops import CROP_CHANNELS, crop_centres


def mde_loss(predicted: torch.Tensor, labels: torch.Tensor, k: float = 10.0) -> torch.Tensor:
    """mean((d_hat - d)^2 * exp(-k d)): the paper's MDE loss (k_MDE = 10)."""
    return ((predicted - labels) ** 2 * torch.exp(-k * labels)).mean()


def training_first_layer(mde: ModelDeviationEstimator, states: np.ndarray) -> torch.Tensor:
    """The first patch level's pre-activation (B, cells, c1) for training, differentiable in
    its weights, without the dense 4-channel crops: the environment channel's patches times
    its weights (one matrix product a quarter of the dense one's size), plus the weight column
    of each voxel the rope or a gripper occupies (an index_add), plus the bias. Equal to
    ``levels[0]`` on :meth:`ModelDeviationEstimator.crops` up to float32 summation order;
    with a 32^3 crop most of training's time was building and multiplying those crops."""
    from focus_drake.voxels.patches import environment_patches, occupied_voxels

    enc = mde.net.cnn
    layer, f = enc.levels[0], enc.factors[0]
    spec, layout = mde.crop_spec, enc.layout
    b, c1, patch = states.shape[0], layer.out_features, f ** 3
    cells = spec.size ** 3 // patch
    # Linear input order within a patch: (voxel, channel), channels last (see PatchEncoder).
    w = layer.weight.view(c1, patch, len(CROP_CHANNELS))
    centres = crop_centres(states, spec)
    first = layer.bias.expand(b * cells, c1)
    if mde.scene is not None:
        env = torch.from_numpy(environment_patches(states, spec, mde.scene, layout, centres))
        first = first + (env.view(b * cells, patch) @ w[:, :, 0].T)
    rows, cols = [], []
    for channel, (bi, flat) in enumerate(occupied_voxels(states, spec, layout, centres), start=1):
        rows.append(torch.from_numpy(bi * cells + flat // patch))
        cols.append(w[:, torch.from_numpy(flat % patch), channel].T)
    first = first.index_add(0, torch.cat(rows), torch.cat(cols))
    return first.view(b, cells, c1)


def dataset_features(mde: ModelDeviationEstimator, dataset: MDEDataset) -> np.ndarray:
    """The state-MLP features (N, F) of a dataset's edges (float64): :func:`mde_features`,
    then the previous error when ``mde`` reads it."""
    feats = mde_features(mde.domain, dataset.states, dataset.actions, dataset.predicted_next)
    if mde.uses_previous_error:
        feats = np.concatenate([feats, dataset.previous_errors[:, None]], axis=1)
    return feats


def train_mde(mde: ModelDeviationEstimator, dataset: MDEDataset, epochs: int = 10,
              validation: MDEDataset | None = None, seed: int = 0, from_scratch: bool = False,
              max_seconds: float | None = None, progress: bool = False) -> dict:
    """Mini-batch Adam on :func:`mde_loss` (see :meth:`ModelDeviationEstimator.train`)."""
    if len(dataset) == 0:
        raise ValueError("train_mde: the dataset is empty")
    if dataset.domain.name != mde.domain.name:
        raise ValueError(f"train_mde: dataset domain '{dataset.domain.name}' differs from the "
                         f"MDE's '{mde.domain.name}'")
    cfg = mde.config
    if from_scratch:
        # type(mde): the estimator class, which imports this module (no import back)
        fresh = type(mde)(mde.domain, cfg, mde.crop_spec, mde.scene, seed=seed)
        mde.net = fresh.net
        mde.normalised = False
    mde._sparse = None  # the weights are about to change
    if not mde.normalised:
        mde.fit_normalisation(dataset)
    rng = np.random.default_rng(seed)
    opt = torch.optim.Adam(mde.net.parameters(), lr=cfg.lr)
    # Features are cheap to precompute once; crops are built per batch (16 kB a sample).
    all_feats = torch.from_numpy(dataset_features(mde, dataset).astype(np.float32))
    labels = torch.from_numpy(dataset.labels.astype(np.float32))
    history = {"train_loss": [], "val_loss": [], "seconds": 0.0}
    start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=epochs, desc="MDE", unit="epoch")
    for _ in range(epochs):
        mde.net.train()
        order = rng.permutation(len(dataset))
        total, count = 0.0, 0
        for i in range(0, len(order), cfg.batch_size):
            idx = order[i:i + cfg.batch_size]
            if mde.crop_spec is None:
                pred = mde.net(all_feats[idx])
            elif mde.sparse_training:
                pred = mde.net(all_feats[idx],
                               first_layer=training_first_layer(mde, dataset.states[idx]))
            else:
                pred = mde.net(all_feats[idx], torch.from_numpy(mde.crops(dataset.states[idx])))
            loss = mde_loss(pred, labels[idx], cfg.k)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip:
                nn.utils.clip_grad_norm_(mde.net.parameters(), cfg.grad_clip)
            opt.step()
            total += float(loss.detach()) * len(idx)
            count += len(idx)
        history["train_loss"].append(total / count)
        if validation is not None:
            history["val_loss"].append(mde.loss_on(validation))
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{total / count:.3g}")
        if max_seconds is not None and time.perf_counter() - start > max_seconds:
            break
    if bar is not None:
        bar.close()
    history["seconds"] = time.perf_counter() - start
    mde.net.eval()
    return history
