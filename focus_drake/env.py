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

    domain = None  # a focus_drake.domains.base.Domain (set by the subclass, usually per scenario)
    scenario = None  # the loaded scenario the environment was built from
    # True if step() lets the scene come to rest after the motion and reports
    # ``settle_seconds`` / ``settle_capped`` in Transition.info (the rope's quasi-static settle).
    settles: bool = False

    @classmethod
    def domain_for(cls, scenario):
        """The Domain (state layout, distances, goal test) of a loaded scenario, without
        building the scene: what ``Env(scenario).domain`` will be (the command line checks
        checkpoints against it before any server or simulation starts)."""
        from focus_drake.domains.base import get_domain

        return get_domain(scenario.domain)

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
        environment can repeat it (repeat probability, as in the original data collection).
        Implement it with :func:`random_action`, the contract every scene shares."""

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


def random_action(rng: np.random.Generator, previous, repeat_probability: float, draw,
                  to_action=None, can_repeat=None) -> tuple[np.ndarray, np.ndarray]:
    """The random-action rule of the data collection, shared by every scene: (action, token).

    The *token* is what a scene repeats: the rope's gripper displacement, the water's absolute
    target. With ``previous`` (the token returned last time) one ``rng.random()`` decides: below
    ``repeat_probability`` the previous token is repeated, if ``can_repeat(token)`` (default:
    always; the water repeats only a target still in its workspace). Otherwise ``draw(rng)``
    gives a new token. The action is ``to_action(token)`` (default: the token itself).

    The random stream is consumed in this order, one ``random()`` (only when ``previous`` is
    given) then whatever ``draw`` takes, so that a seed gives the same dataset as the scenes'
    earlier, separate implementations of the same rule (the before/after datasets are identical).
    """
    if previous is not None and rng.random() < repeat_probability:
        token = np.array(previous, dtype=float)
        if can_repeat is None or can_repeat(token):
            return (token.copy() if to_action is None else to_action(token)), token
    token = np.asarray(draw(rng), dtype=float)
    return (token.copy() if to_action is None else to_action(token)), token


def uniform_in_box(rng: np.random.Generator, lower, upper) -> np.ndarray:
    """A point uniform in the box [lower, upper] (per coordinate, drawn in coordinate order:
    the same numbers as one ``rng.uniform(lo, hi)`` per coordinate)."""
    return rng.uniform(np.asarray(lower, dtype=float), np.asarray(upper, dtype=float))
