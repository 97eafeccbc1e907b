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
  motion of the reference point, which centring removes);
* head: an MLP over both, softplus output times a label scale (so d_hat >= 0 and starts near
  the typical label).

Loss: mean((d_hat - d)^2 * exp(-k d)) with k = 10 (the paper's k_MDE): large errors matter less,
as only the region below d_max must be accurate. Adam, lr 5e-4, batch 32 (the original's).

Labels come from the CURRENT dynamics model: :func:`relabel` recomputes the predicted next
states and d whenever the dynamics model changes (the original kept stale labels).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import nn

from focus_drake.domains.base import Domain, get_domain
from focus_drake.voxels import CROP_CHANNELS, CropSpec, PatchLayout, VoxelGrid, patch_crops

CHECKPOINT_FORMAT = "focus_drake.mde"
CHECKPOINT_VERSION = 1

DynamicsPredict = Callable[[np.ndarray, np.ndarray], np.ndarray]


# ---------------------------------------------------------------------------------------
# Config and data
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class MDEConfig:
    """Hyperparameters of the MDE network and its training.

    Attributes:
        use_voxels: use the voxel-crop branch (needs a CropSpec; off for domains without a
            scene grid, such as water).
        patch_levels: (factor, channels) of each patch convolution, finest first: a Conv3d
            with kernel = stride = factor and that many output channels, then ReLU. The crop
            size must be divisible by the product of the factors.
        voxel_features: width of the linear layer after the flattened CNN output.
        mlp_hidden: hidden widths of the state MLP.
        head_hidden: hidden width of the head.
        k: loss weight exponent, weight exp(-k d) (paper: 10).
        lr, batch_size: Adam learning rate and mini-batch (original: 5e-4, 32).
        grad_clip: max gradient norm (None: off).
    """

    use_voxels: bool = True
    patch_levels: tuple = ((4, 32), (2, 64))
    voxel_features: int = 128
    mlp_hidden: tuple = (256, 256)
    head_hidden: int = 128
    k: float = 10.0
    lr: float = 5e-4
    batch_size: int = 32
    grad_clip: float | None = 1.0

    def __post_init__(self):
        object.__setattr__(self, "patch_levels",
                           tuple((int(f), int(c)) for f, c in self.patch_levels))
        object.__setattr__(self, "mlp_hidden", tuple(int(c) for c in self.mlp_hidden))
        if any(f < 1 or c < 1 for f, c in self.patch_levels):
            raise ValueError(f"MDEConfig.patch_levels must be positive, got {self.patch_levels}")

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


@dataclass
class MDEDataset:
    """Transitions with the dynamics model's predictions and the resulting error labels.

    Attributes:
        states, actions, next_states: (N, S), (N, A), (N, S): observed transitions.
        predicted_next: (N, S) the dynamics model's prediction of next_states.
        labels: (N,) d = domain.distance(predicted_next, next_states).
        domain: the domain (for the distance).
    """

    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray
    predicted_next: np.ndarray
    labels: np.ndarray
    domain: Domain

    def __len__(self) -> int:
        return int(self.states.shape[0])

    def subset(self, index) -> "MDEDataset":
        index = np.asarray(index)
        return MDEDataset(self.states[index], self.actions[index], self.next_states[index],
                          self.predicted_next[index], self.labels[index], self.domain)

    @staticmethod
    def from_transitions(transitions, domain: Domain, dynamics_predict: DynamicsPredict,
                         batch_size: int = 4096) -> "MDEDataset":
        """Build from a :class:`focus_drake.data.Transitions` (or anything with ``states``,
        ``actions``, ``next_states``), labelled with ``dynamics_predict``."""
        states = np.asarray(transitions.states, float)
        empty = MDEDataset(states, np.asarray(transitions.actions, float),
                           np.asarray(transitions.next_states, float), np.zeros_like(states),
                           np.zeros(len(states)), domain)
        return relabel(empty, dynamics_predict, batch_size=batch_size)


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
        for f, layer in zip(self.factors, self.levels):
            x = torch.relu(layer(x.reshape(b, -1, f ** 3 * x.shape[-1])))
        return torch.relu(self.out(x.reshape(b, -1)))


class MDENetwork(nn.Module):
    """The torch module: (features (B, F), crops (B, 4, n, n, n) or None) -> d_hat (B,).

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

    def forward(self, features: torch.Tensor, crops: torch.Tensor | None = None) -> torch.Tensor:
        """``crops``: (B, n^3, 4) in the PatchLayout of the config (see :func:`patch_crops`)."""
        h = self.state_mlp((features - self.feature_mean) / self.feature_std)
        if self.cnn is not None:
            if crops is None:
                raise ValueError("MDENetwork: this network uses voxels but no crops were given")
            h = torch.cat([h, self.cnn(crops)], dim=-1)
        return nn.functional.softplus(self.head(h)).squeeze(-1) * self.label_scale


# ---------------------------------------------------------------------------------------
# The estimator: network + domain + crop spec + scene grid
# ---------------------------------------------------------------------------------------
class ModelDeviationEstimator:
    """An MDE for one domain: batched numpy calls, training, checkpoints.

    Args:
        domain: the Domain (or its name).
        config: MDEConfig.
        crop_spec: CropSpec of the voxel branch (default CropSpec() when config.use_voxels).
        scene: occupancy grid of the static scene (None: empty environment channel); can be
            replaced later with :meth:`set_scene` (for example a new target scene).
        seed: seed of the weight initialisation.
    """

    def __init__(self, domain: Domain | str, config: MDEConfig | None = None,
                 crop_spec: CropSpec | None = None, scene: VoxelGrid | None = None,
                 seed: int = 0):
        self.domain = get_domain(domain) if isinstance(domain, str) else domain
        self.config = config or MDEConfig()
        if self.config.use_voxels:
            crop_spec = crop_spec or CropSpec()
            needed = max(3 * crop_spec.num_points, crop_spec.left_gripper + 3,
                         crop_spec.right_gripper + 3)
            if needed > self.domain.state_dim:
                raise ValueError(f"CropSpec needs state entries up to {needed}, domain "
                                 f"'{self.domain.name}' has {self.domain.state_dim}")
        else:
            crop_spec = None
        self.crop_spec = crop_spec
        self.scene = scene
        self.normalised = False
        gen_state = torch.random.get_rng_state()
        torch.manual_seed(seed)
        self.net = MDENetwork(feature_dim(self.domain), self.config, crop_spec)
        torch.random.set_rng_state(gen_state)
        self.inference_batch_size = 1024

    # -- inputs -------------------------------------------------------------------------
    def set_scene(self, scene: VoxelGrid | None) -> None:
        self.scene = scene

    def _inputs(self, states, actions, predicted_next):
        states = np.asarray(states, dtype=float)
        actions = np.asarray(actions, dtype=float)
        predicted_next = np.asarray(predicted_next, dtype=float)
        s, a = self.domain.state_dim, self.domain.action_dim
        for name, arr, width in (("states", states, s), ("actions", actions, a),
                                 ("predicted_next", predicted_next, s)):
            if arr.ndim != 2 or arr.shape[1] != width:
                raise ValueError(f"MDE: {name} must be (B, {width}), got {arr.shape}")
        feats = torch.from_numpy(
            mde_features(self.domain, states, actions, predicted_next).astype(np.float32))
        crops = None
        if self.crop_spec is not None:
            crops = torch.from_numpy(self.crops(states))
        return feats, crops

    def crops(self, states: np.ndarray) -> np.ndarray:
        """The network's crop input (B, n^3, 4) for states (B, S)."""
        return patch_crops(states, self.crop_spec, self.scene, self.net.cnn.layout)

    # -- inference ------------------------------------------------------------------------
    def predict_error(self, states, actions, predicted_next) -> np.ndarray:
        """Predicted model error d_hat (B,) for batched numpy inputs (B, S), (B, A), (B, S)."""
        states = np.asarray(states, dtype=float)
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
                feats, crops = self._inputs(states[sl], np.asarray(actions)[sl],
                                            np.asarray(predicted_next)[sl])
                out.append(self.net(feats, crops).numpy().astype(float))
        return np.concatenate(out)

    __call__ = predict_error

    # -- training -------------------------------------------------------------------------
    def fit_normalisation(self, dataset: MDEDataset) -> None:
        """Feature mean/std and label scale from ``dataset`` (done once, when training from
        scratch; fine-tuning keeps them so the network's inputs mean the same)."""
        feats = mde_features(self.domain, dataset.states, dataset.actions, dataset.predicted_next)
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

    def loss_on(self, dataset: MDEDataset) -> float:
        """The weighted MDE loss over a whole dataset (no gradient)."""
        pred = self.predict_error(dataset.states, dataset.actions, dataset.predicted_next)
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
             crop_spec: CropSpec | None = None, config: MDEConfig | None = None
             ) -> "ModelDeviationEstimator":
        """Load a checkpoint written by :meth:`save`.

        ``domain``, ``crop_spec``, ``config``: what the caller expects; a checkpoint that
        disagrees raises ValueError naming the file and the field.
        """
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"MDE checkpoint not found: {path}")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001 - name the file whatever torch raised
            raise ValueError(f"cannot read MDE checkpoint {path}: {exc}") from exc
        if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{path} is not an MDE checkpoint (format "
                             f"{payload.get('format') if isinstance(payload, dict) else None!r})")
        if payload.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"MDE checkpoint {path}: version {payload.get('version')}, this "
                             f"code reads version {CHECKPOINT_VERSION}")
        for key in ("domain", "state_dim", "action_dim", "config", "crop_spec", "state_dict"):
            if key not in payload:
                raise ValueError(f"MDE checkpoint {path} lacks field '{key}'")
        if domain is not None:
            dom = get_domain(domain) if isinstance(domain, str) else domain
            if dom.name != payload["domain"]:
                raise ValueError(f"MDE checkpoint {path}: domain '{payload['domain']}', "
                                 f"expected '{dom.name}'")
        else:
            dom = get_domain(payload["domain"])
        for key, have in (("state_dim", dom.state_dim), ("action_dim", dom.action_dim)):
            if payload[key] != have:
                raise ValueError(f"MDE checkpoint {path}: {key} {payload[key]}, domain "
                                 f"'{dom.name}' has {have}")
        saved_config = MDEConfig.from_dict(payload["config"])
        if config is not None and config != saved_config:
            raise ValueError(f"MDE checkpoint {path}: config {saved_config} differs from the "
                             f"expected {config}")
        saved_crop = (CropSpec.from_dict(payload["crop_spec"])
                      if payload["crop_spec"] is not None else None)
        if crop_spec is not None and crop_spec != saved_crop:
            raise ValueError(f"MDE checkpoint {path}: crop_spec {saved_crop} differs from the "
                             f"expected {crop_spec}")
        scene = None
        if payload.get("scene") is not None:
            sc = payload["scene"]
            scene = VoxelGrid(sc["origin"].numpy().astype(float), float(sc["resolution"]),
                              sc["occupancy"].numpy().astype(bool), str(sc["key"]))
        mde = ModelDeviationEstimator(dom, saved_config, saved_crop, scene)
        try:
            mde.net.load_state_dict(payload["state_dict"])
        except RuntimeError as exc:
            raise ValueError(f"MDE checkpoint {path}: weights do not fit the network of its "
                             f"config: {exc}") from exc
        mde.normalised = bool(payload.get("normalised", True))
        return mde


def _plain(obj):
    """Tuples to lists, recursively (checkpoints are loaded with weights_only=True)."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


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
    if not mde.normalised:
        mde.fit_normalisation(dataset)
    rng = np.random.default_rng(seed)
    opt = torch.optim.Adam(mde.net.parameters(), lr=cfg.lr)
    # Features are cheap to precompute once; crops are built per batch (16 kB a sample).
    all_feats = torch.from_numpy(mde_features(mde.domain, dataset.states, dataset.actions,
                                              dataset.predicted_next).astype(np.float32))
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
            crops = None
            if mde.crop_spec is not None:
                crops = torch.from_numpy(mde.crops(dataset.states[idx]))
            pred = mde.net(all_feats[idx], crops)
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
