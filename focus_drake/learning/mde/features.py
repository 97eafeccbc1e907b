"""The MDE's state-branch features: [centred state, action delta, centred predicted next state,
predicted next state minus state], in numpy and compiled, and the check of their inputs."""

import numpy as np
import torch

from focus_drake.domains.base import Domain
from focus_drake.numba_compile import kernel_array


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
