"""The model deviation estimator (MDE): a network that predicts the dynamics model's error.

Given a state s, an action a and the dynamics model's prediction s_hat' of the next state, the
MDE predicts d = domain.distance(s_hat', s') where s' is the observed next state. The planner
rejects transitions whose predicted error exceeds the domain's d_max.

Network (pure torch, no Drake):

* voxel branch (optional, :attr:`MDEConfig.use_voxels`): a local crop around the rope centroid
  (channels environment, rope, left gripper, right gripper; :mod:`focus_drake.voxels`) through
  a 3-D CNN of non-overlapping patch convolutions (kernel = stride: 4, then 2). The crop is
  built directly in patch order (:class:`focus_drake.voxels.PatchLayout`), so each
  convolution is a reshape and one matrix product with 256-long rows, which runs near the
  CPU's matmul peak (small-channel Conv3d kernels run at a few GFLOP/s here). The default crop
  (16^3 at 0.05 m, 0.8 m wide) costs about 1.5 MFLOP a sample;
* state branch: an MLP over the normalised features [centred state, action delta, centred
  predicted next state, predicted next state minus state] (the last one keeps the predicted
  motion of the reference point, which centring removes), then the previous error if the
  config reads it;
* head: an MLP over both, softplus output times a label scale (so d_hat >= 0 and starts near
  the typical label), or the same scale on a linear output (:attr:`MDEConfig.output`).

Loss: mean((d_hat - d)^2 * exp(-k d)) with k = 10 (the paper's k_MDE): large errors matter less,
as only the region below d_max must be accurate. Adam, lr 5e-4, batch 32 (the original's).

Labels come from the CURRENT dynamics model, recomputed whenever it changes (the original
kept stale labels). Two kinds: one-step (:meth:`MDEDataset.from_transitions`,
:func:`relabel`: each transition predicted from its observed state) and open-loop
(:func:`open_loop_dataset`, the original's ``make_mde_dataset(step=999)``: each episode rolled
out from its first state, the edge's start state being the prediction, with the error of that
state as the "previous error" input, :attr:`MDEConfig.previous_error_input`). A planner passes
the parent node's predicted error there (:mod:`focus_drake.planning.mde_inputs`).
:func:`calibration` compares predictions with labels (docs/online.md, "The MDE").
"""


import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import nn

from focus_drake.checks.fields import check_choice
from focus_drake.domains.base import Domain, get_domain
from focus_drake.numba_compile import kernel_array
from focus_drake.voxels import (CROP_CHANNELS, CropSpec, PatchLayout, VoxelGrid,
                                crop_base_index, crop_centres, crop_voxel_indices,
                                environment_grid, flat_tables, patch_crops, rope_samples)
from focus_drake.yaml_config import KeepsTuples

CHECKPOINT_FORMAT = "focus_drake.mde"
CHECKPOINT_VERSION = 1

DynamicsPredict = Callable[[np.ndarray, np.ndarray], np.ndarray]

# The output layer's forms (MDEConfig.output).
MDE_OUTPUTS = ("softplus", "linear")


# ---------------------------------------------------------------------------------------
# Config and data
# ---------------------------------------------------------------------------------------
@dataclass
class MDEConfig(KeepsTuples):
    """Hyperparameters of the MDE network and its training.

    Attributes:
        use_voxels: use the voxel-crop branch (needs a CropSpec). None (default): on for the
            rope domain, off for domains without a scene grid (such as water); the estimator
            stores the resolved value.
        patch_levels: (factor, channels) of each patch convolution, finest first: a Conv3d
            with kernel = stride = factor and that many output channels, then ReLU. The crop
            size must be divisible by the product of the factors.
        voxel_features: width of the linear layer after the flattened CNN output.
        mlp_hidden: hidden widths of the state MLP.
        head_hidden: hidden width of the head.
        k: loss weight exponent, weight exp(-k d) (paper: 10).
        lr, batch_size: Adam learning rate and mini-batch (original: 5e-4, 32).
        grad_clip: max gradient norm (None: off).
        previous_error_input: feed the previous step's error as one more input feature (the
            original's ``use_prev_error``, ``mde/hparams/rope.hjson``; ``torch_mde.py`` line
            192): in training the label of the step before (0 at an episode's first step), in
            planning the parent node's predicted error (0 at the root). False: the one-step
            MDE, whose inputs are the transition alone.
        output: ``"softplus"``: d_hat = softplus(head) x label scale (never negative, starts at
            the mean label); ``"linear"``: d_hat = (head + log 2) x label scale, the original's
            linear output layer (``torch_mde.py`` lines 108 and 213) with the same scale.

    Loads and dumps with pydrake's ``yaml_load_typed``/``yaml_dump_typed``
    (:mod:`focus_drake.yaml_config`); ``patch_levels`` and ``mlp_hidden`` are tuples at run time.
    """

    _tuple_fields = ("patch_levels", "mlp_hidden")

    use_voxels: bool | None = None
    patch_levels: list[list[int]] = ((4, 32), (2, 64))
    voxel_features: int = 128
    mlp_hidden: list[int] = (256, 256)
    head_hidden: int = 128
    k: float = 10.0
    lr: float = 5e-4
    batch_size: int = 32
    grad_clip: float | None = 1.0
    previous_error_input: bool = False
    output: str = "softplus"

    def __post_init__(self):
        object.__setattr__(self, "patch_levels",
                           tuple((int(f), int(c)) for f, c in self.patch_levels))
        object.__setattr__(self, "mlp_hidden", tuple(int(c) for c in self.mlp_hidden))
        if any(f < 1 or c < 1 for f, c in self.patch_levels):
            raise ValueError(f"MDEConfig.patch_levels must be positive, got {self.patch_levels}")
        for name in ("voxel_features", "head_hidden"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"MDEConfig.{name} must be >= 1, got {getattr(self, name)}")
        if any(c < 1 for c in self.mlp_hidden):
            raise ValueError(f"MDEConfig.mlp_hidden must be positive, got {self.mlp_hidden}")
        if self.output not in MDE_OUTPUTS:
            raise ValueError(f"MDEConfig.output: unknown '{self.output}'; known: "
                             f"{', '.join(MDE_OUTPUTS)}")

    @property
    def patch_factors(self) -> tuple:
        """Layout factors, coarse to fine (see PatchLayout)."""
        return tuple(f for f, _ in reversed(self.patch_levels))

    @staticmethod
    def from_dict(d: dict) -> "MDEConfig":
        known = set(MDEConfig.__dataclass_fields__)
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"MDEConfig: unknown fields {unknown}")
        return MDEConfig(**d)


def patch_levels_for(size: int) -> tuple:
    """Patch levels for a crop of ``size`` (a multiple of 4) voxels per side: one patch
    convolution of factor size / 4 to 32 channels (4^3 cells, whatever the resolution), then
    a 2^3 one to 64 channels (16 -> the default ((4, 32), (2, 64)); 32 -> ((8, 32), (2, 64))).

    Why this shape: the first level is never computed densely at inference
    (:class:`SparseFirstLayer`: the scene's share is a precomputed table, the rope and grippers
    add a weight column per occupied voxel), so a finer crop costs the planner little as long
    as the cells after it stay 4^3; only the table (once per weights) and training, which
    builds dense crops, grow with size^3. A 4^3 first level on a 32^3 crop (8^3 cells) made
    each distinct start state about 9x dearer (docs/online.md, "The MDE")."""
    size = int(size)
    if size < 4 or size % 4:
        raise ValueError(f"patch_levels_for: the crop size must be a multiple of 4, got {size}")
    return ((size // 4, 32), (2, 64))


def resolve_config(config: MDEConfig, domain: Domain) -> MDEConfig:
    """``config`` with ``use_voxels=None`` replaced by the domain's default (rope: True)."""
    if config.use_voxels is None:
        return replace(config, use_voxels=domain.name == "rope")
    return config


def voxel_crop_spec(domain: Domain, config: MDEConfig, crop_spec: CropSpec | None) -> CropSpec | None:
    """The crop spec of an estimator of ``config`` (resolved, :func:`resolve_config`) for
    ``domain``: None without voxels, else ``crop_spec`` or the defaults for the domain's state
    size (CropSpec.for_state_dim). ValueError if it does not fit the domain's states or the
    patch levels. :class:`ModelDeviationEstimator` calls it, and so does its loader first, to
    name the field of a bad file."""
    if not config.use_voxels:
        return None
    dim = domain.state_dim
    if crop_spec is None and (dim < 15 or (dim - 6) % 3):
        raise ValueError(f"the voxel crops need states of rope points then two grippers "
                         f"(3 N + 6 entries, N >= 3); domain '{domain.name}' has "
                         f"{dim}; set MDEConfig.use_voxels=False for a domain without voxels")
    crop_spec = crop_spec or CropSpec.for_state_dim(dim)
    needed = max(3 * crop_spec.num_points, crop_spec.left_gripper + 3, crop_spec.right_gripper + 3)
    if needed > dim:
        raise ValueError(f"CropSpec needs state entries up to {needed}, domain "
                         f"'{domain.name}' has {dim}; set "
                         "MDEConfig.use_voxels=False for a domain without voxels")
    PatchLayout(crop_spec.size, config.patch_factors)  # the patch levels must divide the crop
    return crop_spec


@dataclass
class MDEDataset:
    """Edges with the dynamics model's predictions and the resulting error labels.

    Attributes:
        states, actions, next_states: (N, S), (N, A), (N, S): the edge's start state as the
            MDE sees it, the action and the observed next state. With one-step labels
            (:meth:`from_transitions`) ``states`` is the observed state; with open-loop labels
            (:func:`open_loop_dataset`) it is the model's open-loop prediction, as a planner's
            tree node is.
        predicted_next: (N, S) the dynamics model's prediction of next_states from ``states``.
        labels: (N,) d = domain.distance(predicted_next, next_states).
        domain: the domain (for the distance).
        previous_errors: (N,) the error of ``states`` itself (the label of the step before;
            0 where the rollout starts at an observed state). None: zeros.
    """

    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray
    predicted_next: np.ndarray
    labels: np.ndarray
    domain: Domain
    previous_errors: np.ndarray | None = None

    def __post_init__(self):
        if self.previous_errors is None:
            self.previous_errors = np.zeros(len(self.labels))
        self.previous_errors = np.asarray(self.previous_errors, dtype=float)

    def __len__(self) -> int:
        return int(self.states.shape[0])

    def subset(self, index) -> "MDEDataset":
        index = np.asarray(index)
        return MDEDataset(self.states[index], self.actions[index], self.next_states[index],
                          self.predicted_next[index], self.labels[index], self.domain,
                          self.previous_errors[index])

    @staticmethod
    def from_transitions(transitions, domain: Domain, dynamics_predict: DynamicsPredict,
                         batch_size: int = 4096) -> "MDEDataset":
        """One-step labels: each transition of a :class:`focus_drake.data.Transitions` (or
        anything with ``states``, ``actions``, ``next_states``) predicted from its observed
        state with ``dynamics_predict``; previous errors 0."""
        states = np.asarray(transitions.states, float)
        empty = MDEDataset(states, np.asarray(transitions.actions, float),
                           np.asarray(transitions.next_states, float), np.zeros_like(states),
                           np.zeros(len(states)), domain)
        return relabel(empty, dynamics_predict, batch_size=batch_size)


def episode_segments(transitions) -> list[np.ndarray]:
    """The transitions' indices, one array per contiguous run of an episode in step order.

    A run is one trajectory (``transitions.trajectory``) in ``transitions.step`` order; it is
    cut where a step is missing or where a transition does not start at the state the one
    before ended at (a gap in the data: the open-loop rollout restarts there)."""
    n = len(transitions.states)
    if n == 0:
        return []
    traj = np.asarray(transitions.trajectory)
    step = np.asarray(transitions.step)
    order = np.lexsort((step, traj))
    cut = np.ones(n, dtype=bool)
    a, b = order[:-1], order[1:]
    cut[1:] = ((traj[a] != traj[b]) | (step[b] != step[a] + 1)
               | np.any(np.asarray(transitions.next_states)[a]
                        != np.asarray(transitions.states)[b], axis=1))
    starts = np.flatnonzero(cut)
    return np.split(order, starts[1:])


def open_loop_rollout(dynamics_predict: DynamicsPredict, first_states: np.ndarray,
                      actions: list) -> list:
    """Open-loop rollouts of several action sequences (ragged lengths T_e) from
    ``first_states`` (E, S): one batched ``dynamics_predict`` call per step over the sequences
    still running. Returns a list of (T_e + 1, S) predicted states (row 0: the first state).
    A prediction that is not finite restarts nothing here: it stays in the output (see
    :func:`open_loop_dataset`)."""
    first_states = np.asarray(first_states, dtype=float)
    lengths = np.array([len(a) for a in actions], dtype=np.int64)
    num, dim = first_states.shape
    horizon = int(lengths.max()) if num else 0
    out = np.full((horizon + 1, num, dim), np.nan)
    out[0] = first_states
    for t in range(horizon):
        idx = np.flatnonzero(lengths > t)
        u = np.stack([np.asarray(actions[e][t], dtype=float) for e in idx])
        pred = dynamics_predict(out[t, idx], u)
        if isinstance(pred, torch.Tensor):
            pred = pred.detach().cpu().numpy()
        out[t + 1, idx] = np.asarray(pred, dtype=float).reshape(idx.size, dim)
    return [out[: lengths[e] + 1, e] for e in range(num)]


def open_loop_dataset(transitions, domain: Domain, dynamics_predict: DynamicsPredict,
                      max_error: float | None = None, window: int | None = None) -> tuple["MDEDataset", dict]:
    """Open-loop (cumulative) labels, as the original's ``make_mde_dataset(step=999)``
    (``mde/src/mde/make_mde_dataset.py`` lines 85-143: with ``step=999`` the only start is
    t = 0, so each episode is rolled out from its first observed state along its executed
    actions, and the example of step t holds the predicted states t and t+1, the action t
    and the errors at t and t+1).

    For each contiguous episode run (:func:`episode_segments`) with observed states
    s_0..s_T and actions a_0..a_{T-1}: s^_0 = s_0, s^_{t+1} = f(s^_t, a_t), and edge t is
    (s^_t, a_t, s^_{t+1}) with label d(s^_{t+1}, s_{t+1}) and previous error
    d(s^_t, s_t) (0 at t = 0). Rows keep the order of ``transitions``.

    ``window`` (None: no limit) cuts a longer run into consecutive pieces of at most ``window``
    edges, each rolled out from its own first observed state.

    A rollout whose prediction is not finite, or (``max_error``) further than that from the
    observed state, restarts at the observed state of that step (its previous error is 0):
    a diverged model would otherwise give labels that mean nothing; a step whose one-step
    prediction is not finite is left out. Returns (dataset, info) with info ``{"episodes",
    "restarts", "rows"}`` (rows: the index in ``transitions`` of each dataset row).
    """
    states = np.asarray(transitions.states, dtype=float)
    actions = np.asarray(transitions.actions, dtype=float)
    next_states = np.asarray(transitions.next_states, dtype=float)
    n, dim = states.shape
    start_pred = np.empty_like(states)
    next_pred = np.empty_like(states)
    previous = np.zeros(n)
    labels = np.zeros(n)
    segments = episode_segments(transitions)
    if window is not None:
        # an episode longer than ``window`` is cut into pieces, each rolled out from its own
        # first observed state, as the dynamics fine-tune's examples (the original labelled its
        # MDE on the dynamics dataset cut at traj_length=100: online_rope_sim.py:190-196, 243-247)
        if int(window) < 1:
            raise ValueError(f"window must be >= 1 (or None), got {window}")
        segments = [seg[i:i + int(window)] for seg in segments for i in range(0, len(seg), int(window))]
    restarts = 0
    pending = [(seg, states[seg[0]]) for seg in segments if len(seg)]
    while pending:
        rolled = open_loop_rollout(dynamics_predict, np.stack([p[1] for p in pending]),
                                   [actions[p[0]] for p in pending])
        again = []
        for (seg, _), pred in zip(pending, rolled):
            observed = next_states[seg]
            err = np.full(len(seg), np.inf)
            ok = np.isfinite(pred[1:]).all(axis=1)
            err[ok] = np.asarray(domain.distance(pred[1:][ok], observed[ok]), dtype=float)
            bad = ~np.isfinite(err) | ((err > max_error) if max_error is not None else False)
            stop = int(np.argmax(bad)) if bad.any() else len(seg)
            # Steps before the first bad one keep this rollout; a bad step restarts at the
            # observed state it starts from (a bad first step is a one-step label: kept if
            # finite, dropped if the model diverges in one step).
            stop = max(stop, 1)
            keep = seg[:stop]
            start_pred[keep] = pred[:stop]
            next_pred[keep] = pred[1:stop + 1]
            labels[keep] = err[:stop]
            previous[keep[1:]] = err[:stop - 1]
            previous[keep[0]] = 0.0
            if stop < len(seg):
                restarts += 1
                again.append((seg[stop:], states[seg[stop]]))
        pending = again
    rows = np.flatnonzero(np.isfinite(labels))
    dataset = MDEDataset(start_pred[rows], actions[rows], next_states[rows], next_pred[rows],
                         labels[rows], domain, previous[rows])
    return dataset, {"episodes": len(segments), "restarts": restarts, "rows": rows}


def _predict_batched(dynamics_predict: DynamicsPredict, states, actions, batch_size):
    out = []
    for i in range(0, len(states), batch_size):
        pred = dynamics_predict(states[i:i + batch_size], actions[i:i + batch_size])
        if isinstance(pred, torch.Tensor):
            pred = pred.detach().cpu().numpy()
        out.append(np.asarray(pred, dtype=float))
    return np.concatenate(out) if out else np.zeros_like(states)


def relabel(dataset: MDEDataset, dynamics_predict: DynamicsPredict,
            batch_size: int = 4096) -> MDEDataset:
    """A copy of ``dataset`` whose predictions and labels come from ``dynamics_predict``.

    ``dynamics_predict(states (B, S), actions (B, A)) -> next states (B, S)`` is called in
    batches of ``batch_size``; call this every time the dynamics model changes so that the
    MDE learns the current model's error (the original kept labels of older models).
    """
    pred = _predict_batched(dynamics_predict, dataset.states, dataset.actions, batch_size)
    if pred.shape != dataset.next_states.shape:
        raise ValueError(f"relabel: dynamics_predict returned shape {pred.shape}, expected "
                         f"{dataset.next_states.shape}")
    labels = np.asarray(dataset.domain.distance(pred, dataset.next_states), dtype=float)
    return replace(dataset, predicted_next=pred, labels=labels)


# ---------------------------------------------------------------------------------------
# Calibration
# ---------------------------------------------------------------------------------------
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


# ---------------------------------------------------------------------------------------
# Loss
# ---------------------------------------------------------------------------------------
def mde_loss(predicted: torch.Tensor, labels: torch.Tensor, k: float = 10.0) -> torch.Tensor:
    """mean((d_hat - d)^2 * exp(-k d)): the paper's MDE loss (k_MDE = 10)."""
    return ((predicted - labels) ** 2 * torch.exp(-k * labels)).mean()


# ---------------------------------------------------------------------------------------
# Network
# ---------------------------------------------------------------------------------------
def feature_dim(domain: Domain) -> int:
    return 3 * domain.state_dim + domain.action_dim


def mde_features(domain: Domain, states, actions, predicted_next):
    """[centred s, action delta, centred s_hat', s_hat' - s] (B, 3 S + A), numpy or torch."""
    parts = [domain.centred_state(states), domain.action_delta(states, actions),
             domain.centred_state(predicted_next), predicted_next - states]
    if isinstance(states, np.ndarray):
        return np.concatenate(parts, axis=-1)
    return torch.cat(parts, dim=-1)


def _base_features(domain: Domain) -> bool:
    """Whether ``domain`` centres states and forms action deltas as the base Domain does
    (then :func:`compiled_features` equals :func:`mde_features`)."""
    s, (a, b) = domain.state_dim, domain.reference_slice
    # The kernel does not check bounds: every index it reads must lie in the state.
    return (type(domain).centred_state is Domain.centred_state
            and type(domain).action_delta is Domain.action_delta
            and 0 <= a < b <= s and (b - a) % 3 == 0
            and all(0 <= lo <= hi <= s and (hi - lo) % 3 == 0
                    for lo, hi in domain.centred_position_slices)
            and len(domain.action_reference_indices) == domain.action_dim
            and all(0 <= i < s for i in domain.action_reference_indices))


def check_mde_inputs(domain: Domain, states, actions, predicted_next, who: str = "MDE"):
    """``(states, actions, predicted_next)`` as float64 arrays, checked to be (B, S), (B, A),
    (B, S) for the domain; otherwise ValueError, one line naming the array, e.g.
    ``MDE: actions must be (B, 6), got (10, 7)`` or ``MDE: batch sizes differ: states 10,
    actions 9, predicted_next 10`` (``who``: the entry point named first)."""
    states = np.asarray(states, dtype=float)
    actions = np.asarray(actions, dtype=float)
    predicted_next = np.asarray(predicted_next, dtype=float)
    s, a = domain.state_dim, domain.action_dim
    for name, arr, width in (("states", states, s), ("actions", actions, a),
                             ("predicted_next", predicted_next, s)):
        if arr.ndim != 2 or arr.shape[1] != width:
            raise ValueError(f"{who}: {name} must be (B, {width}), got {arr.shape}")
    if not states.shape[0] == actions.shape[0] == predicted_next.shape[0]:
        raise ValueError(f"{who}: batch sizes differ: states {states.shape[0]}, actions "
                         f"{actions.shape[0]}, predicted_next {predicted_next.shape[0]}")
    return states, actions, predicted_next


def compiled_features(domain: Domain, states, actions, predicted_next) -> np.ndarray:
    """:func:`mde_features` as float32 (B, 3 S + A) from the compiled kernel
    (:func:`focus_drake.learning.mde_kernels.state_features`); numpy inputs (checked with
    :func:`check_mde_inputs`: the kernel does not check bounds), a domain with the base
    Domain's centring (see :func:`_base_features`)."""
    return _compiled_features(domain, *check_mde_inputs(domain, states, actions, predicted_next,
                                                        who="compiled_features"))


def _compiled_features(domain: Domain, states, actions, predicted_next) -> np.ndarray:
    """:func:`compiled_features` of inputs already checked by :func:`check_mde_inputs`."""
    from focus_drake.learning.mde_kernels import state_features

    states, actions, predicted_next = (kernel_array(x) for x in (states, actions, predicted_next))
    slices = np.asarray(domain.centred_position_slices, dtype=np.int64).reshape(-1, 2)
    reference = np.asarray(domain.action_reference_indices, dtype=np.int64)
    out = np.empty((states.shape[0], feature_dim(domain)), dtype=np.float32)
    state_features(states, actions, predicted_next, int(domain.reference_slice[0]),
                   int(domain.reference_slice[1]), slices, reference, out)
    return out


def _mlp(sizes, final_activation=True) -> nn.Sequential:
    layers = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if final_activation or i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class PatchEncoder(nn.Module):
    """Non-overlapping 3-D patch convolutions over a crop in patch order.

    Input (B, n^3, C) with voxels in ``PatchLayout(n, factors coarse to fine)`` order; level
    (f, c) maps each contiguous run of f^3 voxels (one f x f x f patch) to c channels, exactly a
    ``Conv3d(C, c, kernel_size=f, stride=f)`` with its weight laid out for this order.
    Output (B, features).
    """

    def __init__(self, size: int, levels: tuple, features: int, in_channels: int = 4):
        super().__init__()
        self.layout = PatchLayout(size, tuple(f for f, _ in reversed(levels)))
        self.levels = nn.ModuleList()
        self.factors = []
        c_in, cells = in_channels, size ** 3
        for f, c_out in levels:
            self.levels.append(nn.Linear(f ** 3 * c_in, c_out))
            self.factors.append(f)
            c_in, cells = c_out, cells // f ** 3
        self.out = nn.Linear(cells * c_in, features)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b = x.shape[0]
        first = self.levels[0](x.reshape(b, -1, self.factors[0] ** 3 * x.shape[-1]))
        return self.forward_from_first(first)

    def forward_from_first(self, first: torch.Tensor) -> torch.Tensor:
        """The rest of the encoder from the first level's pre-activation (B, cells, c1)."""
        b = first.shape[0]
        x = torch.relu(first)
        for f, layer in zip(self.factors[1:], self.levels[1:]):
            x = torch.relu(layer(x.reshape(b, -1, f ** 3 * x.shape[-1])))
        return torch.relu(self.out(x.reshape(b, -1)))


# Backends of the sparse inference path (ModelDeviationEstimator.inference_backend).
INFERENCE_BACKENDS = ("numba", "numpy")


class SparseFirstLayer:
    """The first patch convolution without building crops (inference only).

    The convolution is linear in its input channels, so its pre-activation is the sum of

    * the environment's share, which depends only on where the crop sits in the scene: a
      table over every cell of the environment grid (one dilated Conv3d of the first-level
      environment weights over the grid, computed once per scene and weights) from which each
      crop gathers (n / f)^3 rows;
    * the rope's and grippers' shares: those channels are sparse (a few dozen voxels), so
      each occupied voxel adds one column of the weights to its cell;
    * the bias.

    Equal (to float round-off) to ``encoder.levels[0]`` applied to :func:`patch_crops`.

    Two backends compute the same numbers: ``"numba"`` (default: one compiled pass per batch,
    :func:`focus_drake.learning.mde_kernels.first_layer_preactivation`) and ``"numpy"`` (the
    reference: vectorised numpy gathers and torch ``index_add_``).
    """

    def __init__(self, encoder: PatchEncoder, spec: CropSpec, scene: VoxelGrid | None):
        layer = encoder.levels[0]
        f = encoder.factors[0]
        self.f, self.spec = f, spec
        self.c1 = layer.out_features
        w = layer.weight.detach().reshape(self.c1, f, f, f, len(CROP_CHANNELS))
        self.weights = [w[..., c].permute(1, 2, 3, 0).contiguous() for c in range(w.shape[-1])]
        self.bias = layer.bias.detach().clone()
        self.cells = spec.size // f
        self.cell_layout = PatchLayout(self.cells, encoder.layout.factors[:-1])
        self.cell_tables = flat_tables(self.cell_layout)
        self.env = None
        if scene is not None:
            self.env = environment_grid(scene, spec)  # memoised by the scene's content
            self.pad = f * self.env.oversample
            self.table, self.table_shape = environment_table(
                self.env, w[..., 0].unsqueeze(1).contiguous(), self.pad)
        # The compiled backend's arguments, as plain arrays.
        self._weights_np = np.ascontiguousarray(np.stack(
            [wc.numpy().reshape(f ** 3, self.c1) for wc in self.weights]), dtype=np.float32)
        n = spec.size
        i, j, k = np.meshgrid(*[np.arange(n)] * 3, indexing="ij")  # flat (i n + j) n + k
        tx, ty, tz = self.cell_tables
        self._voxel_cell = np.ascontiguousarray(
            (tx[i // f] + ty[j // f] + tz[k // f]).reshape(-1), dtype=np.int64)
        self._voxel_pos = np.ascontiguousarray(
            (((i % f) * f + j % f) * f + k % f).reshape(-1), dtype=np.int64)
        self._bias_np = np.ascontiguousarray(self.bias.numpy(), dtype=np.float32)
        self._tables_np = tuple(np.ascontiguousarray(t, dtype=np.int64) for t in self.cell_tables)
        if self.env is not None:
            self._env_np = (np.ascontiguousarray(self.table, dtype=np.float32),
                            np.asarray(self.table_shape, dtype=np.int64),
                            kernel_array(self.env.grid.origin),
                            float(self.env.grid.resolution), int(self.env.oversample),
                            int(self.pad))
        else:
            self._env_np = (np.zeros((0, self.c1), np.float32), np.ones(3, np.int64),
                            np.zeros(3), 1.0, 1, 0)

    def __call__(self, states: np.ndarray, backend: str = "numba") -> torch.Tensor:
        """The pre-activation (B, cells, c1) float32 for rope states (B, S)."""
        check_choice("SparseFirstLayer backend", backend, INFERENCE_BACKENDS)
        return self.compiled(states) if backend == "numba" else self.reference(states)

    def compiled(self, states: np.ndarray) -> torch.Tensor:
        """The numba backend (see :mod:`focus_drake.learning.mde_kernels`)."""
        from focus_drake.learning.mde_kernels import first_layer_preactivation

        states = kernel_array(states)
        spec = self.spec
        needed = max(3 * spec.num_points, spec.left_gripper + 3, spec.right_gripper + 3)
        if states.ndim != 2 or states.shape[1] < needed or spec.num_points < 1:
            raise ValueError(f"SparseFirstLayer: states must be (B, >= {needed}), got "
                             f"{states.shape}")
        out = np.empty((states.shape[0], self.cells ** 3, self.c1), dtype=np.float32)
        table, shape, origin, g, q, pad = self._env_np
        tx, ty, tz = self._tables_np
        first_layer_preactivation(states, int(spec.num_points), int(spec.samples_per_segment),
                                  int(spec.left_gripper), int(spec.right_gripper),
                                  int(spec.size), float(spec.resolution), int(self.f), tx, ty,
                                  tz, self._voxel_cell, self._voxel_pos, self._weights_np,
                                  self._bias_np, table, shape, origin, g, q, pad, out)
        return torch.from_numpy(out)

    def reference(self, states: np.ndarray) -> torch.Tensor:
        """The numpy backend, the reference the compiled one is tested against."""
        spec, f, b = self.spec, self.f, states.shape[0]
        centres = crop_centres(states, spec)
        cells = self.cells ** 3
        if self.env is not None:
            base = crop_base_index(centres, spec, self.env)
            steps = np.arange(self.cells) * (f * self.env.oversample) + self.pad
            axes = [np.clip(base[:, d:d + 1] + steps, 0, self.table_shape[d] - 1).reshape(
                self.cell_layout.axis_shape(b, d)) for d in range(3)]
            _, ny, nz = self.table_shape
            rows = ((axes[0] * ny + axes[1]) * nz + axes[2]).reshape(-1)
            first = torch.from_numpy(self.table[rows]).reshape(b, cells, self.c1)
            first += self.bias
        else:
            first = self.bias.expand(b, cells, self.c1).clone()
        flat = first.view(b * cells, self.c1)
        n = spec.size
        lg, rg = spec.left_gripper, spec.right_gripper
        for channel, points, unique in ((1, rope_samples(states, spec), True),
                                        (2, states[:, None, lg:lg + 3], False),
                                        (3, states[:, None, rg:rg + 3], False)):
            ijk, ok = crop_voxel_indices(points, centres, spec)
            bi = np.broadcast_to(np.arange(b)[:, None], ok.shape)[ok]
            v = ijk[ok]
            if unique:  # occupancy is binary: a voxel hit by several samples counts once
                hit = np.zeros(b * n ** 3, dtype=bool)  # a mask beats np.unique's sort
                hit[(bi * n + v[:, 0]) * n ** 2 + v[:, 1] * n + v[:, 2]] = True
                bi, rest = np.divmod(np.flatnonzero(hit), n ** 3)
                v = np.stack([rest // n ** 2, (rest // n) % n, rest % n], axis=1)
            cell = v // f
            pos = v % f
            tx, ty, tz = self.cell_tables
            target = bi * cells + tx[cell[:, 0]] + ty[cell[:, 1]] + tz[cell[:, 2]]
            cols = self.weights[channel][pos[:, 0], pos[:, 1], pos[:, 2]]
            _index_add_single_thread(flat, torch.from_numpy(target), cols)
        return first


_TABLES: dict = {}
_TABLES_KEPT = 1  # 79 MB each for the target scene


def environment_table(env, kernel: torch.Tensor, pad: int) -> tuple[np.ndarray, tuple]:
    """The environment's share of the first patch convolution at every cell of ``env`` (an
    :class:`focus_drake.voxels.EnvironmentGrid`): ``kernel`` (c1, 1, f, f, f), the first level's
    environment weights, as a Conv3d dilated by ``env.oversample`` over the grid padded by
    ``pad`` cells. Returns (table (R, c1) float32 C-ordered, a row per padded cell; its
    (nx, ny, nz)).

    It depends on the scene and on the weights, so a fine-tuned MDE needs a new one (0.2 s
    for the target scene: the Conv3d and the copy to rows). The last one is kept per process,
    keyed by the grid object (memoised by content, see
    :func:`focus_drake.voxels.environment_grid`), the kernel's bytes and torch's thread count:
    the same weights loaded again (the MDE saved after fine-tuning is what the next
    iteration's episodes load) reuse it. The returned array is shared: never written.
    """
    kernel = kernel.detach().contiguous()
    q = int(env.oversample)
    key = (id(env), tuple(kernel.shape), str(kernel.dtype), kernel.numpy().tobytes(), q, int(pad),
           torch.get_num_threads())
    hit = _TABLES.get(key)
    if hit is not None and hit[0] is env:
        return hit[1], hit[2]
    while len(_TABLES) >= _TABLES_KEPT:  # evict before building: one table fewer alive meanwhile
        _TABLES.pop(next(iter(_TABLES)))
    grid = torch.from_numpy(np.pad(env.grid.occupancy, pad))[None, None]
    table = nn.functional.conv3d(grid, kernel, dilation=q)[0]
    shape = tuple(table.shape[1:])
    # numpy: its row gather is about twice as fast as torch indexing here.
    rows = table.permute(1, 2, 3, 0).reshape(-1, kernel.shape[0]).contiguous().numpy()
    _TABLES[key] = (env, rows, shape)
    return rows, shape


def _index_add_single_thread(out: torch.Tensor, index: torch.Tensor, rows: torch.Tensor):
    # torch's multi-threaded index_add_ on CPU is pathologically slow here (about 100 ms
    # for a few thousand rows with 2 threads, 0.05-3 ms with 1), so run it on one thread.
    threads = torch.get_num_threads()
    if threads == 1:
        out.index_add_(0, index, rows)
        return
    torch.set_num_threads(1)
    try:
        out.index_add_(0, index, rows)
    finally:
        torch.set_num_threads(threads)


class MDENetwork(nn.Module):
    """The torch module: (features (B, F), crops (B, n^3, 4) or None) -> d_hat (B,).

    The feature normalisation (mean, std) and the label scale are buffers, so they travel with
    the state dict.
    """

    def __init__(self, num_features: int, config: MDEConfig, crop_spec: CropSpec | None):
        super().__init__()
        self.config = config
        self.register_buffer("feature_mean", torch.zeros(num_features))
        self.register_buffer("feature_std", torch.ones(num_features))
        self.register_buffer("label_scale", torch.tensor(0.05))
        self.state_mlp = _mlp((num_features, *config.mlp_hidden))
        head_in = config.mlp_hidden[-1] if config.mlp_hidden else num_features
        self.cnn = None
        if config.use_voxels:
            if crop_spec is None:
                raise ValueError("MDEConfig.use_voxels is set but no CropSpec was given")
            self.cnn = PatchEncoder(crop_spec.size, config.patch_levels, config.voxel_features)
            head_in += config.voxel_features
        self.head = _mlp((head_in, config.head_hidden, 1), final_activation=False)

    def forward(self, features: torch.Tensor, crops: torch.Tensor | None = None,
                first_layer: torch.Tensor | None = None,
                voxel_index: torch.Tensor | None = None) -> torch.Tensor:
        """``crops``: (B, n^3, 4) in the PatchLayout of the config (see :func:`patch_crops`),
        or ``first_layer``: the first patch level's pre-activation (see SparseFirstLayer).

        ``voxel_index`` (B,) (inference): the crops / first layer hold U <= B distinct rows and
        row b of the batch uses row ``voxel_index[b]`` of them (the voxel branch sees only the
        edge's start state, which the K candidates of one extension share)."""
        h = self.state_mlp((features - self.feature_mean) / self.feature_std)
        if self.cnn is not None:
            if first_layer is not None:
                v = self.cnn.forward_from_first(first_layer)
            elif crops is not None:
                v = self.cnn(crops)
            else:
                raise ValueError("MDENetwork: this network uses voxels but no crops were given")
            h = torch.cat([h, v if voxel_index is None else v[voxel_index]], dim=-1)
        out = self.head(h).squeeze(-1)
        if self.config.output == "linear":
            return (out + math.log(2.0)) * self.label_scale
        return nn.functional.softplus(out) * self.label_scale


# ---------------------------------------------------------------------------------------
# The estimator: network + domain + crop spec + scene grid
# ---------------------------------------------------------------------------------------
class ModelDeviationEstimator:
    """An MDE for one domain: batched numpy calls, training, checkpoints.

    Args:
        domain: the Domain (or its name).
        config: MDEConfig.
        crop_spec: CropSpec of the voxel branch (default: the defaults for the domain's state
            size, CropSpec.for_state_dim, when config.use_voxels).
        scene: occupancy grid of the static scene (None: empty environment channel); can be
            replaced later with :meth:`set_scene` (for example a new target scene).
        seed: seed of the weight initialisation.
    """

    def __init__(self, domain: Domain | str, config: MDEConfig | None = None,
                 crop_spec: CropSpec | None = None, scene: VoxelGrid | None = None,
                 seed: int = 0):
        self.domain = get_domain(domain) if isinstance(domain, str) else domain
        self.config = resolve_config(config or MDEConfig(), self.domain)
        crop_spec = voxel_crop_spec(self.domain, self.config, crop_spec)
        self.crop_spec = crop_spec
        self.scene = scene
        self.normalised = False
        gen_state = torch.random.get_rng_state()
        torch.manual_seed(seed)
        self.net = MDENetwork(feature_dim(self.domain) + int(self.config.previous_error_input),
                              self.config, crop_spec)
        torch.random.set_rng_state(gen_state)
        self.inference_batch_size = 1024
        # Inference builds no crops (SparseFirstLayer); False: the dense crops.
        self.sparse_inference = True
        # Training's first layer without the dense crops (training_first_layer); False: dense.
        self.sparse_training = True
        # The voxel branch sees only an edge's start state: build it once per run of equal
        # consecutive start states (the planner's candidates of one extension). False: per row.
        self.share_voxel_rows = True
        # How the sparse path's inputs (first-layer pre-activation, features) are computed:
        # "numba" (compiled kernels) or "numpy" (the reference); the same numbers either way.
        self.inference_backend = "numba"
        self._sparse = None

    # -- inputs -------------------------------------------------------------------------
    @property
    def uses_previous_error(self) -> bool:
        """Whether :meth:`predict_error` reads ``previous_errors`` (a planner passes the parent
        node's predicted error, 0 at the root; see :attr:`MDEConfig.previous_error_input`)."""
        return bool(self.config.previous_error_input)

    def set_scene(self, scene: VoxelGrid | None) -> None:
        """Use another scene grid (for example the target scene after the source one)."""
        self.scene = scene
        self._sparse = None

    def _inputs(self, states, actions, predicted_next, sparse: bool = False,
                share: bool | None = None, previous_errors=None):
        """The network's inputs: (features (B, F) float32, the voxel branch's input or None,
        index (B,) or None).

        The voxel branch's input is the first patch level's pre-activation (``sparse``, see
        :class:`SparseFirstLayer`) or the dense crops. With ``share`` (default:
        :attr:`share_voxel_rows`) it is built once per run of equal consecutive start states
        (the planner's K candidates per extension): U distinct rows and ``index`` (B,) into
        them; ``index`` is None when it has one row per input row (sharing off, or every row
        differs from the one before)."""
        states, feats = self._features(states, actions, predicted_next, previous_errors)
        if self.crop_spec is None:
            return feats, None, None
        firsts, index = states, None
        if (self.share_voxel_rows if share is None else share) and states.shape[0] >= 2:
            new_run = np.empty(states.shape[0], dtype=bool)
            new_run[0] = True
            np.any(states[1:] != states[:-1], axis=1, out=new_run[1:])
            if not new_run.all():
                firsts, index = states[new_run], torch.from_numpy(np.cumsum(new_run) - 1)
        voxels = (self._sparse_first_layer()(firsts, backend=self.inference_backend) if sparse
                  else torch.from_numpy(self.crops(firsts)))
        return feats, voxels, index

    def _features(self, states, actions, predicted_next, previous_errors=None):
        """(states as float arrays, the state-MLP features (B, F) float32 tensor): the one
        check of the inputs (:func:`check_mde_inputs`) and of :attr:`inference_backend`.
        With :attr:`uses_previous_error` the last feature is ``previous_errors`` (B,)
        (None: zeros, an edge from an observed state)."""
        states, actions, predicted_next = check_mde_inputs(self.domain, states, actions,
                                                           predicted_next)
        previous = self._previous(previous_errors, states.shape[0])
        backend = self.inference_backend
        check_choice("ModelDeviationEstimator.inference_backend", backend, INFERENCE_BACKENDS)
        if self.sparse_inference and backend == "numba" and _base_features(self.domain):
            feats = torch.from_numpy(_compiled_features(self.domain, states, actions,
                                                        predicted_next))
        else:
            feats = torch.from_numpy(
                mde_features(self.domain, states, actions, predicted_next).astype(np.float32))
        if previous is not None:
            feats = torch.cat([feats, torch.from_numpy(previous.astype(np.float32))[:, None]],
                              dim=1)
        return states, feats

    def _previous(self, previous_errors, batch: int):
        """``previous_errors`` as (B,) float64 (zeros if None) when the network reads them,
        else None; ValueError naming the array if its shape or values are wrong."""
        if not self.uses_previous_error:
            return None
        if previous_errors is None:
            return np.zeros(batch)
        previous = np.asarray(previous_errors, dtype=float).reshape(-1)
        if previous.shape != (batch,):
            raise ValueError(f"MDE: previous_errors must be (B,) = ({batch},), got "
                             f"{np.shape(previous_errors)}")
        if not np.all(np.isfinite(previous)):
            raise ValueError("MDE: previous_errors contains NaN or inf")
        return previous

    def _sparse_first_layer(self) -> SparseFirstLayer:
        # Rebuilt when the scene or the first-level weights change (torch bumps a tensor's
        # _version on every in-place update, which is how optimisers write).
        weight = self.net.cnn.levels[0].weight
        key = (id(self.scene), id(self.scene.occupancy) if self.scene is not None else None,
               id(weight), weight._version, id(self.net.cnn.levels[0].bias),
               self.net.cnn.levels[0].bias._version)
        if self._sparse is None or self._sparse[0] != key:
            self._sparse = (key, SparseFirstLayer(self.net.cnn, self.crop_spec, self.scene))
        return self._sparse[1]

    def crops(self, states: np.ndarray) -> np.ndarray:
        """The network's crop input (B, n^3, 4) for states (B, S)."""
        return patch_crops(states, self.crop_spec, self.scene, self.net.cnn.layout)

    # -- inference ------------------------------------------------------------------------
    def predict_error(self, states, actions, predicted_next, previous_errors=None) -> np.ndarray:
        """Predicted model error d_hat (B,) for batched numpy inputs (B, S), (B, A), (B, S).

        ``previous_errors`` (B,): the error of each edge's start state (a planner: the parent
        node's predicted error; None: 0, an observed start). Read only when
        :attr:`uses_previous_error`."""
        states = np.asarray(states, dtype=float)
        if previous_errors is not None and self.uses_previous_error:
            previous_errors = np.asarray(previous_errors, dtype=float).reshape(-1)
        n = states.shape[0] if states.ndim == 2 else -1
        if n == 0:
            return np.zeros(0)
        self.net.eval()
        out = []
        # Chunks keep each crop tensor small enough to stay in cache.
        step = self.inference_batch_size
        with torch.inference_mode():
            for i in range(0, max(n, 1), step):
                sl = slice(i, i + step)
                sparse = self.sparse_inference and self.crop_spec is not None
                feats, voxels, index = self._inputs(
                    states[sl], np.asarray(actions)[sl], np.asarray(predicted_next)[sl], sparse,
                    previous_errors=None if previous_errors is None or not self.uses_previous_error
                    else previous_errors[sl])
                if sparse:
                    pred = self.net(feats, first_layer=voxels, voxel_index=index)
                else:
                    pred = self.net(feats, voxels, voxel_index=index)
                out.append(pred.numpy().astype(float))
        return np.concatenate(out)

    __call__ = predict_error

    # -- training -------------------------------------------------------------------------
    def fit_normalisation(self, dataset: MDEDataset) -> None:
        """Feature mean/std and label scale from ``dataset`` (done once, when training from
        scratch; fine-tuning keeps them so the network's inputs mean the same)."""
        feats = dataset_features(self, dataset)
        mean = feats.mean(axis=0)
        std = np.maximum(feats.std(axis=0), 1e-3)
        self.net.feature_mean.copy_(torch.from_numpy(mean.astype(np.float32)))
        self.net.feature_std.copy_(torch.from_numpy(std.astype(np.float32)))
        scale = float(np.mean(dataset.labels)) if len(dataset) else 0.05
        self.net.label_scale.fill_(max(scale, 1e-3) / math.log(2.0))
        self.normalised = True

    def train(self, dataset: MDEDataset, epochs: int = 10, validation: MDEDataset | None = None,
              seed: int = 0, from_scratch: bool = False, max_seconds: float | None = None,
              progress: bool = False) -> dict:
        """Train (or fine-tune) on ``dataset`` for ``epochs`` epochs; returns the history.

        ``from_scratch``: re-initialise the weights and refit the normalisation first (the
        normalisation is also fitted on the first call of a fresh estimator). Otherwise the
        current weights are fine-tuned. History: per-epoch ``train_loss`` (mean over batches)
        and ``val_loss`` (loss on ``validation`` if given), plus ``seconds``.
        """
        return train_mde(self, dataset, epochs=epochs, validation=validation, seed=seed,
                         from_scratch=from_scratch, max_seconds=max_seconds, progress=progress)

    def predict_on(self, dataset: MDEDataset) -> np.ndarray:
        """d_hat (N,) for every edge of ``dataset`` (its previous errors included)."""
        return self.predict_error(dataset.states, dataset.actions, dataset.predicted_next,
                                  dataset.previous_errors)

    def loss_on(self, dataset: MDEDataset) -> float:
        """The weighted MDE loss over a whole dataset (no gradient)."""
        pred = self.predict_on(dataset)
        return float(mde_loss(torch.from_numpy(pred), torch.from_numpy(dataset.labels),
                              self.config.k))

    # -- checkpoints ----------------------------------------------------------------------
    def save(self, path: Path | str, extra: dict | None = None) -> Path:
        """Weights, config, crop spec, domain and scene grid in one file (written atomically)."""
        import io

        from focus_drake.data import atomic_write_bytes

        scene = None
        if self.scene is not None:
            scene = {"origin": torch.from_numpy(np.asarray(self.scene.origin, np.float64)),
                     "resolution": float(self.scene.resolution),
                     "occupancy": torch.from_numpy(np.asarray(self.scene.occupancy, bool)),
                     "key": self.scene.key}
        payload = {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "domain": self.domain.name,
            "state_dim": self.domain.state_dim,
            "action_dim": self.domain.action_dim,
            # the distance the labels were computed with, the state layout, ... (see
            # focus_drake.learning.checkpoint): loading into other parameters is refused
            "domain_parameters": _plain(self.domain.parameters()),
            "config": _plain(asdict(self.config)),
            "crop_spec": _plain(self.crop_spec.to_dict()) if self.crop_spec else None,
            "normalised": self.normalised,
            "state_dict": self.net.state_dict(),
            "scene": scene,
            "extra": _plain(extra or {}),
        }
        buf = io.BytesIO()
        torch.save(payload, buf)
        path = Path(path)
        atomic_write_bytes(path, buf.getvalue())
        return path

    @staticmethod
    def load(path: Path | str, domain: Domain | str | None = None,
             crop_spec: CropSpec | None = None, config: MDEConfig | None = None,
             payload=None) -> "ModelDeviationEstimator":
        """Load a checkpoint written by :meth:`save` (``payload``: the file's contents if
        already read by :func:`focus_drake.learning.checkpoint.load_payload`).

        ``domain``, ``crop_spec``, ``config``: what the caller expects; a file that is not
        such a checkpoint, or disagrees, raises
        :class:`~focus_drake.learning.checkpoint.CheckpointError` naming the file and the field.
        """
        from focus_drake.learning.checkpoint import (KINDS, CheckpointError, check_fields,
                                                     checkpoint_domain, load_payload,
                                                     load_weights, not_a_checkpoint)

        path = Path(path)
        if payload is None:
            payload = load_payload(path, "MDE checkpoint")
        if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
            raise not_a_checkpoint(path, payload, KINDS[CHECKPOINT_FORMAT])
        where = f"MDE checkpoint {path}"
        if payload.get("version") != CHECKPOINT_VERSION:
            raise CheckpointError(f"{where}: field 'version' is {payload.get('version')}, this "
                                  f"code reads version {CHECKPOINT_VERSION}")
        check_fields(where, payload, {"domain": str, "state_dim": int, "action_dim": int,
                                      "config": dict, "crop_spec": (dict, type(None)),
                                      "state_dict": dict, "domain_parameters": (dict, type(None)),
                                      "scene": (dict, type(None)),
                                      "normalised": (bool, type(None))})
        if domain is not None:
            dom = get_domain(domain) if isinstance(domain, str) else domain
            if dom.name != payload["domain"]:
                raise CheckpointError(f"{where}: domain '{payload['domain']}', expected "
                                      f"'{dom.name}'")
        else:
            dom = checkpoint_domain(where, payload["domain"])
        stored = payload.get("domain_parameters")  # None: written before they were stored
        if stored is not None and domain is not None and not isinstance(domain, str):
            wanted = _plain(dom.parameters())
            for key in sorted(set(stored) | set(wanted)):
                if stored.get(key) != wanted.get(key):
                    raise CheckpointError(f"{where}: field 'domain_parameters.{key}' is "
                                          f"{stored.get(key)} but the {dom.name} domain it is "
                                          f"loaded into has {wanted.get(key)}")
        elif stored is not None:
            try:
                dom = dom.with_parameters(stored)
            except (KeyError, TypeError, ValueError) as exc:
                raise CheckpointError(f"{where}: field 'domain_parameters': {exc}") from None
        for key, have in (("state_dim", dom.state_dim), ("action_dim", dom.action_dim)):
            if payload[key] != have:
                raise CheckpointError(f"{where}: {key} {payload[key]}, domain '{dom.name}' has "
                                      f"{have}")
        try:
            saved_config = MDEConfig.from_dict(payload["config"])
        except (TypeError, ValueError) as exc:  # a value of the wrong type or out of range
            raise CheckpointError(f"{where}: field 'config': {exc}") from None
        if config is not None and resolve_config(config, dom) != saved_config:
            raise CheckpointError(f"{where}: config {saved_config} differs from the expected "
                                  f"{config}")
        try:
            saved_crop = (CropSpec.from_dict(payload["crop_spec"])
                          if payload.get("crop_spec") is not None else None)
        except (TypeError, ValueError) as exc:
            raise CheckpointError(f"{where}: field 'crop_spec': {exc}") from None
        if crop_spec is not None and crop_spec != saved_crop:
            raise CheckpointError(f"{where}: crop_spec {saved_crop} differs from the expected "
                                  f"{crop_spec}")
        try:  # the checks the constructor below would make, naming the field
            voxel_crop_spec(dom, resolve_config(saved_config, dom), saved_crop)
        except ValueError as exc:
            raise CheckpointError(f"{where}: field '{'config' if saved_crop is None else 'crop_spec'}'"
                                  f": {exc}") from None
        scene = None
        if payload.get("scene") is not None:
            sc = payload["scene"]
            check_fields(f"{where}: field 'scene'", sc, {"origin": torch.Tensor,
                                                        "resolution": (int, float),
                                                        "occupancy": torch.Tensor, "key": str})
            if (tuple(sc["origin"].shape) != (3,) or sc["occupancy"].ndim != 3
                    or not float(sc["resolution"]) > 0):
                raise CheckpointError(f"{where}: field 'scene' needs an origin of 3 numbers, a 3-D "
                                      f"occupancy and a resolution > 0, got origin "
                                      f"{tuple(sc['origin'].shape)}, occupancy "
                                      f"{tuple(sc['occupancy'].shape)}, resolution "
                                      f"{sc['resolution']}")
            scene = VoxelGrid(sc["origin"].numpy().astype(float), float(sc["resolution"]),
                              sc["occupancy"].numpy().astype(bool), str(sc["key"]))
        mde = ModelDeviationEstimator(dom, saved_config, saved_crop, scene)
        load_weights(where, mde.net, payload["state_dict"])
        mde.normalised = payload.get("normalised") is not False  # absent: written normalised
        return mde


def _plain(obj):
    """Tuples to lists, recursively (checkpoints are loaded with weights_only=True)."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


def training_first_layer(mde: ModelDeviationEstimator, states: np.ndarray) -> torch.Tensor:
    """The first patch level's pre-activation (B, cells, c1) for training, differentiable in
    its weights, without the dense 4-channel crops: the environment channel's patches times
    its weights (one matrix product a quarter of the dense one's size), plus the weight column
    of each voxel the rope or a gripper occupies (an index_add), plus the bias. Equal to
    ``levels[0]`` on :meth:`ModelDeviationEstimator.crops` up to float32 summation order;
    with a 32^3 crop most of training's time was building and multiplying those crops."""
    from focus_drake.voxels import environment_patches, occupied_voxels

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
        fresh = ModelDeviationEstimator(mde.domain, cfg, mde.crop_spec, mde.scene, seed=seed)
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


def warm_compiled() -> None:
    """Compile (or load from numba's cache) the kernels of
    :mod:`focus_drake.learning.mde_kernels` by one tiny :meth:`ModelDeviationEstimator.predict_error`
    (no scene: the same argument types as with one, and no scene's tables built or memoised;
    see :func:`focus_drake.numba_compile.warm_kernels`)."""
    mde = ModelDeviationEstimator(get_domain("rope"))
    states = np.zeros((2, mde.domain.state_dim))
    states[1] = 0.01  # two distinct rows
    mde.predict_error(states, np.zeros((2, mde.domain.action_dim)), states)
