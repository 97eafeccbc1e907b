"""Drake adapter of the model deviation estimator (:mod:`focus_drake.learning.mde`)."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from focus_drake.learning.mde.estimator import ModelDeviationEstimator
from focus_drake.systems.learned_dynamics import state_part_ports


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
        - previous_error (an open-loop MDE only)
        output_ports:
        - predicted_error

    Input ports (all vector-valued, metres, world frame):
        rope_state (3N): the current rope points x0, y0, z0, ..., x(N-1), y(N-1), z(N-1).
        gripper_positions (6): current left then right gripper positions.
        action (6): target positions of the left then right gripper.
        predicted_rope_state (3N): the dynamics model's predicted next rope points.
        predicted_gripper_positions (6): the predicted next gripper positions.

    The state ports are the parts of the domain's state
    (:meth:`~focus_drake.domains.base.Domain.state_parts`), as for
    :class:`~focus_drake.systems.learned_dynamics.LearnedDynamicsSystem`: any other domain (for
    example water) has the ports ``state`` (S), ``action`` (A) and ``predicted_state`` (S)
    instead, in the domain's units.

    An MDE trained on open-loop labels (``mde.uses_previous_error``) has one more input port,
    ``previous_error`` (1): the error of the edge's start state (the parent node's predicted
    error in a tree; unconnected: 0, an observed start state).

    Output port:
        predicted_error (1): the MDE's predicted model error d_hat in the domain's error unit
            (rope: metres, the L2 norm over the 3N rope coordinates; water: the weighted L1
            distance of :mod:`focus_drake.water.domain`, unitless).

    The MDE runs once per change of the inputs (a cache entry that depends on all inputs);
    :meth:`predict_batch` is the batched call for planners.
    """

    def __init__(self, mde: ModelDeviationEstimator, dynamics=None, *,
                 allow_mde_mismatch: bool = False):
        """Declare the ports of ``mde.domain`` (see the class docstring).

        ``dynamics``: the dynamics model whose predictions feed the ``predicted_*`` ports (the
        model of a :class:`~focus_drake.systems.learned_dynamics.LearnedDynamicsSystem`); given,
        an MDE trained for another model is refused in one line naming both, unless
        ``allow_mde_mismatch`` (:func:`focus_drake.learning.pairing.check_pairing`)."""
        from focus_drake.learning.pairing import check_pairing

        if dynamics is not None:
            check_pairing(mde, dynamics, allow_mismatch=allow_mde_mismatch)
        super().__init__()
        self._mde = mde
        dom = mde.domain
        self._state_ports = state_part_ports(self, dom)
        self._action_port = self.DeclareVectorInputPort("action", dom.action_dim)
        self._predicted_ports = state_part_ports(self, dom, prefix="predicted_")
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
        """Batched d_hat (B,) for full states (B, S), actions (B, A) and the dynamics model's
        predictions (B, S) of the MDE's domain (rope: S = 3N + 6, A = 6; water: S = 9, A = 3),
        and (an MDE with the previous-error input) the start states' errors (B,) (None: 0)."""
        if not self._mde.uses_previous_error:
            return self._mde.predict_error(states, actions, predicted_next)
        return self._mde.predict_error(states, actions, predicted_next,
                                       previous_errors=previous_errors)
