"""The environment API shared by every scene: one action in, one transition out.

An :class:`Environment` wraps a Drake diagram built from a scenario. ``step(action)`` checks
the action (refusing one that would over-stretch the rope, leave the workspace or cannot be
reached), executes it in simulation, lets the scene settle and returns a :class:`Transition`.
Concrete environments: :class:`focus_drake.rope.env.RopeEnvironment` (source and target rope
scenes) and the watering environment.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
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


class Environment(ABC):
    """Interface of a simulated scene (see module docstring): everything the data collection,
    the online loop, evaluation and ``focus-drake plan`` call. A subclass implements every
    abstract method; the others have defaults that say "this scene has none"."""

    domain = None  # a focus_drake.domains.Domain (set by the subclass, usually per scenario)
    scenario = None  # the loaded scenario the environment was built from
    # True if step() lets the scene come to rest after the motion and reports
    # ``settle_seconds`` / ``settle_capped`` in Transition.info (the rope's quasi-static settle).
    settles: bool = False

    @abstractmethod
    def reset(self, *args, **kwargs) -> np.ndarray:
        """Put the scene in its initial configuration (settled); returns the state."""

    @abstractmethod
    def reset_random(self, rng: np.random.Generator) -> np.ndarray:
        """The start of a random data-collection trajectory (a scene may randomise its start
        pose from ``rng``); returns the state."""

    @abstractmethod
    def observe(self) -> np.ndarray:
        """The current flat state."""

    @abstractmethod
    def check_action(self, action) -> tuple[bool, str]:
        """(feasible, reason) for an action from the current state, without simulating."""

    @abstractmethod
    def step(self, action) -> Transition:
        """Execute ``action`` (or refuse it, simulating nothing) and return the transition."""

    @abstractmethod
    def sample_random_action(self, rng: np.random.Generator, previous=None):
        """(action, token): a random action and what to pass as ``previous`` next time so the
        environment can repeat it (repeat probability, as in the original data collection)."""

    # -- tasks and planning (the online loop, evaluation, focus-drake plan) -----------------
    @abstractmethod
    def tasks(self) -> list:
        """The scenario's tasks (start/goal pairs), in the order of the scenario file."""

    @abstractmethod
    def reset_to_task(self, task) -> np.ndarray:
        """Put the scene at a task's start (settled); returns the state."""

    @abstractmethod
    def planning_problem(self, max_steps: int = 1):
        """The :class:`focus_drake.planning.problem.PlanningProblem` of this scene: feasibility,
        action sampler and projections for the planner (``max_steps``: a sampled action is
        applied for U{1..max_steps} model steps)."""

    def scene_voxels(self):
        """Occupancy grid of the static scene for the MDE's crops, or None (no obstacles)."""
        return None
