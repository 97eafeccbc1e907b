"""The MDE's settings (:class:`MDEConfig`: inputs, network, crop, training, output layer) and
what they resolve to for a domain (the patch levels of a crop size, the voxel crop spec)."""

from dataclasses import dataclass, replace

from focus_drake.domains.base import Domain
from focus_drake.voxels.crops import CropSpec
from focus_drake.voxels.patches import PatchLayout
from focus_drake.yaml_config import KeepsTuples

# The output layer's forms (MDEConfig.output).
MDE_OUTPUTS = ("softplus", "linear")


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
    """``config`` with ``use_voxels=None`` replaced by the domain's default: voxels for a domain
    that has a crop spec (:meth:`~focus_drake.domains.base.Domain.crop_spec`; the rope)."""
    if config.use_voxels is None:
        return replace(config, use_voxels=domain.crop_spec() is not None)
    return config


def voxel_crop_spec(domain: Domain, config: MDEConfig, crop_spec: CropSpec | None) -> CropSpec | None:
    """The crop spec of an estimator of ``config`` (resolved, :func:`resolve_config`) for
    ``domain``: None without voxels, else ``crop_spec`` or the domain's (``domain.crop_spec()``;
    a domain without one: the layout of its state size, CropSpec.for_state_dim). ValueError if it does not fit the domain's states or the
    patch levels. :class:`ModelDeviationEstimator` calls it, and so does its loader first, to
    name the field of a bad file."""
    if not config.use_voxels:
        return None
    dim = domain.state_dim
    if crop_spec is None and (dim < 15 or (dim - 6) % 3):
        raise ValueError(f"the voxel crops need states of rope points then two grippers "
                         f"(3 N + 6 entries, N >= 3); domain '{domain.name}' has "
                         f"{dim}; set MDEConfig.use_voxels=False for a domain without voxels")
    crop_spec = crop_spec or domain.crop_spec() or CropSpec.for_state_dim(dim)
    needed = max(3 * crop_spec.num_points, crop_spec.left_gripper + 3, crop_spec.right_gripper + 3)
    if needed > dim:
        raise ValueError(f"CropSpec needs state entries up to {needed}, domain "
                         f"'{domain.name}' has {dim}; set "
                         "MDEConfig.use_voxels=False for a domain without voxels")
    PatchLayout(crop_spec.size, config.patch_factors)  # the patch levels must divide the crop
    return crop_spec
