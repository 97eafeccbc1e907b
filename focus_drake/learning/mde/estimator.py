"""The estimator: network, domain, crop spec and scene grid behind batched numpy calls,
training and checkpoints (:class:`ModelDeviationEstimator`)."""

import math
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from focus_drake.checks.fields import check_choice
from focus_drake.domains.base import Domain, get_domain
from focus_drake.learning.mde.config import MDEConfig, resolve_config, voxel_crop_spec
from focus_drake.learning.mde.dataset import MDEDataset
from focus_drake.learning.mde.features import (
    _base_features,
    _compiled_features,
    check_mde_inputs,
    feature_dim,
    mde_features,
)
from focus_drake.learning.mde.network import MDENetwork
from focus_drake.learning.precision import ReducedCopies, check_precision
from focus_drake.learning.mde.sparse_layer import INFERENCE_BACKENDS, SparseFirstLayer
from focus_drake.learning.mde.training import dataset_features, mde_loss, train_mde
from focus_drake.voxels.crops import CropSpec
from focus_drake.voxels.grid import VoxelGrid
from focus_drake.voxels.patches import patch_crops

CHECKPOINT_FORMAT = "focus_drake.mde"
CHECKPOINT_VERSION = 1


class ModelDeviationEstimator:
    """An MDE for one domain: batched numpy calls, training, checkpoints.

    Args:
        domain: the Domain (or its name).
        config: MDEConfig.
        crop_spec: CropSpec of the voxel branch (default: the domain's, ``domain.crop_spec()``,
            when config.use_voxels).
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
        # The network's precision in predict_error: "fp32", or "bf16" (set it from
        # learning.precision.resolve_precision: bf16 only on a CPU with native bf16)
        self.inference_precision = "fp32"
        self._reduced = ReducedCopies()
        self._sparse = None
        # The dynamics model whose errors the MDE learns (focus_drake.learning.pairing): its
        # fingerprint and name, recorded by record_dynamics and saved; None: not recorded.
        self.dynamics_fingerprint: str | None = None
        self.dynamics_name: str | None = None
        self.checkpoint_path: str | None = None  # the file it was loaded from

    # -- pairing --------------------------------------------------------------------------
    def record_dynamics(self, model) -> None:
        """Record ``model`` (a DynamicsModel) as the one this MDE's labels come from: its
        fingerprint and name are saved with the MDE, and :func:`focus_drake.learning.pairing.
        check_pairing` refuses the MDE with any other model."""
        from focus_drake.learning.pairing import dynamics_fingerprint, recorded_label

        self.dynamics_fingerprint = dynamics_fingerprint(model)
        self.dynamics_name = recorded_label(model)

    def label(self) -> str:
        """How messages name this MDE: its shipped name (``bay_rope_mde``), its file, or
        "(unsaved)"."""
        from focus_drake.learning.pairing import shipped_name

        if not self.checkpoint_path:
            return "(unsaved)"
        return shipped_name(self.checkpoint_path) or self.checkpoint_path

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
        reduced = check_precision("ModelDeviationEstimator.inference_precision",
                                  self.inference_precision) == "bf16"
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
                inputs = (dict(first_layer=voxels) if sparse else dict(crops=voxels))
                if reduced:
                    pred = self.net.forward_reduced(self._reduced, feats, voxel_index=index,
                                                    **inputs)
                else:
                    pred = self.net(feats, voxel_index=index, **inputs)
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
    def save(self, path: Path | str, extra: dict | None = None, dynamics=None) -> Path:
        """Weights, config, crop spec, domain, scene grid and the fingerprint of the dynamics
        model it was trained with in one file (written atomically). ``dynamics``: that model
        (recorded first, :meth:`record_dynamics`); None: the one recorded before, if any."""
        import io

        from focus_drake.data import atomic_write_bytes

        if dynamics is not None:
            self.record_dynamics(dynamics)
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
            # None: no dynamics model recorded (focus_drake.learning.pairing)
            "dynamics": (None if self.dynamics_fingerprint is None else
                         {"fingerprint": self.dynamics_fingerprint, "name": self.dynamics_name}),
        }
        buf = io.BytesIO()
        torch.save(payload, buf)
        path = Path(path)
        atomic_write_bytes(path, buf.getvalue())
        self.checkpoint_path = str(path)
        return path

    @staticmethod
    def load(path: Path | str, domain: Domain | str | None = None,
             crop_spec: CropSpec | None = None, config: MDEConfig | None = None,
             payload=None) -> "ModelDeviationEstimator":
        """Load a checkpoint written by :meth:`save` (``payload``: the file's contents if
        already read by :func:`focus_drake.learning.checkpoint.load_payload`). ``path``: a file
        or the bare name of a shipped MDE (``bay_rope_mde`` -> ``models/pretrained/bay_rope_mde.pt``,
        as :func:`~focus_drake.learning.checkpoint.load_dynamics` takes ``source_rope``).

        ``domain``, ``crop_spec``, ``config``: what the caller expects; a file that is not
        such a checkpoint, or disagrees, raises
        :class:`~focus_drake.learning.checkpoint.CheckpointError` naming the file and the field.
        """
        from focus_drake.learning.checkpoint import (KINDS, CheckpointError, check_fields,
                                                     checkpoint_domain, load_payload,
                                                     load_weights, not_a_checkpoint)
        from focus_drake.errors import MissingInputError
        from focus_drake.paths import is_model_name, resolve_model_path

        try:
            path = resolve_model_path(path)
        except FileNotFoundError as exc:  # a bare name: the line names the shipped ones
            raise MissingInputError(f"MDE checkpoint: {exc}" if is_model_name(path) else
                                    f"MDE checkpoint not found: {path}") from None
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
                                      "normalised": (bool, type(None)),
                                      "dynamics": (dict, type(None))})
        paired = payload.get("dynamics")
        if paired is not None:
            check_fields(f"{where}: field 'dynamics'", paired,
                         {"fingerprint": str, "name": (str, type(None))})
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
        if paired is not None:
            mde.dynamics_fingerprint, mde.dynamics_name = paired["fingerprint"], paired.get("name")
        mde.checkpoint_path = str(path)
        return mde


def _plain(obj):
    """Tuples to lists, recursively (checkpoints are loaded with weights_only=True)."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


def warm_compiled() -> None:
    """Compile (or load from numba's cache) the kernels of
    :mod:`focus_drake.learning.mde_kernels` by one tiny :meth:`ModelDeviationEstimator.predict_error`
    (no scene: the same argument types as with one, and no scene's tables built or memoised;
    see :func:`focus_drake.numba_compile.warm_kernels`)."""
    mde = ModelDeviationEstimator(get_domain("rope"))
    states = np.zeros((2, mde.domain.state_dim))
    states[1] = 0.01  # two distinct rows
    mde.predict_error(states, np.zeros((2, mde.domain.action_dim)), states)
