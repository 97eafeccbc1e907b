"""Pre-training and fine-tuning of the dynamics model (pure torch, no Drake).

One loop serves both, over one of two kinds of examples (``TrainConfig.examples``):

* ``"windows"``: every window of ``horizon`` (T) consecutive transitions (stride 1), rolled out
  open loop from the window's first state; loss = mean over t = 1..T and over the batch of
  ``||s_hat^t - s^t||^2 * w^t`` with ``w^t`` the method's weight of step t alone (see
  :mod:`focus_drake.learning.losses`). ``horizon=1`` is single-transition (one-step) training.
* ``"trajectories"``: every recorded trajectory is one example (cut into pieces of at most
  ``trajectory_window`` transitions), rolled out open loop from its first state, all the batch's
  examples at once (:func:`~focus_drake.learning.rollouts.ragged_rollout`); loss = mean over
  every predicted step of the batch, with the weight of step t the product of the masks of
  steps t-1 and t (:func:`~focus_drake.learning.losses.trajectory_focus_weight`), as the
  original's online fine-tuning (torch_udnn.py:153-172). ``trajectory_backward``: ``"manual"``
  (the default) back-propagates through the rollout by hand where the model allows it
  (:mod:`focus_drake.learning.bptt`: the same predictions bit for bit, gradients equal to
  autograd's up to float rounding, several times faster at batch 32), ``"autograd"`` always
  records the graph; the history's ``trajectory_backward_used`` says which ran.

Examples are rebuilt from ``Transitions.trajectory`` / ``.step``; they never cross a trajectory
boundary, a gap in the steps or a refused (``feasible == False``) action.

``repeat`` passes over the examples make one epoch, in one shuffled order: the original's
``dataset_repeat`` (a ``ConcatDataset`` of ``repeat`` copies, shuffled by the DataLoader;
moonshine/src/moonshine/torch_datasets_utils.py:12-17, state_space_dynamics/src/
state_space_dynamics/udnn_data_module.py:56 and :62). An epoch is ceil(N * repeat / batch)
optimiser steps; ``repeat=1`` is the plain epoch (and the same mini-batches as before the field
existed).

* :func:`pretrain` - on source data: fits the normalisers, uses ``all_data``, batch 64, and
  tracks a held-out validation set (split by trajectory, :func:`split_by_trajectory`).
* :func:`fine_tune` - on target data with a method by name (``focus``, ``all_data``,
  ``low_initial_error``), batch 32. The FOCUS step counter j is the optimiser step within this
  call (it restarts at 0), see the losses module for why.

After every epoch (and once before the first, as epoch 0) the trainer records, for the training
transitions as one-step predictions of the current model: the fraction with error below gamma,
a histogram of the weights the method gives them at the current step, and the mean loss of the
epoch. These records are the data of the paper's Fig. 7. With trajectory examples the record
also holds the open-loop errors of the rollouts (``rollout_*``), and the weights (mean and
histogram) are those of the rollout steps, the weights the loss uses (``weights_of``).
"""


import contextlib
import copy
import math
import time
from dataclasses import asdict, dataclass, field, replace
from typing import Callable

import numpy as np
import torch

from focus_drake.data import Transitions
from focus_drake.domains.base import Domain
from focus_drake.errors import TrainingError
from focus_drake.learning import bptt
from focus_drake.learning.defaults import METHODS
from focus_drake.learning.dynamics import DynamicsModel
from focus_drake.learning.losses import (
    focus_weight, low_initial_error_weight, masked_weighted_loss, parse_phi,
    squared_error, trajectory_focus_weight, trajectory_low_initial_error_weight, weighted_loss,
)
from focus_drake.learning.rollouts import (
    ragged_rollout, trajectory_examples, usable_mask, valid_steps,
)
from focus_drake.learning.symmetry import augment_batch

WEIGHT_HIST_BINS = 20
EXAMPLES = ("windows", "trajectories")
TRAJECTORY_BACKWARDS = ("manual", "autograd")


@dataclass
class TrainConfig:
    """Every hyperparameter of one training call (saved with checkpoints and run folders).

    ``gamma``: the FOCUS threshold, a float the caller resolved where its run or command starts
    (:func:`focus_drake.learning.thresholds.resolve_thresholds`); :func:`fine_tune` refuses None,
    which only a command's own config uses for "not given" (``--gamma``), and :func:`pretrain`
    measures its per-epoch records against the domain's gamma when it is None (a model being
    pre-trained has no calibrated one yet). ``phi`` is a schedule spec for
    :func:`~focus_drake.learning.losses.parse_phi`. ``grad_clip_norm`` clips the global gradient
    norm (None or 0: no clipping); the loss is in the state's units (metres squared for rope),
    whose gradients are small, so the original's 0.01 rarely binds for long.
    """

    epochs: int = 20
    batch_size: int = 32
    lr: float = 1e-3
    grad_clip_norm: float | None = 0.01
    horizon: int = 1
    seed: int = 0
    phi: str = "0.5j"
    gamma: float | None = None
    weight_decay: float = 0.0
    threads: int | None = None  # torch intra-op threads while training (None: leave as is)
    # free-space symmetry augmentation (rope; focus_drake.learning.symmetry): a random rotation
    # about the vertical axis per sample, and/or the mirror with the grippers swapped (p = 1/2)
    augment_yaw: bool = False
    augment_mirror: bool = False
    # FOCUS's phi is evaluated at j = phi_step_offset + the optimiser step of this call. 0: j
    # restarts in every call (the original code); the online loop's global counter passes the
    # number of fine-tuning steps taken before this call (the paper's "global step").
    phi_step_offset: int = 0
    # "windows": every window of `horizon` transitions, each step weighted alone (horizon 1:
    # one-step training); "trajectories": each trajectory one example (pieces of at most
    # trajectory_window transitions), the product of consecutive masks (module docstring)
    examples: str = "windows"
    trajectory_window: int | None = 100  # the original's traj_length; None: no limit
    # passes over the examples per epoch (the original's dataset repeat; module docstring)
    repeat: int = 1
    # trajectory examples' gradient: "manual" (focus_drake.learning.bptt, where the model
    # allows it; otherwise autograd) or "autograd" (module docstring)
    trajectory_backward: str = "manual"

    def to_dict(self) -> dict:
        return asdict(self)


def pretrain_config(**overrides) -> TrainConfig:
    """Defaults for pre-training on source data (batch 64, as the original)."""
    base = dict(epochs=50, batch_size=64, threads=1)  # threads: see finetune_config
    base.update(overrides)
    return TrainConfig(**base)


def finetune_config(**overrides) -> TrainConfig:
    """Defaults for fine-tuning on target data (batch 32, as the original's online fine-tune)."""
    # One thread: batch-32 steps are dominated by per-op overhead, and a second OpenMP thread
    # makes them several times slower whenever the other core is busy (benchmarks/learning_speed.py).
    base = dict(epochs=20, batch_size=32, threads=1)
    base.update(overrides)
    return TrainConfig(**base)


@contextlib.contextmanager
def torch_threads(n: int | None):
    """Run a block with ``n`` torch intra-op threads (None: unchanged), then restore.

    Small-batch training is dominated by per-op overhead; on a busy 2-core machine OpenMP's
    second thread can make it many times slower (measured in benchmarks/learning_speed.py)."""
    if not n:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(before)


# -- data ------------------------------------------------------------------------------------
def build_segments(transitions: Transitions, horizon: int) -> np.ndarray:
    """Indices (N_seg, horizon) of every window of ``horizon`` consecutive usable transitions of
    one trajectory (stride 1). ``horizon=1`` gives every usable transition."""
    horizon = int(horizon)
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    ok = usable_mask(transitions)
    if horizon == 1:
        return np.flatnonzero(ok)[:, None]
    order = np.lexsort((transitions.step, transitions.trajectory))
    traj = transitions.trajectory[order]
    step = transitions.step[order]
    good = ok[order]
    # link[i]: transition order[i+1] directly continues order[i]
    link = (traj[1:] == traj[:-1]) & (step[1:] == step[:-1] + 1) & good[1:] & good[:-1]
    # run length of links starting at each position
    n = len(order)
    # reach[i]: length of the unbroken run of usable transitions starting at order[i]
    reach = np.zeros(n, dtype=np.int64)
    reach[n - 1] = 1 if good[n - 1] else 0
    for i in range(n - 2, -1, -1):
        reach[i] = (reach[i + 1] + 1) if link[i] else (1 if good[i] else 0)
    starts = np.flatnonzero(reach >= horizon)
    if starts.size == 0:
        return np.zeros((0, horizon), dtype=np.int64)
    return order[starts[:, None] + np.arange(horizon)[None, :]]


def split_by_trajectory(transitions: Transitions, validation_fraction: float, seed: int = 0):
    """(train, validation) Transitions with whole trajectories on each side."""
    ids = np.unique(transitions.trajectory)
    if len(ids) < 2 or validation_fraction <= 0:
        return transitions, None
    rng = np.random.default_rng(seed)
    n_val = min(len(ids) - 1, max(1, int(round(validation_fraction * len(ids)))))
    val_ids = rng.choice(ids, size=n_val, replace=False)
    is_val = np.isin(transitions.trajectory, val_ids)
    return transitions.subset(~is_val), transitions.subset(is_val)


def _tensors(transitions: Transitions):
    f = torch.float32
    return (
        torch.as_tensor(np.asarray(transitions.states), dtype=f),
        torch.as_tensor(np.asarray(transitions.actions), dtype=f),
        torch.as_tensor(np.asarray(transitions.next_states), dtype=f),
    )


# -- evaluation ------------------------------------------------------------------------------
@torch.no_grad()
def one_step_errors(model: DynamicsModel, transitions: Transitions, batch_size: int = 8192):
    """(distance e (N,), squared error (N,)) of one-step predictions, numpy."""
    s, a, ns = _tensors(transitions)
    e, sq = [], []
    was_training = model.training
    model.eval()
    for i in range(0, len(s), batch_size):
        pred = model(s[i:i + batch_size], a[i:i + batch_size])
        e.append(model.domain.distance(pred, ns[i:i + batch_size]))
        sq.append(squared_error(pred, ns[i:i + batch_size]))
    model.train(was_training)
    return torch.cat(e).double().numpy(), torch.cat(sq).double().numpy()


# -- training --------------------------------------------------------------------------------
@dataclass
class TrainHistory:
    """Per-epoch records of one training call (epoch 0 = before the first update)."""

    method: str
    config: dict
    gamma: float
    weight_bin_edges: list = field(default_factory=lambda: np.linspace(0, 1, WEIGHT_HIST_BINS + 1).tolist())
    epochs: list = field(default_factory=list)
    seconds: float = 0.0
    steps: int = 0
    nonfinite_examples_dropped: int = 0  # examples left out of a step (non-finite loss)
    nonfinite_steps_skipped: int = 0  # steps without an update (non-finite gradient)
    trajectory_backward_used: str | None = None  # "manual" / "autograd"; None: window examples

    def to_dict(self) -> dict:
        return asdict(self)

    def series(self, key: str) -> list:
        return [rec.get(key) for rec in self.epochs]


def _epoch_record(model, train, method, gamma, phi_fn, step, fixed_one_step, validation, loss, seconds,
                  rollouts=None):
    e, sq = one_step_errors(model, train)
    et = torch.as_tensor(e)
    if method == "focus":
        w = focus_weight(et, step, gamma, phi_fn).numpy()
    elif method == "low_initial_error":
        w = fixed_one_step
    else:
        w = np.ones_like(e)
    rec = {
        "step": int(step),
        "phi": float(phi_fn(step)),
        "train_loss": None if loss is None else float(loss),
        "train_mean_error": float(e.mean()),
        "train_mean_sq_error": float(sq.mean()),
        "fraction_below_gamma": float((e < gamma).mean()),
        "seconds": float(seconds),
    }
    if rollouts is not None:
        # the weights the loss uses: those of the rollout steps (product of consecutive masks)
        re, w = rollouts.errors_and_weights(model, method, gamma, phi_fn, step)
        finite = np.isfinite(re)  # a diverged rollout's steps: counted, not averaged
        rec.update(rollout_mean_error=float(re[finite].mean()) if finite.any() else None,
                   rollout_fraction_below_gamma=float((re < gamma).mean()),
                   weights_of="rollout steps")
        if not finite.all():
            rec["rollout_nonfinite_steps"] = int((~finite).sum())
    else:
        rec["weights_of"] = "transitions"
    hist, _ = np.histogram(np.clip(w, 0.0, 1.0), bins=WEIGHT_HIST_BINS, range=(0.0, 1.0))
    rec["mean_weight"] = float(np.mean(w))
    rec["weight_hist"] = hist.astype(int).tolist()
    if validation is not None and len(validation):
        ve, vsq = one_step_errors(model, validation)
        rec["val_mean_error"] = float(ve.mean())
        rec["val_mean_sq_error"] = float(vsq.mean())
        rec["val_fraction_below_gamma"] = float((ve < gamma).mean())
    return rec


class _Trajectories:
    """The trajectory examples of one training call: index (N, W), lengths (N,), the fixed
    LowInitialError weights (N, W) when the method has them, and batched evaluation."""

    def __init__(self, index, lengths, s_all, a_all, ns_all, domain):
        self.index = torch.as_tensor(index, dtype=torch.long)
        self.lengths = torch.as_tensor(lengths, dtype=torch.long)
        self.s_all, self.a_all, self.ns_all = s_all, a_all, ns_all
        self.domain = domain
        self.fixed = None

    def __len__(self) -> int:
        return int(self.index.shape[0])

    def batch(self, rows: torch.Tensor):
        """The examples ``rows``, longest first (the rollout's shrinking prefix): (rows in that
        order, lengths, s0 (B, S), actions (B, T, A), targets (B, T, S)), T = longest length."""
        rows = rows[torch.argsort(-self.lengths[rows], stable=True)]
        lengths = self.lengths[rows]
        idx = self.index[rows, :int(lengths.max())]
        return rows, lengths, self.s_all[idx[:, 0]], self.a_all[idx], self.ns_all[idx]

    @torch.no_grad()
    def errors(self, model, chunk: int = 256) -> torch.Tensor:
        """(N, W) open-loop errors of ``model`` along every example (0 beyond its length)."""
        was_training = model.training
        model.eval()
        out = torch.zeros(self.index.shape, dtype=torch.float32)
        for i in range(0, len(self), chunk):
            rows, lengths, s0, acts, target = self.batch(torch.arange(i, min(i + chunk, len(self))))
            e = self.domain.distance(ragged_rollout(model, s0, acts, lengths), target)
            e = torch.nan_to_num(e, nan=math.inf)  # a diverged rollout: an infinite error
            out[rows, :e.shape[1]] = torch.where(valid_steps(lengths, e.shape[1]), e, 0.0).float()
        model.train(was_training)
        return out

    def errors_and_weights(self, model, method, gamma, phi_fn, step):
        """(errors, weights) of every valid rollout step, numpy (flat)."""
        e = self.errors(model)
        if method == "focus":
            w = trajectory_focus_weight(e, step, gamma, phi_fn)
        elif method == "low_initial_error":
            w = self.fixed
        else:
            w = torch.ones_like(e)
        valid = valid_steps(self.lengths, e.shape[1])
        return e[valid].double().numpy(), w[valid].double().numpy()


def train(model, transitions, method, domain, config, **kwargs) -> "TrainHistory":
    """Train ``model`` in place on ``transitions`` with ``method``; returns the history.
    ``config.gamma`` must be a float (resolved where the run or command starts).

    Keyword arguments: ``validation`` (Transitions evaluated after every epoch, for curves),
    ``callbacks`` (called with each epoch's record, epoch 0 included), ``progress`` (tqdm bar),
    ``progress_desc``, ``source_model`` (low_initial_error only: the frozen model that computes
    the fixed mask; by default the model as it is before the first update, which is the same
    thing when fine-tuning a pre-trained model).
    """
    with torch_threads(config.threads):
        return _train(model, transitions, method, domain, config, **kwargs)


def _train(
    model: DynamicsModel,
    transitions: Transitions,
    method: str,
    domain: Domain,
    config: TrainConfig,
    validation: Transitions | None = None,
    callbacks: list[Callable[[dict], None]] | None = None,
    progress: bool = False,
    progress_desc: str | None = None,
    source_model: DynamicsModel | None = None,
) -> TrainHistory:
    if method not in METHODS:
        raise ValueError(f"unknown method '{method}'; known: {list(METHODS)}")
    if config.examples not in EXAMPLES:
        raise ValueError(f"TrainConfig.examples: unknown '{config.examples}'; known: {list(EXAMPLES)}")
    if config.trajectory_backward not in TRAJECTORY_BACKWARDS:
        raise ValueError(f"TrainConfig.trajectory_backward: unknown '{config.trajectory_backward}'; "
                         f"known: {list(TRAJECTORY_BACKWARDS)}")
    if int(config.repeat) < 1:
        raise ValueError(f"TrainConfig.repeat: must be >= 1, got {config.repeat}")
    if model.domain.name != domain.name:
        raise ValueError(f"model is for domain '{model.domain.name}' but training domain is '{domain.name}'")
    if config.gamma is None:
        raise ValueError("TrainConfig.gamma: training needs a float gamma, resolved where the run or "
                         "command starts (focus_drake.learning.thresholds.resolve_thresholds)")
    gamma = float(config.gamma)
    phi_fn = parse_phi(config.phi)
    trajectories = config.examples == "trajectories"
    s_all, a_all, ns_all = _tensors(transitions)
    if trajectories:
        index, lengths = trajectory_examples(transitions, config.trajectory_window)
        examples = _Trajectories(index, lengths, s_all, a_all, ns_all, domain)
        segments = index
    else:
        segments = build_segments(transitions, config.horizon)
        examples = None
    if len(segments) == 0:
        what = ("trajectory examples" if trajectories else f"training segments of length {config.horizon}")
        raise ValueError(f"no {what} in {len(transitions)} transitions")
    generator = torch.Generator().manual_seed(int(config.seed))
    torch.manual_seed(int(config.seed))
    executed = transitions.subset(usable_mask(transitions))  # what the epoch records describe
    seg = torch.as_tensor(segments, dtype=torch.long)
    history = TrainHistory(method=method, config=config.to_dict(), gamma=gamma)
    manual = None  # the hand-written backward of trajectory rollouts (module docstring)
    if trajectories:
        if config.trajectory_backward == "manual" and bptt.supports(model):
            manual = bptt.ManualRollout(model)
        history.trajectory_backward_used = "manual" if manual is not None else "autograd"
    manual_pred = []  # the leaf predictions of the batch's manual rollout
    callbacks = list(callbacks or [])

    fixed = fixed_one_step = None
    if method == "low_initial_error":
        frozen = source_model if source_model is not None else model
        frozen_was_training = frozen.training
        frozen.eval()
        if trajectories:
            # the frozen model's rollout along each example, hard masks of consecutive steps
            examples.fixed = trajectory_low_initial_error_weight(examples.errors(frozen), gamma)
        else:
            with torch.no_grad():
                errs = []
                for i in range(0, len(seg), 8192):
                    idx = seg[i:i + 8192]
                    pred = frozen.rollout(s_all[idx[:, 0]], a_all[idx])
                    errs.append(domain.distance(pred, ns_all[idx]))
                fixed = low_initial_error_weight(torch.cat(errs), gamma)  # (N_seg, T), never updated
        e0, _ = one_step_errors(frozen, executed)
        fixed_one_step = (e0 < gamma).astype(float)
        frozen.train(frozen_was_training)

    augment = bool(config.augment_yaw or config.augment_mirror)
    if augment and not domain.point_chain:
        raise ValueError(f"augment_yaw / augment_mirror are defined for the rope domain, not '{domain.name}'")
    optimiser = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=config.lr,
                                 weight_decay=config.weight_decay)
    step = 0
    j0 = int(config.phi_step_offset)  # phi's counter j = j0 + step
    if j0 < 0:
        raise ValueError(f"TrainConfig.phi_step_offset: must be >= 0, got {j0}")
    t0 = time.perf_counter()

    def record(epoch, loss):
        rec = _epoch_record(model, executed, method, gamma, phi_fn, step + j0, fixed_one_step,
                            validation, loss, time.perf_counter() - t0, rollouts=examples)
        rec["epoch"] = epoch
        rec["local_step"] = int(step)
        history.epochs.append(rec)
        for cb in callbacks:
            cb(rec)
        return rec

    def batch_loss(batch, lengths, s0, acts, target):
        """(loss, size, squared errors (B, T), valid steps (B, T) or None) of one batch."""
        if trajectories:
            if manual is not None:
                pred = manual.forward(s0, acts, lengths).requires_grad_(True)
                manual_pred[:] = [pred]
            else:
                pred = ragged_rollout(model, s0, acts, lengths)  # (B, T, S), zeros past each length
            valid = valid_steps(lengths, pred.shape[1])
            sq = squared_error(pred, target)  # (B, T)
            if method == "focus":
                weights = trajectory_focus_weight(domain.distance(pred.detach(), target),
                                                  step + j0, gamma, phi_fn)
            elif method == "low_initial_error":
                weights = examples.fixed[batch, :pred.shape[1]]
            else:
                weights = None
            # the loss is a mean over predicted steps
            return masked_weighted_loss(sq, weights, valid), int(valid.sum()), sq, valid
        pred = model.rollout(s0, acts)  # (B, T, S)
        sq = squared_error(pred, target)  # (B, T)
        if method == "focus":
            weights = focus_weight(domain.distance(pred.detach(), target), step + j0, gamma, phi_fn)
        elif method == "low_initial_error":
            weights = fixed[batch]
        else:
            weights = None
        return weighted_loss(sq, weights), len(batch), sq, None

    dropped = skipped = 0  # examples left out of a step, steps without an update (non-finite)
    record(0, None)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=config.epochs, desc=progress_desc or f"train {method}", unit="epoch")
    model.train()
    n = len(seg)
    repeat = int(config.repeat)
    for epoch in range(1, config.epochs + 1):
        # repeat copies of the examples in one shuffled order (repeat 1: the plain permutation)
        perm = (torch.randperm(n, generator=generator) if repeat == 1
                else torch.randperm(n * repeat, generator=generator) % n)
        total, count = 0.0, 0
        for i in range(0, len(perm), config.batch_size):
            batch = perm[i:i + config.batch_size]
            if trajectories:
                batch, lengths, s0, acts, target = examples.batch(batch)
            else:
                idx = seg[batch]
                s0, acts, target = s_all[idx[:, 0]], a_all[idx], ns_all[idx]
            if augment:
                s0, acts, target = augment_batch(domain, s0, acts, target, generator,
                                                 yaw=config.augment_yaw, mirror=config.augment_mirror)
            loss, size, sq, valid = batch_loss(batch, lengths if trajectories else None, s0, acts, target)
            loss_value = float(loss.detach())
            if not math.isfinite(loss_value):
                # An example whose open-loop rollout diverged (its squared error overflows):
                # left out of this step and counted; the rest of the batch is computed again.
                # The original has no defined behaviour here (see _finite_rows).
                keep = _finite_rows(sq, valid)
                if not bool(keep.any()):  # nothing finite: the data or the model is broken
                    raise TrainingError(
                        f"training stopped: the {method} loss is {loss_value} at epoch {epoch}, step "
                        f"{step} (non-finite data, or a learning rate too large: --lr {config.lr}); "
                        f"no checkpoint written")
                if not bool(keep.all()):
                    dropped += int((~keep).sum())
                    batch, s0, acts, target = batch[keep], s0[keep], acts[keep], target[keep]
                    lengths = lengths[keep] if trajectories else None
                    loss, size, sq, valid = batch_loss(batch, lengths, s0, acts, target)
                    loss_value = float(loss.detach())
                if not math.isfinite(loss_value):
                    # every example's errors finite, their sum not (a rollout close to
                    # overflowing): no update, counted
                    skipped += 1
                    continue
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            if manual is not None:  # the loss's graph ends at the predictions: through time by hand
                manual.backward(manual_pred.pop().grad)
            norm = None
            if config.grad_clip_norm:
                norm = torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip_norm)
            if (norm is None or not bool(torch.isfinite(norm))) and not _finite_gradients(model):
                # a finite loss whose gradient overflows: no update (Adam would write NaN
                # into the weights), counted
                skipped += 1
                optimiser.zero_grad(set_to_none=True)
                continue
            optimiser.step()
            step += 1
            total += loss_value * size
            count += size
        rec = record(epoch, total / max(count, 1))
        if bar is not None:
            post = {"loss": f"{rec['train_loss']:.3g}", "below_gamma": f"{rec['fraction_below_gamma']:.2f}"}
            if "val_mean_error" in rec:
                post["val_err"] = f"{rec['val_mean_error']:.4f}"
            bar.set_postfix(post)
            bar.update(1)
    if bar is not None:
        bar.close()
    check_finite_model(model, f"after {method} training")
    model.eval()
    history.seconds = time.perf_counter() - t0
    history.steps = step
    history.nonfinite_examples_dropped = dropped
    history.nonfinite_steps_skipped = skipped
    return history



def _finite_rows(sq: torch.Tensor, valid: torch.Tensor | None) -> torch.Tensor:
    """(B,) bool: the examples of a batch whose squared errors are all finite (inside their
    lengths).

    An open-loop rollout can diverge during a fine-tune until its squared error overflows
    float32 (issue 26: AllDataNoMDE, rope, iteration 19). The original has no defined
    behaviour for that batch: its fine-tune runs with ``detect_anomaly=True`` and
    ``gradient_clip_val=0.01`` (``state_space_dynamics/train_test_dynamics.py`` lines 82-92 at
    cdee39f6), so the step either stops at a NaN gradient or writes NaN into the weights. Here
    the example is left out of that step and counted; a batch with nothing else still stops
    training. Where every example is finite but their sum is not (a rollout close to
    overflowing), the step makes no update, counted with the steps skipped for a non-finite
    gradient."""
    bad = ~torch.isfinite(sq.detach())
    if valid is not None:
        bad &= valid
    return ~bad.any(dim=1)


def _finite_gradients(model) -> bool:
    """Every gradient of ``model`` finite (after clipping: an overflowed norm with finite
    gradients scales them to 0, as before; an infinite one leaves NaN)."""
    return all(bool(torch.isfinite(p.grad).all()) for p in model.parameters() if p.grad is not None)

def check_finite_model(model: DynamicsModel, when: str) -> None:
    """Raise TrainingError naming the first non-finite weight or normaliser buffer."""
    for name, tensor in list(model.named_parameters()) + list(model.named_buffers()):
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            kind = "normaliser" if "normalizer" in name else "weight"
            raise TrainingError(f"training stopped: {kind} '{name}' is not finite {when}; no "
                                f"checkpoint written")


def fine_tune(
    model: DynamicsModel,
    transitions: Transitions,
    method: str,
    domain: Domain,
    config: TrainConfig | None = None,
    callbacks: list[Callable[[dict], None]] | None = None,
    validation: Transitions | None = None,
    progress: bool = False,
    in_place: bool = True,
) -> tuple[DynamicsModel, TrainHistory]:
    """Fine-tune ``model`` on target ``transitions`` with ``method``; (model, history).

    With ``in_place=False`` the given model is left untouched and a fine-tuned copy returned
    (the offline validation fine-tunes every method from the same pre-trained model).
    """
    config = config or finetune_config()
    if not in_place:
        model = copy.deepcopy(model)
    history = train(model, transitions, method, domain, config, validation=validation,
                    callbacks=callbacks, progress=progress, progress_desc=f"fine-tune {method}")
    return model, history


def pretrain(
    model: DynamicsModel,
    transitions: Transitions,
    domain: Domain,
    config: TrainConfig | None = None,
    validation: Transitions | None = None,
    callbacks: list[Callable[[dict], None]] | None = None,
    progress: bool = False,
) -> TrainHistory:
    """Fit the normalisers on ``transitions`` and train with ``all_data`` (in place)."""
    config = config or pretrain_config()
    ok = usable_mask(transitions)
    model.fit_normalizers(transitions.states[ok], transitions.actions[ok], transitions.next_states[ok])
    check_finite_model(model, "after fitting the normalisers on the training data")
    # The absolute-position input (gripper frame) stays zero while pre-training, so the source
    # model is exactly equivariant; fine-tuning trains it (target contact depends on position).
    frozen = getattr(model, "absolute_layer", None)
    if frozen is not None:
        frozen.weight.requires_grad_(False)
    # all_data weighs nothing by gamma: it only measures the per-epoch records ("fraction below
    # gamma"), against the domain's when none is given (the model has no calibrated gamma yet)
    measured = config if config.gamma is not None else replace(config, gamma=float(domain.gamma))
    try:
        history = train(model, transitions, "all_data", domain, measured, validation=validation,
                        callbacks=callbacks, progress=progress, progress_desc="pre-train")
        history.config = config.to_dict()  # the hyperparameters as given
        return history
    finally:
        if frozen is not None:
            frozen.weight.requires_grad_(True)
