"""Analytic stand-ins with the learned models' interfaces, for tests and for benchmarking the
planner without a trained model.

:class:`AnalyticRopeDynamics` is a deterministic quasi-static free-space rope: the grippers go
exactly to the action and the rope hangs between them as a fixed-length curve that sags
straight down (a parabola scaled to the rope's length), its points equally spaced along it.
It is not the simulator's rope; it is exact for itself, which is what a planner test needs.

:class:`SphereRegionMDE` predicts a high error wherever the rope or a gripper ends inside a
sphere, and a low one elsewhere: a model deviation estimator with a known "untrusted" region.
"""

from __future__ import annotations

import numpy as np

from focus_drake.rope.domain import NUM_POINTS


class AnalyticRopeDynamics:
    """``predict(states (B, 81), actions (B, 6)) -> (B, 81)`` for the rope layout.

    Args:
        rope_length: m (the original's rope: 0.8).
        num_points: rope points, the first at the left gripper, the last at the right.
        segments: resolution of the curve used to measure and resample its length.
    """

    def __init__(self, rope_length: float = 0.8, num_points: int = NUM_POINTS, segments: int = 48,
                 newton_iterations: int = 8):
        if rope_length <= 0:
            raise ValueError(f"AnalyticRopeDynamics: rope_length must be > 0, got {rope_length}")
        self.rope_length = float(rope_length)
        self.num_points = int(num_points)
        self.state_dim = 3 * self.num_points + 6
        self._t = np.linspace(0.0, 1.0, segments + 1)
        self._bump = 4.0 * self._t * (1.0 - self._t)
        self._iterations = newton_iterations
        self._u = 4.0 - 8.0 * (np.arange(2 * segments) + 0.5) / (2 * segments)

    def rope_points(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """(B, 3), (B, 3) gripper positions -> (B, num_points, 3) rope points."""
        left = np.atleast_2d(np.asarray(left, dtype=float))
        right = np.atleast_2d(np.asarray(right, dtype=float))
        t = self._t[None, :, None]
        chord = left[:, None, :] + t * (right - left)[:, None, :]  # (B, M+1, 3)
        down = np.zeros(3)
        down[2] = 1.0
        bump = self._bump[None, :, None] * down

        def curve(h):
            return chord - h[:, None, None] * bump

        batch = len(left)
        d = right - left
        a = (d * d).sum(axis=1)[:, None]
        b = d[:, 2:3]
        u = self._u[None, :]

        def length_and_slope(h):
            # |c'(t)|^2 = |d|^2 - 2 h u d_z + h^2 u^2 with u = 4 - 8 t; midpoint quadrature.
            hh = h[:, None]
            speed = np.sqrt(np.maximum(a - 2.0 * b * hh * u + hh * hh * u * u, 1e-300))
            return speed.mean(axis=1), ((hh * u * u - b * u) / speed).mean(axis=1)

        slack = length_and_slope(np.zeros(batch))[0] < self.rope_length
        # The length is convex and increasing in the sag h, and a sag of L is already too
        # long, so Newton from h = L descends monotonically onto the root.
        h = np.full(batch, self.rope_length)
        for _ in range(self._iterations):
            length, slope = length_and_slope(h)
            h = np.maximum(h - (length - self.rope_length) / np.maximum(slope, 1e-12), 0.0)
        h = np.where(slack, h, 0.0)
        fine = curve(h)
        seg = np.linalg.norm(np.diff(fine, axis=1), axis=2)
        cum = np.concatenate([np.zeros((batch, 1)), np.cumsum(seg, axis=1)], axis=1)
        targets = cum[:, -1:] * np.linspace(0.0, 1.0, self.num_points)[None, :]
        # Vectorised per-row linear interpolation of the fine curve at equal arc lengths.
        k = np.clip((cum[:, None, :] <= targets[:, :, None]).sum(axis=2) - 1, 0, seg.shape[1] - 1)
        rows = np.arange(batch)[:, None]
        c0 = cum[rows, k]
        w = np.where(seg[rows, k] > 0, (targets - c0) / np.maximum(seg[rows, k], 1e-12), 0.0)
        w = np.clip(w, 0.0, 1.0)[..., None]
        return fine[rows, k] * (1.0 - w) + fine[rows, k + 1] * w

    def state_from_grippers(self, left, right) -> np.ndarray:
        """The settled state (B, S) for gripper positions (B, 3), (B, 3)."""
        left = np.atleast_2d(np.asarray(left, dtype=float))
        right = np.atleast_2d(np.asarray(right, dtype=float))
        rope = self.rope_points(left, right).reshape(len(left), -1)
        return np.concatenate([rope, left, right], axis=1)

    def predict(self, states, actions) -> np.ndarray:
        states = np.atleast_2d(np.asarray(states, dtype=float))
        actions = np.atleast_2d(np.asarray(actions, dtype=float))
        if (states.shape[1] != self.state_dim or actions.shape[1] != 6
                or len(states) != len(actions)):
            raise ValueError(
                f"AnalyticRopeDynamics.predict: need states (B, {self.state_dim}) and actions "
                f"(B, 6), got {states.shape} and {actions.shape}"
            )
        return self.state_from_grippers(actions[:, 0:3], actions[:, 3:6])


class SphereRegionMDE:
    """``predict_error(states, actions, next_states) -> (B,)``: ``inside_error`` when any rope
    point or gripper of ``next_states`` lies within ``radius`` (m) of ``center``, else
    ``outside_error``."""

    def __init__(self, center, radius: float, inside_error: float = 1.0,
                 outside_error: float = 0.0):
        self.center = np.asarray(center, dtype=float).reshape(3)
        self.radius = float(radius)
        self.inside_error = float(inside_error)
        self.outside_error = float(outside_error)

    def inside(self, next_states) -> np.ndarray:
        pts = np.atleast_2d(np.asarray(next_states, dtype=float)).reshape(len(next_states), -1, 3)
        return (np.linalg.norm(pts - self.center, axis=2) < self.radius).any(axis=1)

    def predict_error(self, states, actions, next_states) -> np.ndarray:
        return np.where(self.inside(next_states), self.inside_error, self.outside_error)


def rope_start_state(dynamics: AnalyticRopeDynamics, left=(-0.25, 0.0, 1.0),
                     right=(0.25, 0.0, 1.0)) -> np.ndarray:
    """A settled start state (S,) with the grippers at ``left`` and ``right``."""
    return dynamics.state_from_grippers(np.asarray(left)[None], np.asarray(right)[None])[0]


__all__ = ["AnalyticRopeDynamics", "SphereRegionMDE", "rope_start_state"]
