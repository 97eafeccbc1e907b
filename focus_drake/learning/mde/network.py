"""The MDE's torch network: the patch-convolution encoder of the voxel crop, the state MLP and
the head (:class:`MDENetwork`)."""

import math

import torch
from torch import nn

from focus_drake.learning.mde.config import MDEConfig
from focus_drake.learning.precision import ReducedCopies
from focus_drake.voxels.crops import CropSpec
from focus_drake.voxels.patches import PatchLayout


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
        first = self.levels[0](x.reshape(b, -1, self.factors[0] ** 3 * x.shape[-1]))
        return self.forward_from_first(first)

    def forward_from_first(self, first: torch.Tensor) -> torch.Tensor:
        """The rest of the encoder from the first level's pre-activation (B, cells, c1)."""
        b = first.shape[0]
        x = torch.relu(first)
        for f, layer in zip(self.factors[1:], self.levels[1:]):
            x = torch.relu(layer(x.reshape(b, -1, f ** 3 * x.shape[-1])))
        return torch.relu(self.out(x.reshape(b, -1)))


class MDENetwork(nn.Module):
    """The torch module: (features (B, F), crops (B, n^3, 4) or None) -> d_hat (B,).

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

    def forward(self, features: torch.Tensor, crops: torch.Tensor | None = None,
                first_layer: torch.Tensor | None = None,
                voxel_index: torch.Tensor | None = None) -> torch.Tensor:
        """``crops``: (B, n^3, 4) in the PatchLayout of the config (see :func:`patch_crops`),
        or ``first_layer``: the first patch level's pre-activation (see SparseFirstLayer).

        ``voxel_index`` (B,) (inference): the crops / first layer hold U <= B distinct rows and
        row b of the batch uses row ``voxel_index[b]`` of them (the voxel branch sees only the
        edge's start state, which the K candidates of one extension share)."""
        h = self._layers(features, crops, first_layer, voxel_index,
                         (self.state_mlp, self.cnn, self.head))
        return self._output(h)

    def _layers(self, features, crops, first_layer, voxel_index, layers) -> torch.Tensor:
        """The head's output (B,) from ``layers`` = (state MLP, CNN, head): this network's
        own or their bf16 copies (the normalisation and the output stay float32)."""
        state_mlp, cnn, head = layers
        dtype = next(head.parameters()).dtype
        h = state_mlp(((features - self.feature_mean) / self.feature_std).to(dtype))
        if cnn is not None:
            if first_layer is not None:
                v = cnn.forward_from_first(first_layer.to(dtype))
            elif crops is not None:
                v = cnn(crops.to(dtype))
            else:
                raise ValueError("MDENetwork: this network uses voxels but no crops were given")
            h = torch.cat([h, v if voxel_index is None else v[voxel_index]], dim=-1)
        return head(h).squeeze(-1).to(self.label_scale.dtype)

    def forward_reduced(self, reduced: ReducedCopies, features, crops=None, first_layer=None,
                        voxel_index=None) -> torch.Tensor:
        """:meth:`forward` with the layers in bf16 (inference only; ``reduced`` keeps the
        copies)."""
        layers = reduced.get(self.state_mlp, self.cnn, self.head)
        return self._output(self._layers(features, crops, first_layer, voxel_index, layers))

    def _output(self, out: torch.Tensor) -> torch.Tensor:
        if self.config.output == "linear":
            return (out + math.log(2.0)) * self.label_scale
        return nn.functional.softplus(out) * self.label_scale
