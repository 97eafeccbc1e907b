"""Per-feature affine normalisation, fitted once on source data and saved with the model.

The dynamics model sees ``(x - mean) / std`` and predicts normalised deltas; both statistics
are torch buffers of the model, so they move with ``state_dict()`` into every checkpoint and a
fine-tuned model keeps the normalisation of the source model it came from (re-fitting on target
data would silently change what the pre-trained weights mean).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


class Normalizer(nn.Module):
    """``normalize(x) = (x - mean) / std`` and its inverse, over the last dimension.

    ``std`` is floored at ``min_std`` so that constant features (a coordinate that never moves
    in the source data) do not blow up: they are centred and left unscaled.
    """

    def __init__(self, size: int, min_std: float = 1e-6):
        super().__init__()
        self.size = int(size)
        self.min_std = float(min_std)
        self.register_buffer("mean", torch.zeros(self.size))
        self.register_buffer("std", torch.ones(self.size))

    @torch.no_grad()
    def fit(self, data) -> "Normalizer":
        """Set mean and std from samples ``data`` of shape (N, size) (numpy or torch)."""
        x = np.asarray(data, dtype=np.float64).reshape(-1, self.size)
        if x.shape[0] == 0:
            raise ValueError("cannot fit a normaliser on zero samples")
        mean = x.mean(axis=0)
        std = x.std(axis=0)
        std = np.where(std < self.min_std, 1.0, std)
        self.mean.copy_(torch.as_tensor(mean, dtype=self.mean.dtype))
        self.std.copy_(torch.as_tensor(std, dtype=self.std.dtype))
        return self

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.std + self.mean

    def extra_repr(self) -> str:
        return f"size={self.size}"
