"""FloatingGripperDriver: gripper-position actions -> straight-line desired states."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem


class FloatingGripperDriver(LeafSystem):
    """Moves each of N grippers in a straight line to its target at a constant speed.

    Whenever the ``action`` input changes, each gripper starts a new straight segment from
    where its commanded position is at that moment to its new target, at ``speed`` (m/s);
    both grippers start together and each stops at its target.

    .. pydrake_system::

        name: FloatingGripperDriver
        input_ports:
        - action
        output_ports:
        - desired_state
        - action_done

    Input ports:
        action (3N): target positions of the grippers, metres, world frame. Optional: while
            it is unconnected the grippers hold their current targets.
    Output ports:
        desired_state (6N): commanded positions (3N, m) then velocities (3N, m/s), for the
            grippers' PD-controlled prismatic joints (x, y, z per gripper).
        action_done (1): 1.0 once every gripper has reached its latest target, else 0.0.

    The segment (start, target, start time) is the system's discrete state, latched by a
    periodic update every ``period`` seconds (use the plant's time step).
    """

    def __init__(self, initial_positions, speed: float = 0.1, period: float = 0.01):
        super().__init__()
        q0 = np.asarray(initial_positions, dtype=float).ravel()
        if q0.size % 3:
            raise ValueError("initial_positions must hold 3 numbers per gripper")
        if speed <= 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        self._n = q0.size
        self._speed = float(speed)
        self._action = self.DeclareVectorInputPort("action", self._n)
        # state: start (n), target (n), start time (1)
        self._state = self.DeclareDiscreteState(np.concatenate([q0, q0, [0.0]]))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._latch)
        self.DeclareVectorOutputPort("desired_state", 2 * self._n, self._calc_desired,
                                     {self.time_ticket(), self.xd_ticket()})
        self.DeclareVectorOutputPort("action_done", 1, self._calc_done,
                                     {self.time_ticket(), self.xd_ticket()})

    def _segment(self, context):
        x = context.get_discrete_state(self._state).get_value()
        return x[: self._n], x[self._n: 2 * self._n], x[-1]

    def commanded(self, context, time=None):
        """Commanded positions and velocities at ``time`` (default: the context's time)."""
        start, target, t0 = self._segment(context)
        t = context.get_time() if time is None else time
        delta = (target - start).reshape(-1, 3)
        dist = np.linalg.norm(delta, axis=1)
        travelled = np.minimum(self._speed * max(t - t0, 0.0), dist)
        with np.errstate(invalid="ignore", divide="ignore"):
            direction = np.where(dist[:, None] > 1e-12, delta / dist[:, None], 0.0)
        q = start.reshape(-1, 3) + direction * travelled[:, None]
        moving = travelled < dist
        v = direction * self._speed * moving[:, None]
        return q.ravel(), v.ravel()

    def set_positions(self, context, positions) -> None:
        """Hold the grippers at ``positions`` (for resets); no motion pending."""
        p = np.asarray(positions, float).ravel()
        context.get_mutable_discrete_state(self._state).set_value(
            np.concatenate([p, p, [context.get_time()]]))

    def _latch(self, context, state):
        if not self._action.HasValue(context):
            return  # an unconnected action: hold the current segment
        target_in = self._action.Eval(context)
        start, target, _ = self._segment(context)
        if np.array_equal(target_in, target):
            return
        if not np.all(np.isfinite(target_in)):
            raise ValueError(f"FloatingGripperDriver: action input is not finite: {target_in}")
        q, _ = self.commanded(context)
        state.get_mutable_discrete_state(self._state).set_value(
            np.concatenate([q, target_in, [context.get_time()]]))

    def _calc_desired(self, context, output: BasicVector):
        q, v = self.commanded(context)
        output.SetFromVector(np.concatenate([q, v]))

    def _calc_done(self, context, output: BasicVector):
        start, target, t0 = self._segment(context)
        q, _ = self.commanded(context)
        output.SetAtIndex(0, float(np.allclose(q, target, atol=1e-12)))
