"""The environment API shared by every scene: one action in, one transition out.

An :class:`Environment` wraps a Drake diagram built from a scenario. ``step(action)`` checks
the action (refusing one that would over-stretch the rope, leave the workspace or cannot be
reached), executes it in simulation, lets the scene settle and returns a :class:`Transition`.
Concrete environments: :class:`focus_drake.rope_env.RopeEnvironment` (source and target rope
scenes) and the watering environment.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Transition:
    """One executed (or refused) action.

    Attributes:
        state: flat state before the action (domain layout).
        action: the action asked for.
        next_state: flat state after the action and the settle time (== state if refused).
        contact: True if the object touched anything but its holders during the transition.
        feasible: False if the action was refused (then nothing was simulated).
        reason: why it was refused, "" otherwise.
        info: extra per-transition data (for example the controller's tracking error).
    """

    state: np.ndarray
    action: np.ndarray
    next_state: np.ndarray
    contact: bool
    feasible: bool
    reason: str = ""
    info: dict = field(default_factory=dict)


class Environment:
    """Interface of a simulated scene (see module docstring)."""

    domain = None  # a focus_drake.domains.Domain

    def reset(self, state_seed: int | None = None) -> np.ndarray:
        """Put the scene in its initial configuration (settled); returns the state."""
        raise NotImplementedError

    def reset_random(self, rng: np.random.Generator) -> np.ndarray:
        """The start of a random data-collection trajectory (a scene may randomise its start
        pose from ``rng``); returns the state."""
        raise NotImplementedError

    def observe(self) -> np.ndarray:
        """The current flat state."""
        raise NotImplementedError

    def check_action(self, action) -> tuple[bool, str]:
        """(feasible, reason) for an action from the current state, without simulating."""
        raise NotImplementedError

    def step(self, action) -> Transition:
        raise NotImplementedError

    def sample_random_action(self, rng: np.random.Generator, previous=None):
        """(action, token): a random action and what to pass as ``previous`` next time so the
        environment can repeat it (repeat probability, as in the original data collection)."""
        raise NotImplementedError
