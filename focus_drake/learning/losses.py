"""The FOCUS loss and its baselines (paper Eq. 1), pure torch.

    L = 1/T sum_t  ||s_hat^t - s^t||^2 * w^t
    w^t = 1 - sigmoid(phi(j) * (e^t - gamma))

* ``e^t`` is the domain's model error ``domain.distance(s_hat^t, s^t)`` (rope: L2 norm over the
  3N rope coordinates, 75 for the shipped N = 25 points, as in the original code; the paper's text writes the squared norm, the
  original compared the plain norm with gamma = 0.08 - we follow the code, so gamma keeps the
  units of the distance, metres for rope). It is computed on detached predictions: no gradient
  flows through the weights.
* ``phi(j)`` is a schedule over the **optimiser step j within the current fine-tune**
  (``j = 0`` at the first step of every call of ``fine_tune``), as in the original. Why not a
  global counter: the schedule exists to start every adaptation soft (or, with a constant term,
  at a chosen hardness) and harden it as the model fits the data it is given. In the online
  loop each fine-tune starts from a model that has not seen the newest data; with a global
  counter later fine-tunes would start at an almost hard boundary and behave like
  ``low_initial_error`` on the new data. A restarted counter also makes one fine-tune a pure
  function of (model, data, config), which is what the offline validation compares.
* the squared error is summed over all state entries (rope points and grippers) in the state's
  units; the batch loss is the plain mean over transitions of ``error * weight`` (not divided
  by the sum of weights), as in the paper: when few transitions pass, the step is small.

Methods (by name, :data:`focus_drake.learning.defaults.METHODS`): ``focus`` (weights
recomputed at every step from the current model), ``all_data`` (all weights 1),
``low_initial_error`` (hard mask ``e < gamma`` computed once by the frozen source model before
training, then fixed).

**Trajectory training** (the trainer's ``examples="trajectories"``) weights the predicted state t
of an open-loop rollout by the PRODUCT of the masks of the errors before and after it,
``w^t = m(e^{t-1}) * m(e^t)``: a transition counts only where the rollout was right before and
after it, as the original code (``UDNN.low_error_mask``,
state_space_dynamics/src/state_space_dynamics/torch_udnn.py:153-172; soft masks at lines
157-160, the hard mask of LowInitialError at lines 161-163, from the frozen initial model's
rollout at lines 138-141). The state before the first action is the observed one, so its error
is 0 exactly: the first predicted state gets ``m(0) * m(e^1)``, which for the soft mask is
``sigmoid(phi * gamma) * m(e^1)`` (0.5 at j = 0, tending to 1) and for the hard mask ``m(e^1)``.
The original computes the same thing: its rollout includes the initial state (error 0) and
``F.pad(mask, [1, 0])`` gives that state itself weight 0 (line 167), a state whose loss is 0
anyway. See :func:`trajectory_focus_weight` and :func:`trajectory_low_initial_error_weight`.
"""

from __future__ import annotations

import re
from typing import Callable

import torch

_PHI_REGISTRY: dict[str, Callable[[float], float]] = {}


def register_phi(name: str, fn: Callable[[float], float]) -> None:
    """Register a named schedule phi(j) (a function of the step counter)."""
    _PHI_REGISTRY[name] = fn


class LinearPhi:
    """phi(j) = slope * j + offset; ``str()`` gives back the text it was parsed from."""

    def __init__(self, slope: float, offset: float):
        self.slope = float(slope)
        self.offset = float(offset)

    def __call__(self, step: float) -> float:
        return self.slope * float(step) + self.offset

    def __repr__(self) -> str:
        return f"LinearPhi({self.slope:g}*j + {self.offset:g})"


_UNSIGNED = r"(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
_TERM_RE = re.compile(rf"([+-]?)({_UNSIGNED})?(\*?j)?")


def _parse_linear(text: str) -> LinearPhi | None:
    """``"a*j+b"`` in any order of terms -> LinearPhi, or None if it is not of that form."""
    compact = text.replace(" ", "")
    if not compact:
        return None
    slope = offset = 0.0
    pos = 0
    while pos < len(compact):
        m = _TERM_RE.match(compact, pos)
        sign, number, j = m.group(1), m.group(2), m.group(3)
        if m.end() == pos or (number is None and j is None):
            return None
        if pos > 0 and not sign:  # terms after the first need an explicit sign
            return None
        value = float(number) if number is not None else 1.0
        value = -value if sign == "-" else value
        if j:
            slope += value
        else:
            offset += value
        pos = m.end()
    return LinearPhi(slope, offset)


def parse_phi(spec) -> Callable[[float], float]:
    """A schedule from a registered name, a number (constant), a callable, or ``"a*j+b"`` text.

    Accepted text: ``"0.5j"``, ``"0.5*j"``, ``"5j+3"``, ``"5*j + 3"``, ``"j"``, ``"10"``.
    """
    if callable(spec):
        return spec
    if isinstance(spec, (int, float)):
        return LinearPhi(0.0, spec)
    text = str(spec).strip()
    if text in _PHI_REGISTRY:
        return _PHI_REGISTRY[text]
    parsed = _parse_linear(text)
    if parsed is None:
        raise ValueError(
            f"cannot parse phi schedule '{spec}': use 'a*j+b' (e.g. '0.5j', '5j+3') or one of "
            f"{sorted(_PHI_REGISTRY)}"
        )
    return parsed


register_phi("rope", LinearPhi(0.5, 0.0))  # the original's rope schedule, 0.5 j
register_phi("water", LinearPhi(3.0, 5.0))  # the original's water schedule, 3 j + 5


def focus_weight(errors: torch.Tensor, step: float, gamma: float, phi) -> torch.Tensor:
    """w = 1 - sigmoid(phi(step) * (e - gamma)), computed without gradient.

    Args:
        errors: model errors e (any shape), same units as gamma.
        step: the step counter j (see module docstring).
        gamma: the FOCUS threshold (``domain.gamma``).
        phi: a schedule (anything :func:`parse_phi` accepts).
    """
    phi_fn = parse_phi(phi)
    with torch.no_grad():
        e = errors.detach()
        return 1.0 - torch.sigmoid(float(phi_fn(step)) * (e - float(gamma)))


def low_initial_error_weight(errors: torch.Tensor, gamma: float) -> torch.Tensor:
    """The LowInitialError mask: 1 where e < gamma, else 0 (no gradient)."""
    with torch.no_grad():
        return (errors.detach() < float(gamma)).to(errors.dtype if errors.is_floating_point() else torch.float32)


def consecutive_product(masks: torch.Tensor, initial: float | torch.Tensor) -> torch.Tensor:
    """``w[..., t] = masks[..., t-1] * masks[..., t]`` along the last axis, with ``initial`` the
    mask before the first entry (the mask of the observed start state)."""
    first = torch.as_tensor(initial, dtype=masks.dtype).expand(masks[..., :1].shape)
    return torch.cat([first, masks[..., :-1]], dim=-1) * masks


def trajectory_focus_weight(errors: torch.Tensor, step: float, gamma: float, phi) -> torch.Tensor:
    """FOCUS weights of the steps of open-loop rollouts: ``errors`` (..., T), the error of
    predicted state t; weight of t = ``focus_weight(e^{t-1}) * focus_weight(e^t)`` with
    ``e^{-1} = 0`` (the rollout starts at the observed state). No gradient."""
    masks = focus_weight(errors, step, gamma, phi)
    start = focus_weight(torch.zeros((), dtype=masks.dtype), step, gamma, phi)
    return consecutive_product(masks, start)


def trajectory_low_initial_error_weight(errors: torch.Tensor, gamma: float) -> torch.Tensor:
    """LowInitialError weights of rollout steps: 1 where both ``e^{t-1}`` and ``e^t`` are below
    gamma (``e^{-1} = 0``: below), else 0. ``errors`` are the frozen source model's."""
    return consecutive_product(low_initial_error_weight(errors, gamma), 1.0)


def squared_error(predicted: torch.Tensor, observed: torch.Tensor) -> torch.Tensor:
    """||s_hat - s||^2 summed over the state entries: (..., S) -> (...)."""
    return ((predicted - observed) ** 2).sum(dim=-1)


def weighted_loss(sq_errors: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
    """Mean over the batch (and over t = 1..T) of ``squared error * weight``."""
    if weights is None:
        return sq_errors.mean()
    return (sq_errors * weights.detach()).mean()


def masked_weighted_loss(sq_errors: torch.Tensor, weights: torch.Tensor | None,
                         valid: torch.Tensor) -> torch.Tensor:
    """Mean over the valid entries (padding excluded) of ``squared error * weight``.

    Every predicted step of the batch counts once, whatever the length of its rollout; the
    divisor is the number of steps, not the sum of weights, as :func:`weighted_loss`. (The
    original summed over time and averaged over the batch, ``torch_udnn.py:147`` and ``:182``:
    the same weighting of the steps, times the mean length: a scale that Adam normalises away,
    gradient clipping aside.)"""
    valid = valid.to(sq_errors.dtype)
    terms = sq_errors * valid if weights is None else sq_errors * weights.detach() * valid
    return terms.sum() / valid.sum().clamp_min(1.0)
