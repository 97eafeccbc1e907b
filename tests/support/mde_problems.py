"""Synthetic MDE problems for the tests (tests/core/test_mde.py, tests/rope/test_mde_system.py):
straight ropes near a box obstacle whose model error only the voxel crop can tell."""

from __future__ import annotations

import numpy as np

from focus_drake.domains.base import get_domain
from focus_drake.learning.mde.dataset import MDEDataset, relabel
from focus_drake.voxels.primitives import Primitive, translation
from focus_drake.voxels.grid import voxelize

ROPE = get_domain("rope")
BOX_CENTRE = np.array([0.0, 0.0, 0.3])
BOX_HALF = np.array([0.15, 0.15, 0.15])


def random_ropes(rng, n, spread=0.5):
    """Straight-ish ropes of 0.6 m with random centres and directions, grippers at the ends."""
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    centres = BOX_CENTRE + rng.uniform(-spread, spread, (n, 3))
    t = np.linspace(-0.3, 0.3, 25)
    pts = centres[:, None] + t[None, :, None] * dirs[:, None] + rng.normal(0, 0.005, (n, 25, 3))
    return np.concatenate([pts.reshape(n, 75), pts[:, 0], pts[:, -1]], axis=1)


def random_actions(rng, states):
    return states[:, 75:81] + rng.uniform(-0.1, 0.1, (len(states), 6))


def free_space_dynamics(states, actions):
    """Grippers reach their targets and the rope translates with their mean motion."""
    delta = actions - states[:, 75:81]
    shift = (delta[:, :3] + delta[:, 3:]) / 2
    out = states.copy()
    out[:, :75] += np.tile(shift, 25)
    out[:, 75:81] = actions
    return out


def obstacle_problem(rng, n):
    """Model error that grows near a box obstacle: only the voxel crop can tell."""
    states = random_ropes(rng, n)
    actions = random_actions(rng, states)
    pts = states[:, :75].reshape(n, 25, 3)
    gap = np.linalg.norm(np.maximum(np.abs(pts - BOX_CENTRE) - BOX_HALF, 0.0), axis=2).min(1)
    size = 0.12 * np.exp(-gap / 0.08)
    noise = rng.normal(size=(n, 75))
    noise /= np.linalg.norm(noise, axis=1, keepdims=True)
    observed = free_space_dynamics(states, actions)
    observed[:, :75] += noise * size[:, None]
    ds = MDEDataset(states, actions, observed, np.zeros_like(states), np.zeros(n), ROPE)
    return relabel(ds, free_space_dynamics)


def box_scene():
    """The occupancy grid of the box obstacle."""
    box = Primitive.box(2 * BOX_HALF, translation(BOX_CENTRE))
    return voxelize([box], [-1, -1, -0.5], [1, 1, 1.1], 0.025, cache_dir=False)
