"""FloatingGripperDriver: gripper-position actions -> straight-line desired states."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue, Value
from pydrake.systems.framework import BasicVector, LeafSystem

from focus_drake.rope.systems.controller_status import IDLE, MOVING, OVER_STRETCHED, REACHED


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
        - status

    Input ports:
        action (3N): target positions of the grippers, metres, world frame. Optional: while
            it is unconnected the grippers hold their current targets.
    Output ports:
        desired_state (6N): commanded positions (3N, m) then velocities (3N, m/s), for the
            grippers' PD-controlled prismatic joints (x, y, z per gripper).
        action_done (1): 1.0 once every gripper has reached its latest target or the motion
            was stopped as over-stretched, else 0.0.
        status (str, abstract): ``idle`` (no action yet), ``moving``, ``reached``, or
            ``over-stretched: grippers would be D m apart (max_gripper_distance L m)`` - the
            words of the target station's ``BimanualGripperController``
            (:mod:`focus_drake.rope.systems.controller_status`).

    ``max_gripper_distance`` (m, two grippers only; None: no limit): a motion that would take
    the grippers further apart than this stops where it last was within it, and ``status``
    says why. As in the robot's controller, only a step that stretches further is refused:
    grippers that start too far apart may still move closer together. The stop is computed
    when the action is latched, on the ``period`` grid of the motion (plus the moment the
    first gripper arrives): the distance between two straight-line motions is convex in time,
    so it stays within the limit between the grid points too. Without it a pull beyond the
    rope's length makes the plant's solver fail (``factorization not ready``).

    The segment (start, target, start time, stop time) and the latest action are the system's
    discrete state, latched by a periodic update every ``period`` seconds (use the plant's
    time step); the stop reason is its abstract state.
    """

    def __init__(self, initial_positions, speed: float = 0.1, period: float = 0.01,
                 max_gripper_distance: float | None = None):
        """Grippers at ``initial_positions`` (3N, m), moving at ``speed`` (m/s), latched every
        ``period`` (s), at most ``max_gripper_distance`` (m) apart (see the class docstring)."""
        super().__init__()
        q0 = np.asarray(initial_positions, dtype=float).ravel()
        if q0.size % 3:
            raise ValueError("initial_positions must hold 3 numbers per gripper")
        if speed <= 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        if max_gripper_distance is not None:
            if q0.size != 6:
                raise ValueError("max_gripper_distance needs exactly two grippers "
                                 f"(6 initial positions), got {q0.size}")
            if not max_gripper_distance > 0:
                raise ValueError(f"max_gripper_distance must be > 0, got {max_gripper_distance}")
        self._n = q0.size
        self._speed = float(speed)
        self._period = float(period)
        self._max_distance = None if max_gripper_distance is None else float(max_gripper_distance)
        self._action = self.DeclareVectorInputPort("action", self._n)
        # state: start (n), target (n), start time, stop time (inf: none), latest action (n),
        # an action received (0/1)
        n = self._n
        self._start, self._target = slice(0, n), slice(n, 2 * n)
        self._t0, self._t_stop = 2 * n, 2 * n + 1
        self._last, self._received = slice(2 * n + 2, 3 * n + 2), 3 * n + 2
        self._state = self.DeclareDiscreteState(np.concatenate([q0, q0, [0.0, np.inf], q0, [0.0]]))
        self._reason = self.DeclareAbstractState(Value(""))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._latch)
        self.DeclareVectorOutputPort("desired_state", 2 * self._n, self._calc_desired,
                                     {self.time_ticket(), self.xd_ticket()})
        self.DeclareVectorOutputPort("action_done", 1, self._calc_done,
                                     {self.time_ticket(), self.xd_ticket()})
        self.DeclareAbstractOutputPort(
            "status", lambda: AbstractValue.Make(""), self._calc_status,
            prerequisites_of_calc={self.time_ticket(), self.xd_ticket(),
                                   self.abstract_state_ticket(self._reason)})

    @property
    def max_gripper_distance(self) -> float | None:
        return self._max_distance

    def _segment(self, context):
        x = context.get_discrete_state(self._state).get_value()
        return x[self._start], x[self._target], x[self._t0], x[self._t_stop]

    def _positions_along(self, start, target, elapsed):
        """Commanded positions (len(elapsed), n) ``elapsed`` seconds into the segment start ->
        target, which grippers are still moving then (len(elapsed), N), and their directions."""
        delta = (target - start).reshape(-1, 3)
        dist = np.linalg.norm(delta, axis=1)
        travelled = np.minimum(self._speed * np.maximum(elapsed, 0.0)[:, None], dist)
        with np.errstate(invalid="ignore", divide="ignore"):
            direction = np.where(dist[:, None] > 1e-12, delta / dist[:, None], 0.0)
        q = start.reshape(-1, 3) + direction * travelled[..., None]
        return q.reshape(len(elapsed), -1), travelled < dist, direction

    def commanded(self, context, time=None):
        """Commanded positions and velocities at ``time`` (default: the context's time)."""
        start, target, t0, t_stop = self._segment(context)
        t = context.get_time() if time is None else time
        q, moving, direction = self._positions_along(start, target, np.array([min(t, t_stop) - t0]))
        v = direction * self._speed * (moving[0] & (t < t_stop))[:, None]
        return q[0], v.ravel()

    def set_positions(self, context, positions) -> None:
        """Hold the grippers at ``positions`` (for resets); no motion pending, status idle."""
        p = np.asarray(positions, float).ravel()
        context.get_mutable_discrete_state(self._state).set_value(
            np.concatenate([p, p, [context.get_time(), np.inf], p, [0.0]]))
        context.get_mutable_abstract_state(int(self._reason)).set_value("")

    def _over_stretch(self, start, target):
        """(seconds into the segment where the motion must stop, reason) for the first step
        of start -> target that takes the grippers beyond ``max_gripper_distance`` while moving
        them further apart; (inf, "") if there is none."""
        lengths = np.linalg.norm((target - start).reshape(-1, 3), axis=1)
        duration = float(lengths.max()) / self._speed
        if self._max_distance is None or duration <= 0:
            return np.inf, ""
        grid = np.arange(0.0, duration + self._period, self._period)
        elapsed = np.unique(np.concatenate([grid, lengths / self._speed, [duration]]))
        q, _, _ = self._positions_along(start, target, elapsed)
        distance = np.linalg.norm(q[:, 0:3] - q[:, 3:6], axis=1)
        bad = np.flatnonzero((distance[1:] > self._max_distance) & (distance[1:] > distance[:-1]))
        if bad.size == 0:
            return np.inf, ""
        k = int(bad[0])
        return float(elapsed[k]), (f"{OVER_STRETCHED}: grippers would be {distance[k + 1]:.3f} m "
                                   f"apart (max_gripper_distance {self._max_distance:.3f} m)")

    def _latch(self, context, state):
        if not self._action.HasValue(context):
            return  # an unconnected action: hold the current segment
        target_in = self._action.Eval(context)
        x = context.get_discrete_state(self._state).get_value()
        if x[self._received] > 0.5 and np.array_equal(target_in, x[self._last]):
            return
        if not np.all(np.isfinite(target_in)):
            raise ValueError(f"FloatingGripperDriver: action input is not finite: {target_in}")
        q, _ = self.commanded(context)
        now = context.get_time()
        stop_after, reason = self._over_stretch(q, target_in)
        state.get_mutable_discrete_state(self._state).set_value(
            np.concatenate([q, target_in, [now, now + stop_after], target_in, [1.0]]))
        state.get_mutable_abstract_state(int(self._reason)).set_value(reason)

    def _calc_desired(self, context, output: BasicVector):
        q, v = self.commanded(context)
        output.SetFromVector(np.concatenate([q, v]))

    def _done(self, context) -> bool:
        _, target, _, t_stop = self._segment(context)
        if context.get_time() >= t_stop:
            return True
        q, _ = self.commanded(context)
        return bool(np.allclose(q, target, atol=1e-12))

    def _calc_done(self, context, output: BasicVector):
        output.SetAtIndex(0, float(self._done(context)))

    def _calc_status(self, context, output):
        if context.get_time() >= self._segment(context)[3]:
            output.set_value(context.get_abstract_state(int(self._reason)).get_value())
        elif not self._done(context):
            output.set_value(MOVING)
        else:
            received = context.get_discrete_state(self._state).get_value()[self._received] > 0.5
            output.set_value(REACHED if received else IDLE)
