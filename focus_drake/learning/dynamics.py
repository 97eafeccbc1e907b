"""The learned dynamics model: an MLP predicting state deltas (pure torch, no Drake).

Input features (rope: 81 + 6 = 87): the state in a frame centred on the domain's reference point
(``domain.centred_state``) and the action as target-minus-current (``domain.action_delta``).
Output: the change of every state entry (rope: 81), so ``s' = s + delta``. Features and deltas
are normalised by :class:`~focus_drake.learning.normalization.Normalizer` buffers fitted on
source data; they are part of the model and saved with it.

Two entry points:

* ``forward(states, actions)`` - torch in, torch out, differentiable; used by the trainers
  (and chained for open-loop rollouts, :meth:`DynamicsModel.rollout`).
* ``predict(states, actions)`` - numpy in, numpy (float64) out, batched, under
  ``torch.inference_mode`` and float32 inside; used by planners and Drake systems.
"""


from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from focus_drake.domains import Domain, get_domain
from focus_drake.learning.normalization import Normalizer
from focus_drake.yaml_config import KeepsTuples

ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "silu": nn.SiLU}

# Default hidden layers. The original used [1024, 1024]; on the 2-core CPU here that model is
# compute-bound at about 100k transitions/s at batch 1024, a 512 x 512 one reaches about 390k/s.
# See docs/learning.md for the accuracy/speed comparison behind this choice.
DEFAULT_HIDDEN = (512, 512)


@dataclass
class DynamicsConfig(KeepsTuples):
    """Architecture of the dynamics MLP (saved in every checkpoint; loads with pydrake's
    ``yaml_load_typed``, see :mod:`focus_drake.yaml_config`). ``hidden`` is a tuple at run time."""

    _tuple_fields = ("hidden",)

    hidden: list[int] = DEFAULT_HIDDEN
    activation: str = "relu"

    def __post_init__(self):
        self.hidden = tuple(int(h) for h in self.hidden)
        if not self.hidden or any(h <= 0 for h in self.hidden):
            raise ValueError(f"hidden sizes must be positive integers, got {self.hidden}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation '{self.activation}'; known: {sorted(ACTIVATIONS)}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d


def parse_hidden(text: str) -> tuple[int, ...]:
    """``"512,512"`` -> ``(512, 512)`` (for command lines)."""
    try:
        return tuple(int(x) for x in str(text).replace("x", ",").split(",") if x.strip())
    except ValueError as exc:
        raise ValueError(f"hidden sizes must look like '512,512', got '{text}'") from exc


def mlp(sizes: list[int], activation: str) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(ACTIVATIONS[activation]())
    return nn.Sequential(*layers)


class DynamicsModel(nn.Module):
    """MLP dynamics ``s' = s + denorm(net(norm([centred(s), a - s_ref])))`` for one domain."""

    def __init__(self, domain: Domain | str, config: DynamicsConfig | None = None):
        super().__init__()
        self.domain = get_domain(domain) if isinstance(domain, str) else domain
        self.config = config or DynamicsConfig()
        self.state_dim = self.domain.state_dim
        self.action_dim = self.domain.action_dim
        self.input_dim = self.state_dim + self.action_dim
        self.output_dim = self.state_dim
        self.input_normalizer = Normalizer(self.input_dim)
        self.output_normalizer = Normalizer(self.output_dim)
        self.net = mlp([self.input_dim, *self.config.hidden, self.output_dim], self.config.activation)

    # -- shapes and bookkeeping ---------------------------------------------------------
    @property
    def shapes(self) -> dict:
        return {
            "state_dim": self.state_dim,
            "action_dim": self.action_dim,
            "input_dim": self.input_dim,
            "output_dim": self.output_dim,
            "hidden": list(self.config.hidden),
        }

    def flops_per_transition(self) -> int:
        """Multiply-adds x 2 of the linear layers for one forward transition."""
        sizes = [self.input_dim, *self.config.hidden, self.output_dim]
        return int(sum(2 * a * b for a, b in zip(sizes[:-1], sizes[1:])))

    # -- normalisation ------------------------------------------------------------------
    def features(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """The raw (un-normalised) network input (B, input_dim)."""
        return torch.cat(
            [self.domain.centred_state(states), self.domain.action_delta(states, actions)], dim=-1
        )

    @torch.no_grad()
    def fit_normalizers(self, states, actions, next_states) -> "DynamicsModel":
        """Fit input and output statistics on (source) transitions, numpy arrays (N, .)."""
        s = torch.as_tensor(np.asarray(states), dtype=torch.float64)
        a = torch.as_tensor(np.asarray(actions), dtype=torch.float64)
        ns = torch.as_tensor(np.asarray(next_states), dtype=torch.float64)
        self.input_normalizer.fit(self.features(s, a).numpy())
        self.output_normalizer.fit((ns - s).numpy())
        return self

    # -- prediction ---------------------------------------------------------------------
    def forward(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Predicted next states (B, state_dim), differentiable."""
        x = self.input_normalizer.normalize(self.features(states, actions))
        return states + self.output_normalizer.denormalize(self.net(x))

    def rollout(self, states0: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Open-loop rollout: ``states0`` (B, S), ``actions`` (B, T, A) -> predictions (B, T, S)
        where prediction t is the state after action t (each step fed the previous prediction)."""
        out = []
        s = states0
        for t in range(actions.shape[1]):
            s = self(s, actions[:, t])
            out.append(s)
        return torch.stack(out, dim=1)

    def predict(self, states, actions) -> np.ndarray:
        """Batched numpy call for planners: (B, S), (B, A) -> (B, S) float64 (or (S,) -> (S,))."""
        states = np.asarray(states)
        actions = np.asarray(actions)
        single = states.ndim == 1
        s = torch.from_numpy(np.ascontiguousarray(states, dtype=np.float32).reshape(-1, self.state_dim))
        a = torch.from_numpy(np.ascontiguousarray(actions, dtype=np.float32).reshape(-1, self.action_dim))
        if s.shape[0] != a.shape[0]:
            raise ValueError(f"predict: {s.shape[0]} states but {a.shape[0]} actions")
        with torch.inference_mode():
            out = self(s, a).numpy().astype(np.float64)
        return out[0] if single else out

    def errors(self, states, actions, next_states, batch_size: int = 8192) -> np.ndarray:
        """Per-transition model error ``domain.distance(predicted, observed)`` (N,), numpy."""
        n = len(states)
        out = np.empty(n)
        for i in range(0, n, batch_size):
            pred = self.predict(states[i:i + batch_size], actions[i:i + batch_size])
            out[i:i + batch_size] = self.domain.distance(pred, np.asarray(next_states[i:i + batch_size]))
        return out

    def extra_repr(self) -> str:
        return f"domain={self.domain.name}, hidden={list(self.config.hidden)}"
