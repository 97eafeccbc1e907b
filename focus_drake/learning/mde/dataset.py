"""The MDE's training data: edges with the dynamics model's predictions and their error labels
(:class:`MDEDataset`), one-step (:func:`relabel`) or open-loop along each episode
(:func:`open_loop_dataset`)."""

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import torch

from focus_drake.domains.base import Domain

DynamicsPredict = Callable[[np.ndarray, np.ndarray], np.ndarray]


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
