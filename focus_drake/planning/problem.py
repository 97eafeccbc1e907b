"""What the planner needs from a scene besides the models: the planning problem (pure numpy).

An environment builds one per scene (``Environment.planning_problem(max_steps)``); the online
loop, ``focus-drake plan`` and the planner systems pass it to :func:`focus_drake.planning.rrt.plan`.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class PlanningProblem:
    """What the planner needs besides the models (built once per environment).

    Attributes:
        feasible: ``feasible(states, actions, next_states) -> (B,) bool``, batched.
        sample_actions: ``sample_actions(state, num_candidates, rng) -> (actions, steps)``: random
            candidate actions from ``state`` and how many model steps each is applied for.
        projection: ``projection(states) -> (B, k)``: the space nearest neighbours are found in
            (None: the planner's default).
        sample_target: ``sample_target(rng) -> (k,)``: a random point in the projected space
            (None: the planner's default).
        action_norm: ``action_norm(deltas) -> (B,)``: the size of an action change, for
            smoothing (None: the Euclidean norm).
    """

    feasible: object
    sample_actions: object
    projection: object = None
    sample_target: object = None
    action_norm: object = None
