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
  ``torch.inference_mode`` and float32 inside (the network's layers in bf16 with
  ``inference_precision = "bf16"``, :mod:`focus_drake.learning.precision`); used by planners
  and Drake systems.
"""


from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from focus_drake.domains.base import Domain, get_domain
from focus_drake.learning.defaults import DEFAULT_HIDDEN
from focus_drake.learning.normalization import Normalizer
from focus_drake.learning.precision import ReducedCopies, check_precision
from focus_drake.yaml_config import KeepsTuples

ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "silu": nn.SiLU}

FRAMES = ("centroid", "gripper")
ARCHITECTURES = ("mlp", "conv1d")


@dataclass
class DynamicsConfig(KeepsTuples):
    """Architecture of the dynamics model (saved in every checkpoint; loads with pydrake's
    ``yaml_load_typed``, see :mod:`focus_drake.yaml_config`). ``hidden`` is a tuple at run time.

    ``frame`` - the frame the network sees states, actions and deltas in:

    * ``"centroid"`` (default, as before): positions relative to the domain's reference point
      (rope centroid), world orientation. Translation-invariant.
    * ``"gripper"`` (rope only): origin at the gripper midpoint, x along the horizontal
      left-to-right gripper direction, z up. The network predicts deltas in that frame and they
      are rotated back, so the model is exactly equivariant to rotations about the vertical axis
      and to translations (no extra data needed).

    ``absolute_inputs`` (gripper frame only): also feed the frame's world position and yaw
    (cos, sin) through a separate first-layer input that starts at zero and is frozen during
    pre-training (the source model stays exactly equivariant) and trains during fine-tuning, so a
    target model can learn position-dependent effects (contact with the scene).

    ``architecture``: ``"mlp"`` (``hidden`` layers) or ``"conv1d"`` (a dilated 1-D convolution
    over the 25 rope points, ``conv_channels`` wide, ``conv_layers`` deep; rope only; the gripper
    and action features are broadcast to every point; gripper deltas from a pooled head).
    """

    _tuple_fields = ("hidden",)

    hidden: list[int] = DEFAULT_HIDDEN
    activation: str = "relu"
    frame: str = "centroid"
    absolute_inputs: bool = False
    architecture: str = "mlp"
    conv_channels: int = 64
    conv_layers: int = 4
    conv_kernel: int = 5

    def __post_init__(self):
        self.hidden = tuple(int(h) for h in self.hidden)
        if not self.hidden or any(h <= 0 for h in self.hidden):
            raise ValueError(f"hidden sizes must be positive integers, got {self.hidden}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation '{self.activation}'; known: {sorted(ACTIVATIONS)}")
        if self.frame not in FRAMES:
            raise ValueError(f"unknown frame '{self.frame}'; known: {list(FRAMES)}")
        if self.architecture not in ARCHITECTURES:
            raise ValueError(f"unknown architecture '{self.architecture}'; known: {list(ARCHITECTURES)}")
        if self.absolute_inputs and self.frame != "gripper":
            raise ValueError("absolute_inputs needs frame 'gripper' (the centroid frame already "
                             "sees world orientation)")
        if self.absolute_inputs and self.architecture != "mlp":
            raise ValueError("absolute_inputs is implemented for the mlp architecture")
        for name in ("conv_channels", "conv_layers", "conv_kernel"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        self.absolute_inputs = bool(self.absolute_inputs)

    def check_domain(self, domain: Domain) -> None:
        """Raise ValueError unless a model of this config can be built for ``domain`` (the
        gripper frame and the conv1d architecture are the rope's). :class:`DynamicsModel`
        calls it, and so does the checkpoint loader first, to name the field of a bad file."""
        if (self.frame == "gripper" or self.architecture == "conv1d") and not domain.point_chain:
            raise ValueError(f"frame '{self.frame}' / architecture '{self.architecture}' "
                             f"are for the rope domain, not '{domain.name}'")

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


ABSOLUTE_FEATURES = 5  # frame origin (3) and yaw as (cos, sin)


class ChainConv(nn.Module):
    """Dilated 1-D convolution over the rope points: normalised flat features (B, 3P + G) ->
    normalised deltas (B, 3P + 6). Each point sees its own 3 coordinates, its index and the G
    global features (grippers, action); dilations 1, 2, 4, ... give the whole chain in view."""

    def __init__(self, num_points: int, global_dim: int, out_extra: int, channels: int, layers: int,
                 kernel: int, activation: str):
        super().__init__()
        self.num_points = num_points
        self.global_dim = global_dim
        convs = []
        c_in = 3 + 1 + global_dim
        for i in range(layers):
            dil = 2 ** i
            convs.append(nn.Conv1d(c_in, channels, kernel, padding=dil * (kernel - 1) // 2, dilation=dil))
            c_in = channels
        self.convs = nn.ModuleList(convs)
        self.act = ACTIVATIONS[activation]()
        self.point_head = nn.Conv1d(channels, 3, 1)
        self.global_head = nn.Linear(channels, out_extra)
        self.register_buffer("index", torch.linspace(-1.0, 1.0, num_points))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b = x.shape[0]
        p = self.num_points
        pts = x[:, :3 * p].reshape(b, p, 3).transpose(1, 2)  # (B, 3, P)
        glob = x[:, 3 * p:3 * p + self.global_dim, None].expand(b, self.global_dim, p)
        h = torch.cat([pts, self.index.expand(b, 1, p), glob], dim=1)
        for conv in self.convs:
            h = self.act(conv(h))
        point = self.point_head(h).transpose(1, 2).reshape(b, 3 * p)
        return torch.cat([point, self.global_head(h.mean(dim=2))], dim=1)

    def flops(self) -> int:
        total = 0
        for conv in self.convs:
            total += 2 * conv.in_channels * conv.out_channels * conv.kernel_size[0] * self.num_points
        total += 2 * self.point_head.in_channels * 3 * self.num_points
        total += 2 * self.global_head.in_features * self.global_head.out_features
        return int(total)


def _rotate_xy(x: torch.Tensor, c: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Rotate every (x, y, z) triple of ``x`` (B, 3k) about the vertical axis by the angle with
    cosine ``c`` and sine ``s`` (B,)."""
    b = x.shape[0]
    t = x.reshape(b, -1, 3)
    c = c[:, None]
    s = s[:, None]
    xr = c * t[..., 0] - s * t[..., 1]
    yr = s * t[..., 0] + c * t[..., 1]
    return torch.stack([xr, yr, t[..., 2]], dim=-1).reshape(x.shape)


class DynamicsModel(nn.Module):
    """Dynamics ``s' = s + denorm(net(norm(features(s, a))))`` for one domain (see DynamicsConfig
    for the frames and architectures)."""

    def __init__(self, domain: Domain | str, config: DynamicsConfig | None = None):
        super().__init__()
        self.domain = get_domain(domain) if isinstance(domain, str) else domain
        self.config = config or DynamicsConfig()
        self.state_dim = self.domain.state_dim
        self.action_dim = self.domain.action_dim
        self.input_dim = self.state_dim + self.action_dim
        self.output_dim = self.state_dim
        self.thresholds = None  # calibrated gamma / d_max (focus_drake.learning.thresholds)
        self.config.check_domain(self.domain)
        self.input_normalizer = Normalizer(self.input_dim)
        self.output_normalizer = Normalizer(self.output_dim)
        if self.config.architecture == "conv1d":
            points = self.domain.reference_slice[1] // 3
            self.net = ChainConv(points, self.input_dim - 3 * points, self.output_dim - 3 * points,
                                 self.config.conv_channels, self.config.conv_layers,
                                 self.config.conv_kernel, self.config.activation)
        else:
            self.net = mlp([self.input_dim, *self.config.hidden, self.output_dim], self.config.activation)
        if self.config.absolute_inputs:
            self.absolute_normalizer = Normalizer(ABSOLUTE_FEATURES)  # mlp only (DynamicsConfig)
            self.absolute_layer = nn.Linear(ABSOLUTE_FEATURES, self.config.hidden[0], bias=False)
            nn.init.zeros_(self.absolute_layer.weight)
        else:
            self.absolute_layer = None
        # predict()'s network precision: "fp32", or "bf16" (set it from
        # precision.resolve_precision, which gives bf16 only on a CPU with native bf16)
        self.inference_precision = "fp32"
        self._reduced = ReducedCopies()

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
        """Multiply-adds x 2 of the network's layers for one forward transition."""
        if self.config.architecture == "conv1d":
            return self.net.flops()
        sizes = [self.input_dim, *self.config.hidden, self.output_dim]
        total = int(sum(2 * a * b for a, b in zip(sizes[:-1], sizes[1:])))
        if self.absolute_layer is not None:
            total += 2 * ABSOLUTE_FEATURES * self.config.hidden[0]
        return total

    # -- frames -------------------------------------------------------------------------
    def _gripper_frame(self, states: torch.Tensor):
        """(origin (B, 3), cos yaw (B,), sin yaw (B,)) of the gripper frame."""
        ref = list(self.domain.action_reference_indices)  # left (3), right (3) gripper
        left = states[:, ref[0:3]]
        right = states[:, ref[3:6]]
        d = right - left
        yaw = torch.atan2(d[:, 1], d[:, 0])
        return 0.5 * (left + right), torch.cos(yaw), torch.sin(yaw)

    def _frame_features(self, states, actions):
        """(network input (B, input_dim), frame) with frame = None for the centroid frame."""
        if self.config.frame == "centroid":
            feats = torch.cat([self.domain.centred_state(states),
                               self.domain.action_delta(states, actions)], dim=-1)
            return feats, None
        origin, c, s = self._gripper_frame(states)
        shifted = (states.reshape(states.shape[0], -1, 3) - origin[:, None, :]).reshape(states.shape)
        feats = torch.cat([_rotate_xy(shifted, c, -s),
                           _rotate_xy(self.domain.action_delta(states, actions), c, -s)], dim=-1)
        return feats, (origin, c, s)

    def features(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """The raw (un-normalised) network input (B, input_dim)."""
        return self._frame_features(states, actions)[0]

    def _absolute(self, frame) -> torch.Tensor:
        origin, c, s = frame
        return torch.cat([origin, c[:, None], s[:, None]], dim=-1)

    @torch.no_grad()
    def fit_normalizers(self, states, actions, next_states) -> "DynamicsModel":
        """Fit input and output statistics on (source) transitions, numpy arrays (N, .)."""
        s = torch.as_tensor(np.asarray(states), dtype=torch.float64)
        a = torch.as_tensor(np.asarray(actions), dtype=torch.float64)
        ns = torch.as_tensor(np.asarray(next_states), dtype=torch.float64)
        feats, frame = self._frame_features(s, a)
        delta = ns - s
        if frame is not None:
            delta = _rotate_xy(delta, frame[1], -frame[2])
            if self.absolute_layer is not None:
                self.absolute_normalizer.fit(self._absolute(frame).numpy())
        self.input_normalizer.fit(feats.numpy())
        self.output_normalizer.fit(delta.numpy())
        return self

    # -- prediction ---------------------------------------------------------------------
    def _network(self, x: torch.Tensor, frame, reduced: bool = False) -> torch.Tensor:
        """The layers on normalised features; ``reduced``: their bf16 copies (float32 in and
        out, inference only)."""
        net, absolute = self.net, self.absolute_layer
        if reduced:
            net, absolute = self._reduced.get(net, absolute)
        dtype = x.dtype
        x = x.to(torch.bfloat16) if reduced else x
        if absolute is None:
            return net(x).to(dtype)
        extra = self.absolute_normalizer.normalize(self._absolute(frame)).to(x.dtype)
        return net[1:](net[0](x) + absolute(extra)).to(dtype)

    def forward(self, states: torch.Tensor, actions: torch.Tensor, reduced: bool = False) -> torch.Tensor:
        """Predicted next states (B, state_dim), differentiable (``reduced``: the layers in
        bf16, for inference)."""
        feats, frame = self._frame_features(states, actions)
        delta = self.output_normalizer.denormalize(
            self._network(self.input_normalizer.normalize(feats), frame, reduced))
        if frame is not None:
            delta = _rotate_xy(delta, frame[1], frame[2])
        return states + delta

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
        reduced = check_precision("DynamicsModel.inference_precision",
                                  self.inference_precision) == "bf16"
        with torch.inference_mode():
            out = self(s, a, reduced=reduced).numpy().astype(np.float64)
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
        return (f"domain={self.domain.name}, architecture={self.config.architecture}, "
                f"frame={self.config.frame}, hidden={list(self.config.hidden)}")
