"""A Drake LeafSystem around the learned dynamics model.

.. pydrake_system::

    name: LearnedDynamicsSystem
    input_ports:
    - rope_state
    - gripper_positions
    - action
    output_ports:
    - predicted_rope_state
    - predicted_gripper_positions

Ports (all vector-valued, metres, world frame):

=============================== ==== ==========================================================
``rope_state``                   3N  the N rope points (x, y, z), left end to right end
``gripper_positions``             6  left gripper (x, y, z), right gripper (x, y, z)
``action``                        6  target positions of the left and right gripper
``predicted_rope_state``         3N  the model's rope state after the action
``predicted_gripper_positions``   6  the model's gripper positions after the action
=============================== ==== ==========================================================

N is the rope's ``rope.num_points`` (the model's domain layout; 25 in the shipped scenarios and
models, so 75 entries).

Both outputs come from one forward pass: a cache entry that depends on the three input ports
holds the predicted full state, so evaluating both outputs (or one output many times) in the
same context runs the model once. :meth:`LearnedDynamicsSystem.predict_batch` is the batched
numpy call for planners (no context needed). The port sizes follow the model's domain layout:
the rope entries first, then the gripper entries (see ``focus_drake.rope.domain``).
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from focus_drake.learning.dynamics import DynamicsModel


class LearnedDynamicsSystem(LeafSystem):
    """Predicts the next rope state and gripper positions with a :class:`DynamicsModel`."""

    def __init__(self, model: DynamicsModel):
        super().__init__()
        self._model = model
        domain = model.domain
        gripper_idx = list(domain.action_reference_indices)
        self._rope_dim = domain.state_dim - len(gripper_idx)
        self._gripper_dim = len(gripper_idx)
        if gripper_idx != list(range(self._rope_dim, domain.state_dim)):
            raise ValueError(
                f"LearnedDynamicsSystem needs a state laid out as [rope, grippers]; domain "
                f"'{domain.name}' references the action to entries {gripper_idx}"
            )
        self.forward_count = 0  # number of model forward passes (for tests and profiling)
        rope = self.DeclareVectorInputPort("rope_state", self._rope_dim)
        grippers = self.DeclareVectorInputPort("gripper_positions", self._gripper_dim)
        action = self.DeclareVectorInputPort("action", domain.action_dim)
        self._prediction = self.DeclareCacheEntry(
            "predicted full state (one model forward pass)",
            ValueProducer(
                allocate=lambda: AbstractValue.Make(np.zeros(domain.state_dim)),
                calc=self._calc_prediction,
            ),
            {rope.ticket(), grippers.ticket(), action.ticket()},
        )
        self.DeclareVectorOutputPort(
            "predicted_rope_state", self._rope_dim, self._calc_rope,
            {self._prediction.ticket()},
        )
        self.DeclareVectorOutputPort(
            "predicted_gripper_positions", self._gripper_dim, self._calc_grippers,
            {self._prediction.ticket()},
        )

    @property
    def model(self) -> DynamicsModel:
        return self._model

    def _calc_prediction(self, context, value: AbstractValue) -> None:
        state = np.concatenate([
            self.get_input_port(0).Eval(context),
            self.get_input_port(1).Eval(context),
        ])
        action = self.get_input_port(2).Eval(context)
        self.forward_count += 1
        value.set_value(self._model.predict(state, action))

    def _calc_rope(self, context, output: BasicVector) -> None:
        output.SetFromVector(self._prediction.Eval(context)[: self._rope_dim])

    def _calc_grippers(self, context, output: BasicVector) -> None:
        output.SetFromVector(self._prediction.Eval(context)[self._rope_dim:])

    def predict_batch(self, states, actions) -> np.ndarray:
        """Batched prediction for planners: (B, 81), (B, 6) -> (B, 81), numpy float64."""
        return self._model.predict(states, actions)
