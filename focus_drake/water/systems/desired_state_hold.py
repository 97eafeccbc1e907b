"""DesiredStateHold: the optional ``desired_state`` input of a watering station built without its
pour controller (``MakeWateringStation(..., pour_controller=False)``)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem


class DesiredStateHold(LeafSystem):
    """Passes ``desired_state`` through, or holds ``default`` when it is not connected.

    .. pydrake_system::

        name: DesiredStateHold
        input_ports:
        - desired_state
        output_ports:
        - desired_state

    Ports: ``desired_state`` (n) in and out, in the units of the plant's desired state
    (here m, rad, m/s, rad/s). Stateless (direct feedthrough)."""

    def __init__(self, default):
        """Hold ``default`` (the desired state) while the input is unconnected."""
        super().__init__()
        default = np.asarray(default, dtype=float)
        self._in = self.DeclareVectorInputPort("desired_state", len(default))
        # The held value is a numeric parameter of the context (see set_held).
        self._held = self.DeclareNumericParameter(BasicVector(default))
        self.DeclareVectorOutputPort("desired_state", len(default), self._calc)

    def set_held(self, context, value) -> None:
        """The value output while ``desired_state`` is unconnected, in this system's context."""
        context.get_mutable_numeric_parameter(self._held).SetFromVector(np.asarray(value, float))

    def _calc(self, context, output):
        if self._in.HasValue(context):
            output.SetFromVector(self._in.Eval(context))
        else:
            output.SetFromVector(context.get_numeric_parameter(self._held).get_value())
