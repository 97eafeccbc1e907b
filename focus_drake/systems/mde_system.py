"""Drake adapter of the model deviation estimator (:mod:`focus_drake.learning.mde`)."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from focus_drake.learning.mde import ModelDeviationEstimator


class ModelDeviationEstimatorSystem(LeafSystem):
    """Predicted error of the dynamics model for one transition, from a trained MDE.

    For the rope domain (state = 3N rope coordinates + 6 gripper coordinates, N = rope.num_points,
    25 shipped):

    .. pydrake_system::

        name: ModelDeviationEstimatorSystem
        input_ports:
        - rope_state
        - gripper_positions
        - action
        - predicted_rope_state
        - predicted_gripper_positions
        output_ports:
        - predicted_error

    Input ports (all vector-valued, metres, world frame):
        rope_state (3N): the current rope points x0, y0, z0, ..., x(N-1), y(N-1), z(N-1).
        gripper_positions (6): current left then right gripper positions.
        action (6): target positions of the left then right gripper.
        predicted_rope_state (3N): the dynamics model's predicted next rope points.
        predicted_gripper_positions (6): the predicted next gripper positions.

    An MDE trained on open-loop labels (``mde.uses_previous_error``) has one more input port,
    ``previous_error`` (1): the error of the edge's start state (the parent node's predicted
    error in a tree; unconnected: 0, an observed start state).

    For any other domain (for example water) the ports are ``state`` (S), ``action`` (A) and
    ``predicted_state`` (S) instead, in the domain's units.

    Output port:
        predicted_error (1): the MDE's predicted model error d_hat (metres for the rope: the
            L2 norm over the 3N rope coordinates).

    The MDE runs once per change of the inputs (a cache entry that depends on all inputs);
    :meth:`predict_batch` is the batched call for planners.
    """

    def __init__(self, mde: ModelDeviationEstimator):
        super().__init__()
        self._mde = mde
        dom = mde.domain
        self._rope_layout = dom.name == "rope"
        if self._rope_layout:
            rope = dom.state_dim - 6
            self._state_ports = [self.DeclareVectorInputPort("rope_state", rope),
                                 self.DeclareVectorInputPort("gripper_positions", 6)]
            self._action_port = self.DeclareVectorInputPort("action", dom.action_dim)
            self._predicted_ports = [
                self.DeclareVectorInputPort("predicted_rope_state", rope),
                self.DeclareVectorInputPort("predicted_gripper_positions", 6)]
        else:
            self._state_ports = [self.DeclareVectorInputPort("state", dom.state_dim)]
            self._action_port = self.DeclareVectorInputPort("action", dom.action_dim)
            self._predicted_ports = [self.DeclareVectorInputPort("predicted_state",
                                                                 dom.state_dim)]
        # An MDE trained on open-loop labels reads the error of the edge's start state.
        self._previous_port = (self.DeclareVectorInputPort("previous_error", 1)
                               if mde.uses_previous_error else None)
        self._cache = self.DeclareCacheEntry(
            "mde_predicted_error",
            ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros(1)),
                          calc=self._calc_error),
            {self.all_input_ports_ticket()},
        )
        self.DeclareVectorOutputPort("predicted_error", BasicVector(1), self._output_error,
                                     {self._cache.ticket()})

    @property
    def mde(self) -> ModelDeviationEstimator:
        return self._mde

    def _read(self, ports, context) -> np.ndarray:
        return np.concatenate([p.Eval(context) for p in ports])

    def _calc_error(self, context, value) -> None:
        state = self._read(self._state_ports, context)[None]
        action = self._action_port.Eval(context)[None]
        predicted = self._read(self._predicted_ports, context)[None]
        if self._previous_port is None:
            value.set_value(self._mde.predict_error(state, action, predicted).astype(float))
            return
        previous = (self._previous_port.Eval(context) if self._previous_port.HasValue(context)
                    else np.zeros(1))
        value.set_value(self._mde.predict_error(state, action, predicted,
                                                previous_errors=previous).astype(float))

    def _output_error(self, context, output) -> None:
        output.SetFromVector(self._cache.Eval(context))

    @property
    def uses_previous_error(self) -> bool:
        return self._mde.uses_previous_error

    def predict_batch(self, states, actions, predicted_next, previous_errors=None) -> np.ndarray:
        """Batched d_hat (B,) for full states (B, S), actions (B, A), predictions (B, S) and
        (an MDE with the previous-error input) the start states' errors (B,) (None: 0)."""
        if not self._mde.uses_previous_error:
            return self._mde.predict_error(states, actions, predicted_next)
        return self._mde.predict_error(states, actions, predicted_next,
                                       previous_errors=previous_errors)
