"""A toy "rope" made for tests only (not the simulated rope; nothing made from it is a result):
25 points that follow the two grippers linearly. Source: the rope follows fully. Target: it
follows a little less (similar dynamics, D_ST), and a random subset of transitions is
"distracting" (the rope is stuck, flagged contact=True). Shared by tests/core and tests/runs.
"""

from __future__ import annotations

import json

import numpy as np

from focus_drake.data import Transitions, save_trajectory, trajectories_to_transitions
from focus_drake.rope.domain import NUM_POINTS


def toy_trajectories(seed, n_traj=30, steps=20, follow=1.0, distract_prob=0.0):
    """List of trajectory dicts (states, actions, contact) of the toy linear rope."""
    rng = np.random.default_rng(seed)
    alpha = np.linspace(0.0, 1.0, NUM_POINTS)[:, None]
    out = []
    for _ in range(n_traj):
        left = rng.uniform([-0.2, -0.2, 0.4], [0.2, 0.2, 0.6])
        right = left + np.array([0.6, 0.0, 0.0]) + rng.normal(0, 0.02, 3)
        rope = (1 - alpha) * left + alpha * right
        rope[:, 2] -= 0.1 * np.sin(np.pi * alpha[:, 0])  # a little sag
        states, actions, contact = [], [], []
        for _ in range(steps):
            states.append(np.concatenate([rope.ravel(), left, right]))
            d = rng.normal(size=(2, 3))
            d *= (rng.uniform(0, 0.06, size=(2, 1)) / np.linalg.norm(d, axis=1, keepdims=True))
            stuck = rng.random() < distract_prob
            if not stuck:
                rope = rope + follow * ((1 - alpha) * d[0] + alpha * d[1])
            left, right = left + d[0], right + d[1]
            actions.append(np.concatenate([left, right]))
            contact.append(stuck)
        states.append(np.concatenate([rope.ravel(), left, right]))
        out.append({"states": np.array(states), "actions": np.array(actions), "contact": np.array(contact)})
    return out


def toy_transitions(seed, **kw) -> Transitions:
    return trajectories_to_transitions(toy_trajectories(seed, **kw))


def write_toy_dataset(folder, seed, n_traj, **kw):
    for k, tr in enumerate(toy_trajectories(seed, n_traj=n_traj, **kw)):
        save_trajectory(folder, k, tr["states"], tr["actions"], tr["contact"])
    (folder / "manifest.json").write_text(json.dumps({"domain": "rope", "scenario": "toy"}))


def write_toy(folder, seed, n_traj, steps=10, **kw):
    for i, tr in enumerate(toy_trajectories(seed, n_traj=n_traj, steps=steps, **kw)):
        save_trajectory(folder, i, tr["states"], tr["actions"], tr["contact"])
    (folder / "manifest.json").write_text(json.dumps({"domain": "rope"}))
    return folder
