"""PourController: a goal pose of the controlled container -> its filtered command and the
matching desired state for the plant's joint PD servos (the paper's proportional follower).

Over each control tick of ``tick_period`` seconds the command relaxes toward the goal exactly as
``dq/dt = k (q* - q)``::

    command <- goal + (command - goal) * exp(-k * tick_period)
    velocity = k * (goal - command)                                   (feed-forward)

per coordinate (x, y, z, tilt; ``k`` = ``gains``, 1/s; a gain of 0 holds that coordinate). The
command and velocity are held over the tick (a zero-order hold at the tick rate) and drive the
plant's ``desired_state`` input; the goal is read at the tick's start.

Timing. The plant is discrete (step ``plant_time_step``, a divisor of ``tick_period``); the
controller's periodic discrete update runs with the plant's steps (same period, offset 0, so
the two events fall at the very same instants) and starts a tick at the first plant step at or
after the tick's start time. Tick start times are the running floating-point sum of
``tick_period`` from the last ``set_command`` (a reset): exactly the instants an outer loop
reaches with ``simulator.AdvanceTo(context.get_time() + tick_period)`` per tick, which is what
:class:`~focus_drake.water.env.WaterEnvironment` does to check contact once per tick. Those sums
drift from the multiples ``k * tick_period`` by a few ulps (71 of the first 80 ticks differ), and
where a tick's start lies an ulp after the plant step that nominally starts it, that plant step
still uses the previous tick's command and the next one the new command. That is how the
environment behaved when it computed the command in Python and ``FixValue``d the desired state
before each tick; this system reproduces it bit for bit, so that datasets collected before and
after the controller became a LeafSystem are identical (docs/drake.md). Drake evaluates all
discrete updates at one instant from the state before them, so the output computes the new
tick's command from the latched one and the goal (direct feedthrough) while a tick is due, and
the update latches that same value.

Ports: see :class:`PourController`.

Discrete state (9): the latched command (4), its velocity (4) and the start time of the next
tick (s). ``set_command(context, q)`` holds ``q`` at rest and starts the tick clock at the
context's time (resets).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

COMMAND = slice(0, 4)
VELOCITY = slice(4, 8)
NEXT_TICK = 8


class PourController(LeafSystem):
    """The pour controller: the container's goal pose -> its filtered command and the joint
    servos' desired state (the equations and the timing are in the module docstring).

    .. pydrake_system::

        name: PourController
        input_ports:
        - goal
        output_ports:
        - desired_state
        - command

    =================  ====  ===================================================================
    port               size  meaning
    =================  ====  ===================================================================
    goal (input)       4     target [x, y, z, theta] of the container (m, rad). Optional:
                             unconnected, the controller holds its latched command (the goal is
                             the command: zero velocity).
    desired_state      8     [command (4), velocity (4)] of the tick in progress (m, rad, m/s,
                             rad/s), for the plant's ``desired_state`` input of the container
    command            4     the latched command (m, rad); at a tick boundary, the command the
                             container tracked over the tick that just ended
    =================  ====  ===================================================================

    Args:
        gains: ``k`` per coordinate [x, y, z, theta] (1/s, >= 0).
        tick_period: control tick (s, > 0, a multiple of ``plant_time_step``).
        plant_time_step: the discrete plant's step (s, > 0).
        initial_command: [x, y, z, theta] the default context holds (m, rad); its tick clock
            starts at t = 0.
    """

    def __init__(self, gains, tick_period: float, plant_time_step: float, initial_command):
        """Declare the ports and the state (see the class docstring for the arguments)."""
        super().__init__()
        gains = np.asarray(gains, dtype=float).reshape(-1)
        q0 = np.asarray(initial_command, dtype=float).reshape(-1)
        if gains.shape != (4,) or q0.shape != (4,):
            raise ValueError(f"PourController: gains and initial_command need 4 numbers "
                             f"(x, y, z, theta), got {gains.shape[0]} and {q0.shape[0]}")
        if not np.all(np.isfinite(gains)) or np.any(gains < 0):
            raise ValueError(f"PourController: gains must be finite and >= 0, got {gains.tolist()}")
        if not (tick_period > 0 and plant_time_step > 0):
            raise ValueError(f"PourController: tick_period ({tick_period}) and plant_time_step "
                             f"({plant_time_step}) must be > 0")
        ratio = tick_period / plant_time_step
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(f"PourController: tick_period {tick_period} must be a multiple of "
                             f"plant_time_step {plant_time_step}")
        self._gains = gains
        self._decay = np.exp(-gains * tick_period)
        self.tick_period = float(tick_period)
        self.plant_time_step = float(plant_time_step)
        self._goal = self.DeclareVectorInputPort("goal", 4)
        self._state = self.DeclareDiscreteState(np.r_[q0, np.zeros(4), 0.0])
        self.DeclarePeriodicDiscreteUpdateEvent(plant_time_step, 0.0, self._latch)
        self.DeclareVectorOutputPort("desired_state", 8, self._calc_desired,
                                     {self.time_ticket(), self.xd_ticket(), self._goal.ticket()})
        self.DeclareVectorOutputPort("command", 4, self._calc_command, {self.xd_ticket()})

    def _tick(self, context, x):
        """(command, velocity) of a tick starting now from the latched state ``x``."""
        command = x[COMMAND]
        if not self._goal.HasValue(context):
            return command.copy(), np.zeros(4)
        goal = self._goal.Eval(context)
        # The same operations, in the same order, as the outer loop this system replaced.
        command = goal + (command - goal) * self._decay
        velocity = self._gains * (goal - command)
        return command, velocity

    def _current(self, context):
        """(command, velocity, tick due now) at the context's time."""
        x = context.get_discrete_state(self._state).get_value()
        if context.get_time() >= x[NEXT_TICK]:
            command, velocity = self._tick(context, x)
            return command, velocity, True
        return x[COMMAND], x[VELOCITY], False

    def _latch(self, context, discrete_state):
        command, velocity, due = self._current(context)
        if not due:
            return
        x = context.get_discrete_state(self._state).get_value()
        t, next_tick = context.get_time(), x[NEXT_TICK] + self.tick_period
        if next_tick <= t:  # the context's time was moved ahead: restart the tick clock here
            next_tick = t + self.tick_period
        discrete_state.get_mutable_vector(self._state).SetFromVector(
            np.concatenate((command, velocity, (next_tick,))))

    def _calc_desired(self, context, output: BasicVector):
        command, velocity, _due = self._current(context)
        output.SetFromVector(np.concatenate((command, velocity)))  # (np.r_ is 10x slower)

    def _calc_command(self, context, output: BasicVector):
        output.SetFromVector(context.get_discrete_state(self._state).get_value()[COMMAND])

    def command(self, context) -> np.ndarray:
        """The latched command [x, y, z, theta] (m, rad) in this system's ``context``."""
        return context.get_discrete_state(self._state).get_value()[COMMAND].copy()

    def set_command(self, context, command) -> None:
        """Hold ``command`` [x, y, z, theta] (m, rad) at zero velocity, the next tick starting at
        the context's time (set the time first)."""
        q = np.asarray(command, dtype=float).reshape(4)
        context.get_mutable_discrete_state(self._state).SetFromVector(
            np.r_[q, np.zeros(4), context.get_time()])
