"""Free-space symmetries of the rope domain, as data augmentation (pure torch, no Drake).

In free space (the source scene) the rope's dynamics do not change when the whole scene is

* rotated about the vertical axis (gravity is vertical),
* translated (no obstacles; the models are translation-invariant by construction), or
* mirrored in a vertical plane with the grippers swapped and the rope's point order reversed
  (the rope is uniform, the grippers identical).

:func:`augment_batch` applies a random yaw rotation (``yaw=True``) and/or, with probability 1/2,
the mirror (``mirror=True``) to a training batch: the segment's start states, its actions and its
observed next states, the same transform for all of one sample. Random numbers come from the
trainer's seeded generator, so training stays bit-for-bit reproducible.

The gripper frame of :class:`~focus_drake.learning.dynamics.DynamicsConfig` builds the rotation
and the translation into the model exactly; the mirror is left to augmentation there.
"""

from __future__ import annotations

import math

import torch


def _check(domain) -> int:
    if not domain.point_chain:
        raise ValueError(f"symmetry augmentation is defined for the rope domain, not '{domain.name}'")
    return domain.reference_slice[1] // 3  # number of rope points


def rotate_yaw(x: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotate every (x, y, z) triple of ``x`` (B, ..., 3k) about the vertical axis by ``angle`` (B,)."""
    shape = x.shape
    t = x.reshape(shape[0], -1, 3)
    c = torch.cos(angle)[:, None].to(x.dtype)
    s = torch.sin(angle)[:, None].to(x.dtype)
    xr = c * t[..., 0] - s * t[..., 1]
    yr = s * t[..., 0] + c * t[..., 1]
    return torch.stack([xr, yr, t[..., 2]], dim=-1).reshape(shape)


def mirror_state(x: torch.Tensor, points: int) -> torch.Tensor:
    """Mirror rope states (..., 3P + 6) in the plane x = 0: x -> -x, rope order reversed, left and
    right gripper swapped."""
    rope = x[..., :3 * points].reshape(*x.shape[:-1], points, 3).flip(-2)
    left, right = x[..., 3 * points:3 * points + 3], x[..., 3 * points + 3:3 * points + 6]
    out = torch.cat([rope.reshape(*x.shape[:-1], 3 * points), right, left], dim=-1)
    return out * _x_sign(out.shape[-1], out.dtype)


def mirror_action(a: torch.Tensor) -> torch.Tensor:
    """Mirror gripper targets (..., 6): x -> -x, left and right swapped."""
    out = torch.cat([a[..., 3:6], a[..., 0:3]], dim=-1)
    return out * _x_sign(6, out.dtype)


def _x_sign(n: int, dtype) -> torch.Tensor:
    sign = torch.ones(n, dtype=dtype)
    sign[0::3] = -1.0
    return sign


def augment_batch(domain, states0, actions, targets, generator: torch.Generator,
                  yaw: bool = False, mirror: bool = False):
    """Randomly transformed copies of a batch: ``states0`` (B, S), ``actions`` (B, T, A),
    ``targets`` (B, T, S). Returns the three tensors (new objects)."""
    if not (yaw or mirror):
        return states0, actions, targets
    points = _check(domain)
    b = states0.shape[0]
    if mirror:
        flip = torch.rand(b, generator=generator) < 0.5
        if flip.any():
            f0, fa, ft = flip, flip[:, None, None], flip[:, None, None]
            states0 = torch.where(f0[:, None], mirror_state(states0, points), states0)
            actions = torch.where(fa, mirror_action(actions), actions)
            targets = torch.where(ft, mirror_state(targets, points), targets)
    if yaw:
        angle = torch.rand(b, generator=generator, dtype=torch.float64) * (2 * math.pi)
        states0 = rotate_yaw(states0, angle)
        actions = rotate_yaw(actions, angle)
        targets = rotate_yaw(targets, angle)
    return states0, actions, targets
