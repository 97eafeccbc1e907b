"""Drake adapters of the planner core: :class:`RRTPlannerSystem` and :class:`PlanExecutor`.

Planning is expensive (a fraction of a second to seconds) and must not rerun whenever a
downstream system evaluates the plan, so the planner keeps its latest plan in an abstract state
and plans only when asked:

* explicitly, ``planner.plan_now(context)`` between ``simulator.AdvanceTo`` calls (the
  original's plan / execute open loop / replan episode), or
* inside the simulation, when the optional ``plan_request`` input rises above 0.5 at one of the
  planner's periodic updates (``replan_period``); wiring the executor's ``plan_done`` to it
  gives a closed plan-execute-replan loop in one diagram.

The ``plan`` output depends only on that state, so it has no direct feedthrough from any input
(no algebraic loop through ``plan_request``).

The n-th plan (n = 1, 2, ...) uses ``np.random.default_rng((seed, n))``, so it equals a direct
:func:`focus_drake.planning.rrt.plan` call with that generator; ``Plan.serial`` is n.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from focus_drake.domains.base import Domain
from focus_drake.planning.problem import PlanningProblem
from focus_drake.planning.rrt import Plan, PlannerConfig, plan


class RRTPlannerSystem(LeafSystem):
    """Plans with the batched kinodynamic RRT on demand.

    .. pydrake_system::

        name: RRTPlannerSystem
        input_ports:
        - rope_state
        - gripper_positions
        - goal
        - plan_request (optional)
        output_ports:
        - plan

    Input ports:
        rope_state: (S - A,) object state, m (rope: N points x 3, N = rope.num_points, 25 shipped).
        gripper_positions: (A,) positions the action refers to, m (rope: left, right = 6).
        goal: (goal_size,) goal, m (rope: a 3-D point).
        plan_request: (1,) optional, unitless; a rise above 0.5 at a periodic update triggers
            planning (only with ``replan_period``).
    Output ports:
        plan: abstract :class:`focus_drake.planning.rrt.Plan` (actions (T, A) in m, predicted
            states (T+1, S), MDE-predicted errors (T,), the tree). Before the first planning
            it is an empty plan (T = 0, serial 0).

    The planner's state puts ``gripper_positions`` at the domain's
    ``action_reference_indices`` and ``rope_state`` in the other entries, in order (for the
    rope: ``concatenate(rope_state, gripper_positions)``). Port names are configurable for
    other domains.

    From an environment's planning problem in one call: :meth:`from_problem`.

    Args:
        domain, dynamics, mde, feasible, sample_actions, config: as for
            :func:`focus_drake.planning.rrt.plan` (``mde=None``: no MDE constraint).
        seed: the n-th plan uses ``np.random.default_rng((seed, n))``.
        goal_size: size of the ``goal`` port.
        replan_period: period (s) of the checks of ``plan_request``; None: plan only through
            :meth:`plan_now`.
        plan_kwargs: extra keyword arguments of ``plan`` (``projection``, ``sample_target``,
            ``action_norm``).
        allow_mde_mismatch: accept an MDE trained for another dynamics model than
            ``dynamics`` (an experiment); default False: refused in one line naming both
            (:func:`focus_drake.learning.pairing.check_pairing`; checked when ``dynamics`` is
            a model, not a bare predict function).
    """

    def __init__(self, domain: Domain, dynamics, mde, feasible, sample_actions,
                 config: PlannerConfig | None = None, seed: int = 0, *, goal_size: int = 3,
                 replan_period: float | None = None, plan_kwargs: dict | None = None,
                 state_port_name: str = "rope_state",
                 gripper_port_name: str = "gripper_positions", allow_mde_mismatch: bool = False):
        """Declare the ports (see the class docstring; the arguments are listed there)."""
        from focus_drake.learning.pairing import check_pairing

        check_pairing(mde, dynamics, allow_mismatch=allow_mde_mismatch)
        super().__init__()
        self._domain = domain
        self._dynamics = dynamics
        self._mde = mde
        self._feasible = feasible
        self._sample_actions = sample_actions
        self._config = config or PlannerConfig()
        self._config.validate()
        self._config.check_d_max(mde)  # with an MDE: a float d_max, refused here, not at plan time
        self._seed = int(seed)
        self._plan_kwargs = dict(plan_kwargs or {})
        action_dim = domain.action_dim
        self._ref = np.asarray(domain.action_reference_indices, dtype=int)
        self._rest = np.setdiff1d(np.arange(domain.state_dim), self._ref)
        object_dim = len(self._rest)
        if len(np.unique(self._ref)) != action_dim:
            raise ValueError(
                f"RRTPlannerSystem: domain '{domain.name}' action_reference_indices "
                f"{domain.action_reference_indices} are not {action_dim} distinct state entries")
        if object_dim <= 0:
            raise ValueError(
                f"RRTPlannerSystem: domain '{domain.name}' state_dim {domain.state_dim} leaves no "
                f"room for an object state next to {action_dim} gripper entries"
            )
        self._state_port = self.DeclareVectorInputPort(state_port_name, object_dim)
        self._gripper_port = self.DeclareVectorInputPort(gripper_port_name, action_dim)
        self._goal_port = self.DeclareVectorInputPort("goal", goal_size)
        self._request_port = self.DeclareVectorInputPort("plan_request", 1)
        empty = Plan.empty(np.zeros(domain.state_dim), np.zeros(goal_size), action_dim)
        self._plan_index = self.DeclareAbstractState(AbstractValue.Make(empty))
        # Last seen plan_request, for edge detection.
        self._request_index = self.DeclareDiscreteState(1)
        self.DeclareAbstractOutputPort(
            "plan", lambda: AbstractValue.Make(empty), self._calc_plan,
            prerequisites_of_calc={self.abstract_state_ticket(self._plan_index)},
        )
        if replan_period is not None:
            if not replan_period > 0:
                raise ValueError(
                    f"RRTPlannerSystem: replan_period must be > 0, got {replan_period}")
            self.DeclarePeriodicUnrestrictedUpdateEvent(replan_period, 0.0, self._on_update)

    @classmethod
    def from_problem(cls, domain: Domain, dynamics, mde, problem: PlanningProblem,
                     config: PlannerConfig | None = None, seed: int = 0,
                     **kwargs) -> "RRTPlannerSystem":
        """The planner of an environment's planning problem, in one call::

            planner = RRTPlannerSystem.from_problem(env.domain, dynamics, mde,
                                                    env.planning_problem(), PlannerConfig())

        ``problem`` (a :class:`~focus_drake.planning.problem.PlanningProblem`) gives
        ``feasible`` and ``sample_actions``, and ``projection``, ``sample_target`` and
        ``action_norm`` where it sets them (None: the planner's defaults), as the online loop
        passes them to :func:`~focus_drake.planning.rrt.plan`. ``kwargs`` are the other
        arguments of the constructor (``goal_size``, ``replan_period``, the port names); a
        ``plan_kwargs`` entry adds to the problem's or overrides them."""
        plan_kwargs = {name: getattr(problem, name)
                       for name in ("projection", "sample_target", "action_norm")
                       if getattr(problem, name) is not None}
        plan_kwargs.update(kwargs.pop("plan_kwargs", None) or {})
        return cls(domain, dynamics, mde, problem.feasible, problem.sample_actions, config,
                   seed, plan_kwargs=plan_kwargs, **kwargs)

    # -- planning ------------------------------------------------------------------------
    def _current_inputs(self, context):
        for port in (self._state_port, self._gripper_port, self._goal_port):
            if not port.HasValue(context):
                raise RuntimeError(
                    f"RRTPlannerSystem: input port '{port.get_name()}' is not connected")
        state = np.empty(self._domain.state_dim)
        state[self._rest] = self._state_port.Eval(context)
        state[self._ref] = self._gripper_port.Eval(context)
        return state, np.asarray(self._goal_port.Eval(context), dtype=float)

    def rng_for(self, serial: int) -> np.random.Generator:
        """The generator the ``serial``-th plan uses."""
        return np.random.default_rng((self._seed, int(serial)))

    def _make_plan(self, context) -> Plan:
        state, goal = self._current_inputs(context)
        previous = context.get_abstract_state(self._plan_index).get_value()
        serial = previous.serial + 1
        result = plan(state, goal, self._dynamics, self._mde, self._feasible,
                      self._sample_actions, self._domain, self._config, self.rng_for(serial),
                      **self._plan_kwargs)
        return replace(result, serial=serial)

    def plan_now(self, context) -> Plan:
        """Plan from the current inputs, store the plan in ``context`` (this system's own
        context: use ``GetMyMutableContextFromRoot``) and return it."""
        result = self._make_plan(context)
        context.get_mutable_abstract_state(self._plan_index).set_value(result)
        return result

    def _on_update(self, context, state):
        if not self._request_port.HasValue(context):
            return
        request = float(self._request_port.Eval(context)[0]) > 0.5
        was = context.get_discrete_state(self._request_index).GetAtIndex(0) > 0.5
        state.get_mutable_discrete_state(self._request_index).SetAtIndex(0, float(request))
        if request and not was:
            state.get_mutable_abstract_state(self._plan_index).set_value(self._make_plan(context))

    def _calc_plan(self, context, output):
        output.set_value(context.get_abstract_state(self._plan_index).get_value())


class PlanExecutor(LeafSystem):
    """Feeds a plan's actions to a controller one at a time.

    .. pydrake_system::

        name: PlanExecutor
        input_ports:
        - plan
        - action_done
        - gripper_positions (optional)
        output_ports:
        - action
        - plan_done

    ==================  =====  ==================================================================
    port                size   units, meaning
    ==================  =====  ==================================================================
    plan (in)           -      abstract :class:`focus_drake.planning.rrt.Plan`
    action_done (in)    1      from the controller; > 0.5 when it has finished (or given up on)
                               the current action
    gripper_positions   A      optional; what the action refers to (rope: the gripper
    (in)                       positions, m). Read once at initialisation: the action held
                               until the first plan arrives, so the holders stay where they are
    action (out)        A      the current action (rope: left and right gripper targets, m).
                               Holds the last action of a finished plan
    plan_done (out)     1      1.0 once every action of the current plan has been completed and
                               ``settle_time`` has passed since (the rope settles before the next
                               plan); for the empty plan before the first one: from
                               ``settle_time`` after t = 0 on
    ==================  =====  ==================================================================

    Before the first plan the action is ``initial_action`` if given, else the
    ``gripper_positions`` input at initialisation (one of the two is required: there is no
    sensible default action). Wiring ``plan_done`` to an :class:`RRTPlannerSystem`'s
    ``plan_request`` gives a closed plan-execute-replan loop whose first plan starts
    ``settle_time`` after t = 0 (default 1 s, the scenarios' settle time), not before the rope
    has settled.

    When to advance: ``action_done`` high after it was seen low during the current action
    (the controller took the action and finished it), or high once the current action has
    been output for ``min_action_time`` seconds (a controller that finishes or refuses an
    action within one of its own steps never shows a low). ``min_action_time`` must therefore
    exceed the controller's reaction time (one controller update after the action changes);
    the default is two executor updates. A plan whose ``serial`` differs from the one being
    executed restarts at its first action. Inputs are sampled every ``update_period`` s.
    """

    def __init__(self, action_dim: int, initial_action=None, update_period: float = 0.01,
                 min_action_time: float | None = None, settle_time: float = 1.0):
        """An executor of plans with ``action_dim`` actions (see the class docstring)."""
        super().__init__()
        if not update_period > 0:
            raise ValueError(f"PlanExecutor: update_period must be > 0, got {update_period}")
        if not settle_time >= 0:
            raise ValueError(f"PlanExecutor: settle_time must be >= 0, got {settle_time}")
        self._action_dim = int(action_dim)
        self._period = float(update_period)
        self._settle_time = float(settle_time)
        self._min_updates = 2 if min_action_time is None else int(
            np.ceil(min_action_time / update_period - 1e-9))
        if self._min_updates < 1:
            raise ValueError(f"PlanExecutor: min_action_time must be > 0, got {min_action_time}")
        self._initial_given = initial_action is not None
        initial = np.zeros(action_dim) if initial_action is None else np.asarray(
            initial_action, dtype=float).reshape(-1)
        if initial.shape != (action_dim,):
            raise ValueError(
                f"PlanExecutor: initial_action has {initial.size} entries, need {action_dim}")
        empty = Plan.empty(np.zeros(1), np.zeros(1), action_dim)
        self._plan_port = self.DeclareAbstractInputPort("plan", AbstractValue.Make(empty))
        self._done_port = self.DeclareVectorInputPort("action_done", 1)
        self._hold_port = self.DeclareVectorInputPort("gripper_positions", action_dim)
        # [index of the current action, serial of the plan being executed, action_done seen
        #  low during this action, updates this action has been output, time the plan's last
        #  action was completed (NaN while executing), held action (A)]
        self._state = self.DeclareDiscreteState(
            BasicVector(np.concatenate([[0.0, 0.0, 0.0, 0.0, 0.0], initial])))
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(update_period, 0.0, self._update)
        # The outputs read the plan and the state but never action_done, so a controller whose
        # action_done depends on the action forms no algebraic loop.
        prerequisites = {self.input_port_ticket(self._plan_port.get_index()), self.xd_ticket()}
        self.DeclareVectorOutputPort("action", action_dim, self._calc_action,
                                     prerequisites_of_calc=prerequisites)
        self.DeclareVectorOutputPort("plan_done", 1, self._calc_done,
                                     prerequisites_of_calc=prerequisites | {self.time_ticket()})

    def _initialize(self, context, discrete_state):
        x = context.get_discrete_state(self._state).get_value().copy()
        if not self._initial_given:
            if not self._hold_port.HasValue(context):
                raise RuntimeError(
                    "PlanExecutor: connect input port 'gripper_positions' or give initial_action "
                    "(the action to hold until the first plan arrives)")
            x[5:] = self._hold_port.Eval(context)
        x[4] = context.get_time()  # the empty plan before the first "finished" now
        discrete_state.get_mutable_vector(self._state).set_value(x)

    def _read(self, context):
        if not self._plan_port.HasValue(context):
            raise RuntimeError("PlanExecutor: input port 'plan' is not connected")
        current = self._plan_port.Eval(context)
        if current.actions.ndim != 2 or current.actions.shape[1] != self._action_dim:
            raise ValueError(
                f"PlanExecutor: input port 'plan' carries actions of shape "
                f"{current.actions.shape}, need (T, {self._action_dim})")
        x = context.get_discrete_state(self._state).get_value()
        return current, int(round(x[0])), int(round(x[1])), x[2] > 0.5, int(round(x[3])), \
            float(x[4]), x[5:].copy()

    def _update(self, context, discrete_state):
        current, index, serial, seen_low, held_for, finished_at, held = self._read(context)
        if not self._done_port.HasValue(context):
            raise RuntimeError("PlanExecutor: input port 'action_done' is not connected")
        done = float(self._done_port.Eval(context)[0]) > 0.5
        horizon = current.num_actions
        if current.serial != serial:
            # The new plan's first action went out when the plan arrived; count from there.
            index, serial, seen_low, held_for, finished_at = 0, current.serial, False, 1, np.nan
        elif index < horizon:
            held_for += 1
            seen_low |= not done
            if done and (seen_low or held_for >= self._min_updates):
                held = current.actions[index].copy()
                index, seen_low, held_for = index + 1, False, 0
        if index < horizon:
            held = current.actions[index].copy()
        elif np.isnan(finished_at):
            finished_at = context.get_time()
        discrete_state.get_mutable_vector(self._state).set_value(
            np.concatenate([[index, serial, float(seen_low), held_for, finished_at], held]))

    def _calc_action(self, context, output):
        current, index, serial, _, _, _, held = self._read(context)
        if current.serial != serial:
            index = 0
        if index < current.num_actions:
            output.SetFromVector(current.actions[index])
        else:
            output.SetFromVector(held)

    def _calc_done(self, context, output):
        current, index, serial, _, _, finished_at, _ = self._read(context)
        finished = (current.serial == serial and index >= current.num_actions
                    and not np.isnan(finished_at)
                    and context.get_time() >= finished_at + self._settle_time - 1e-9)
        output.SetAtIndex(0, 1.0 if finished else 0.0)
