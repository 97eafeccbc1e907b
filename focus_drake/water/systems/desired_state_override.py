"""DesiredStateOverride: the station's optional ``desired_state`` input, else the pour
controller's."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem


class DesiredStateOverride(LeafSystem):
    """Passes ``desired_state`` through when it is connected, else ``controller_desired_state``.

    .. pydrake_system::

        name: DesiredStateOverride
        input_ports:
        - desired_state
        - controller_desired_state
        output_ports:
        - desired_state

    Ports: ``desired_state`` (n, optional: a user's own command that bypasses the controller),
    ``controller_desired_state`` (n, the station's :class:`PourController`) and the output
    ``desired_state`` (n), in the units of the plant's desired state (here [x, y, z, theta]
    and their rates: m, rad, m/s, rad/s). Stateless (direct feedthrough).
    """

    def __init__(self, size: int):
        super().__init__()
        self._override = self.DeclareVectorInputPort("desired_state", size)
        self._controller = self.DeclareVectorInputPort("controller_desired_state", size)
        self.DeclareVectorOutputPort("desired_state", size, self._calc)

    def _calc(self, context, output: BasicVector):
        port = self._override if self._override.HasValue(context) else self._controller
        output.SetFromVector(np.asarray(port.Eval(context)))
