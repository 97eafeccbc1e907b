"""The MDE's previous-error input along planned edges (pure numpy, no Drake).

An MDE trained on open-loop labels (:func:`focus_drake.learning.mde.dataset.open_loop_dataset`) takes
the error of an edge's start state as an input. In a tree that error is the MDE's prediction
for the edge into the parent node, and 0 at the root, whose state is observed: the original
sets ``start_state['error'] = 0`` (``link_bot_planning/src/link_bot_planning/
ompl_rrt_wrapper.py`` line 379) and stores each new node's predicted error (line 209), which
the next edge reads as its previous error (``mde/src/mde/torch_mde.py`` line 192). Shortcut
smoothing re-scores a re-propagated sub-path from the error at its first state (line 519).

An MDE without that input (``uses_previous_error`` False or absent: the one-step MDE, the
analytic test MDEs) is called as before, in one batch.
"""

from __future__ import annotations

import numpy as np


def uses_previous_error(mde) -> bool:
    """Whether ``mde.predict_error`` takes ``previous_errors`` (False for None)."""
    return bool(getattr(mde, "uses_previous_error", False))


def node_previous_errors(errors) -> np.ndarray:
    """The previous-error input of edges leaving nodes whose stored errors are ``errors``:
    the root's (NaN: no edge into it) is 0."""
    return np.nan_to_num(np.asarray(errors, dtype=float), nan=0.0)


def chained_errors(mde, states, actions, next_states, lengths, first_previous) -> np.ndarray:
    """Predicted errors (M,) of edges grouped into consecutive paths.

    ``states``, ``actions``, ``next_states``: (M, .) edges, path by path, each path's edges in
    order (its ``lengths`` (P,) sum to M); ``first_previous`` (P,): the error of each path's
    first state. Edge k > 0 of a path reads edge k - 1's prediction as its previous error, so
    the calls run one per step index (over every path that long); an MDE that does not read
    previous errors is called once."""
    lengths = np.asarray(lengths, dtype=np.int64)
    m = int(lengths.sum())
    if m == 0:
        return np.zeros(0)
    if not uses_previous_error(mde):
        return np.asarray(mde.predict_error(states, actions, next_states),
                          dtype=float).reshape(m)
    starts = np.cumsum(lengths) - lengths
    first_previous = node_previous_errors(first_previous).reshape(lengths.size)
    out = np.empty(m)
    for step in range(int(lengths.max())):
        paths = np.flatnonzero(lengths > step)
        rows = starts[paths] + step
        previous = first_previous[paths] if step == 0 else out[rows - 1]
        out[rows] = np.asarray(mde.predict_error(states[rows], actions[rows], next_states[rows],
                                                 previous_errors=previous),
                               dtype=float).reshape(rows.size)
    return out
