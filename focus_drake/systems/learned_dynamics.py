"""A Drake LeafSystem around the learned dynamics model, for any domain (see the class)."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, InputPort, LeafSystem, ValueProducer

from focus_drake.domains.base import Domain
from focus_drake.learning.dynamics import DynamicsModel


def state_part_ports(system: LeafSystem, domain: Domain, prefix: str = "") -> list[InputPort]:
    """Declare one vector input port per part of ``domain``'s state
    (:meth:`~focus_drake.domains.base.Domain.state_parts`), named ``prefix + part``, in order;
    ValueError naming the domain if the parts do not cover the state in order."""
    parts = domain.state_parts()
    stops = [0] + [stop for _name, _start, stop in parts]
    if [start for _name, start, _stop in parts] != stops[:-1] or stops[-1] != domain.state_dim:
        raise ValueError(f"{type(system).__name__}: domain '{domain.name}' state_parts {parts} "
                         f"do not cover its {domain.state_dim} state entries in order")
    return [system.DeclareVectorInputPort(prefix + name, stop - start)
            for name, start, stop in parts]


class LearnedDynamicsSystem(LeafSystem):
    """Predicts the next state with a :class:`~focus_drake.learning.dynamics.DynamicsModel`,
    for the model's domain: the ports are the parts of the domain's state
    (:meth:`~focus_drake.domains.base.Domain.state_parts`), named as the station's outputs.

    Rope domain (state = 3N rope coordinates + 6 gripper coordinates, N = ``rope.num_points``,
    25 in the shipped scenarios and models):

    .. pydrake_system::

        name: LearnedDynamicsSystem
        input_ports:
        - rope_state
        - gripper_positions
        - action
        output_ports:
        - predicted_rope_state
        - predicted_gripper_positions

    =============================== ==== =======================================================
    port (rope)                     size meaning (metres, world frame)
    =============================== ==== =======================================================
    ``rope_state``                   3N  the N rope points (x, y, z), left end to right end
    ``gripper_positions``             6  left gripper (x, y, z), right gripper (x, y, z)
    ``action``                        6  target positions of the left and right gripper
    ``predicted_rope_state``         3N  the model's rope state after the action
    ``predicted_gripper_positions``   6  the model's gripper positions after the action
    =============================== ==== =======================================================

    Any other domain (water: state 9, action 3) has one state part:

    =============================== ==== =======================================================
    port (water)                    size meaning (the domain's units, see focus_drake.water.domain)
    =============================== ==== =======================================================
    ``state``                         S  container x, y, z, angle; target x, y, z; control and
                                         target volume fractions
    ``action``                        A  target x, y, angle of the controlled container
    ``predicted_state``               S  the model's state after the action
    =============================== ==== =======================================================

    All outputs come from one forward pass: a cache entry that depends on every input port
    holds the predicted full state, so evaluating every output (or one output many times) in
    the same context runs the model once (``forward_count`` counts the passes).
    :meth:`predict_batch` is the batched numpy call for planners (no context needed).

    Args:
        model: the dynamics model; its ``domain`` sets the ports and their sizes.
    """

    def __init__(self, model: DynamicsModel):
        """Declare the ports of ``model.domain`` (see the class docstring)."""
        super().__init__()
        self._model = model
        domain = model.domain
        self._parts = domain.state_parts()
        self.forward_count = 0  # number of model forward passes (for tests and profiling)
        self._state_ports = state_part_ports(self, domain)
        self._action_port = self.DeclareVectorInputPort("action", domain.action_dim)
        self._prediction = self.DeclareCacheEntry(
            "predicted full state (one model forward pass)",
            ValueProducer(
                allocate=lambda: AbstractValue.Make(np.zeros(domain.state_dim)),
                calc=self._calc_prediction,
            ),
            {self.all_input_ports_ticket()},
        )
        for name, start, stop in self._parts:
            self.DeclareVectorOutputPort(
                f"predicted_{name}", stop - start,
                lambda context, output, a=start, b=stop: self._calc_part(context, output, a, b),
                {self._prediction.ticket()},
            )

    @property
    def model(self) -> DynamicsModel:
        return self._model

    def _calc_prediction(self, context, value: AbstractValue) -> None:
        state = np.concatenate([port.Eval(context) for port in self._state_ports])
        action = self._action_port.Eval(context)
        self.forward_count += 1
        value.set_value(self._model.predict(state, action))

    def _calc_part(self, context, output: BasicVector, start: int, stop: int) -> None:
        output.SetFromVector(self._prediction.Eval(context)[start:stop])

    def predict_batch(self, states, actions) -> np.ndarray:
        """Batched prediction for planners: states (B, S) and actions (B, A) of the model's
        domain -> predicted next states (B, S), numpy float64 (rope: S = 3N + 6, A = 6; water:
        S = 9, A = 3)."""
        return self._model.predict(states, actions)
