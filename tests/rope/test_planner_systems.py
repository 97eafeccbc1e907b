"""RRTPlannerSystem and PlanExecutor as Drake systems, over the analytic rope model."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from focus_drake.domains.base import get_domain
from focus_drake.rope.analytic import AnalyticRopeDynamics, SphereRegionMDE, rope_start_state
from focus_drake.rope.planning import make_rope_feasibility
from focus_drake.planning.rrt import PlannerConfig, plan
from focus_drake.planning.sampling import make_displacement_sampler, per_point_max_norm
from focus_drake.systems.planner import PlanExecutor, RRTPlannerSystem

DOMAIN = get_domain("rope")
DYNAMICS = AnalyticRopeDynamics()
START = rope_start_state(DYNAMICS)
GOAL = START[:75].reshape(25, 3)[12] + np.array([0.2, 0.2, 0.15])
FEASIBLE = make_rope_feasibility([-0.8, -0.8, 0.3], [0.8, 0.8, 1.4], 0.78)
SAMPLER = make_displacement_sampler(DOMAIN)
MDE = SphereRegionMDE(center=START[:75].reshape(25, 3)[12] + [0.1, 0.1, 0.1], radius=0.08)


def make_planner(**kwargs):
    return RRTPlannerSystem(DOMAIN, DYNAMICS, MDE, FEASIBLE, SAMPLER, PlannerConfig(d_max=DOMAIN.d_max), seed=5,
                            plan_kwargs={"action_norm": per_point_max_norm}, **kwargs)


def test_planner_output_equals_direct_plan_call():
    planner = make_planner()
    assert [planner.get_input_port(i).get_name() for i in range(planner.num_input_ports())] == [
        "rope_state", "gripper_positions", "goal", "plan_request"]
    assert planner.get_input_port(0).size() == 75 and planner.get_input_port(1).size() == 6
    context = planner.CreateDefaultContext()
    planner.GetInputPort("rope_state").FixValue(context, START[:75])
    planner.GetInputPort("gripper_positions").FixValue(context, START[75:])
    planner.GetInputPort("goal").FixValue(context, GOAL)
    before = planner.GetOutputPort("plan").Eval(context)
    assert before.num_actions == 0 and before.serial == 0
    returned = planner.plan_now(context)
    output = planner.GetOutputPort("plan").Eval(context)
    direct = plan(START, GOAL, DYNAMICS, MDE, FEASIBLE, SAMPLER, DOMAIN, PlannerConfig(d_max=DOMAIN.d_max),
                  np.random.default_rng((5, 1)), action_norm=per_point_max_norm)
    assert output.serial == returned.serial == 1
    assert output.reached_goal and direct.reached_goal
    for name in ("actions", "states", "errors", "tree_states", "tree_parents"):
        np.testing.assert_array_equal(getattr(output, name), getattr(direct, name))
    # A second plan uses the next generator of the sequence.
    second = planner.plan_now(context)
    assert second.serial == 2
    np.testing.assert_array_equal(
        second.tree_states,
        plan(START, GOAL, DYNAMICS, MDE, FEASIBLE, SAMPLER, DOMAIN, PlannerConfig(d_max=DOMAIN.d_max),
             planner.rng_for(2), action_norm=per_point_max_norm).tree_states)


def test_planner_names_unconnected_port():
    planner = make_planner()
    context = planner.CreateDefaultContext()
    planner.GetInputPort("rope_state").FixValue(context, START[:75])
    with pytest.raises(RuntimeError, match="gripper_positions"):
        planner.plan_now(context)


def make_executor_sim(the_plan, done_value):
    executor = PlanExecutor(6, initial_action=START[75:], update_period=0.01, settle_time=0.0)
    simulator = Simulator(executor)
    context = simulator.get_mutable_context()
    executor.GetInputPort("plan").FixValue(context, the_plan)
    executor.GetInputPort("action_done").FixValue(context, [done_value])
    return executor, simulator, context


def direct_plan(seed, serial):
    p = plan(START, GOAL, DYNAMICS, None, FEASIBLE, SAMPLER, DOMAIN,
             PlannerConfig(smoothing_tries=0), seed)
    assert p.num_actions >= 3
    p.serial = serial
    return p


def test_executor_feeds_actions_in_order_on_done_edges():
    the_plan = direct_plan(2, 1)
    executor, simulator, context = make_executor_sim(the_plan, 1.0)
    done_port = executor.GetInputPort("action_done")
    action_port = executor.GetOutputPort("action")
    finished_port = executor.GetOutputPort("plan_done")
    # A new plan's first action goes out at once, even before the executor's first update.
    np.testing.assert_array_equal(action_port.Eval(context), the_plan.actions[0])
    t = 0.005
    simulator.AdvanceTo(t)  # one update: a stale high action_done must not advance
    seen = []
    for k in range(the_plan.num_actions):
        assert finished_port.Eval(context)[0] == 0.0
        seen.append(action_port.Eval(context).copy())
        done_port.FixValue(context, [0.0])  # the controller took the action
        t += 0.05
        simulator.AdvanceTo(t)
        np.testing.assert_array_equal(action_port.Eval(context), the_plan.actions[k])
        done_port.FixValue(context, [1.0])  # ... and finished it
        t += 0.01
        simulator.AdvanceTo(t)
    np.testing.assert_array_equal(np.array(seen), the_plan.actions)
    assert finished_port.Eval(context)[0] == 1.0
    # Holds the last action once finished.
    simulator.AdvanceTo(t + 0.1)
    np.testing.assert_array_equal(action_port.Eval(context), the_plan.actions[-1])
    # A new plan (new serial) restarts at its first action.
    replanned = direct_plan(3, 2)
    executor.GetInputPort("plan").FixValue(context, replanned)
    np.testing.assert_array_equal(action_port.Eval(context), replanned.actions[0])
    assert finished_port.Eval(context)[0] == 0.0


def test_executor_advances_on_a_held_done_only_after_min_action_time():
    the_plan = direct_plan(2, 1)
    # A controller that finishes (or refuses) every action within one step never drops
    # action_done: each action is still held for the minimum time (two updates), in order.
    executor, simulator, context = make_executor_sim(the_plan, 1.0)
    action_port = executor.GetOutputPort("action")
    outputs = []
    for k in range(2 * the_plan.num_actions + 3):
        simulator.AdvanceTo(0.005 + 0.01 * k)
        outputs.append(action_port.Eval(context).copy())
    outputs = np.array(outputs)
    for k in range(1, the_plan.num_actions):
        # Output from one update to the update after next (the first action went out with
        # the plan, before the first update).
        held = np.all(outputs == the_plan.actions[k], axis=1)
        assert held.sum() >= 2, k
    changes = np.flatnonzero(np.any(np.diff(outputs, axis=0) != 0, axis=1))
    np.testing.assert_array_equal(outputs[np.r_[0, changes + 1]], the_plan.actions)
    assert executor.GetOutputPort("plan_done").Eval(context)[0] == 1.0
    # A controller that never reports done never gets a second action.
    executor, simulator, context = make_executor_sim(the_plan, 0.0)
    simulator.AdvanceTo(1.0)
    np.testing.assert_array_equal(executor.GetOutputPort("action").Eval(context),
                                  the_plan.actions[0])
    assert executor.GetOutputPort("plan_done").Eval(context)[0] == 0.0


class KinematicGrippers(LeafSystem):
    """Test scene: grippers move straight to the action at ``speed`` m/s and the rope hangs as
    the analytic model says. Ports: input ``action`` (6); outputs ``rope_state`` (75),
    ``gripper_positions`` (6), ``action_done`` (1)."""

    def __init__(self, start_grippers, speed=1.0, dt=0.01):
        super().__init__()
        self._speed, self._dt = speed, dt
        self._action = self.DeclareVectorInputPort("action", 6)
        self._x = self.DeclareDiscreteState(BasicVector(np.asarray(start_grippers, float)))
        self.DeclarePeriodicDiscreteUpdateEvent(dt, 0.0, self._move)
        self.DeclareVectorOutputPort("rope_state", 75, self._calc_rope,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("gripper_positions", 6, self._calc_grippers,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("action_done", 1, self._calc_done)

    def _move(self, context, discrete_state):
        x = context.get_discrete_state(self._x).get_value().reshape(2, 3)
        target = self._action.Eval(context).reshape(2, 3)
        step = target - x
        dist = np.linalg.norm(step, axis=1, keepdims=True)
        scale = np.minimum(1.0, self._speed * self._dt / np.maximum(dist, 1e-12))
        discrete_state.get_mutable_vector(self._x).set_value((x + step * scale).reshape(6))

    def _calc_rope(self, context, output):
        x = context.get_discrete_state(self._x).get_value()
        output.SetFromVector(DYNAMICS.rope_points(x[None, :3], x[None, 3:])[0].reshape(75))

    def _calc_grippers(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._x).get_value())

    def _calc_done(self, context, output):
        x = context.get_discrete_state(self._x).get_value()
        close = np.abs(x - self._action.Eval(context)).max() < 1e-9
        output.SetAtIndex(0, 1.0 if close else 0.0)


def test_plan_execute_replan_loop_in_one_diagram():
    builder = DiagramBuilder()
    planner = builder.AddSystem(make_planner(replan_period=0.01))
    executor = builder.AddSystem(PlanExecutor(6, initial_action=START[75:], update_period=0.01,
                                              settle_time=0.0))
    scene = builder.AddSystem(KinematicGrippers(START[75:]))
    goal = builder.AddSystem(ConstantVectorSource(GOAL))
    builder.Connect(scene.GetOutputPort("rope_state"), planner.GetInputPort("rope_state"))
    builder.Connect(scene.GetOutputPort("gripper_positions"),
                    planner.GetInputPort("gripper_positions"))
    builder.Connect(goal.get_output_port(), planner.GetInputPort("goal"))
    builder.Connect(planner.GetOutputPort("plan"), executor.GetInputPort("plan"))
    builder.Connect(executor.GetOutputPort("action"), scene.GetInputPort("action"))
    builder.Connect(scene.GetOutputPort("action_done"), executor.GetInputPort("action_done"))
    builder.Connect(executor.GetOutputPort("plan_done"), planner.GetInputPort("plan_request"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    root = simulator.get_mutable_context()
    planner_context = planner.GetMyContextFromRoot(root)
    scene_context = scene.GetMyContextFromRoot(root)
    # The first update sees plan_done high (nothing to execute) and plans.
    simulator.AdvanceTo(0.015)
    first = planner.GetOutputPort("plan").Eval(planner_context)
    assert first.serial == 1 and first.num_actions > 0 and first.reached_goal
    executor_context = executor.GetMyContextFromRoot(root)
    # The executor advances at most once per update period, so sampling once per period sees
    # every action.
    commanded = [executor.GetOutputPort("action").Eval(executor_context).copy()]
    t = 0.015
    while t < 5.0:
        t += 0.01
        simulator.AdvanceTo(t)
        a = executor.GetOutputPort("action").Eval(executor_context).copy()
        if not commanded or not np.array_equal(commanded[-1], a):
            commanded.append(a)
        if planner.GetOutputPort("plan").Eval(planner_context).serial > 1:
            break
    # Every action of the first plan was executed, in order, before the planner replanned.
    np.testing.assert_array_equal(np.array(commanded[: first.num_actions]), first.actions)
    assert planner.GetOutputPort("plan").Eval(planner_context).serial == 2
    grippers = scene.GetOutputPort("gripper_positions").Eval(scene_context)
    np.testing.assert_allclose(grippers, first.actions[-1], atol=1e-9)
    rope = np.concatenate([scene.GetOutputPort("rope_state").Eval(scene_context), grippers])
    assert DOMAIN.goal_reached(rope[None], GOAL)[0]


def test_executor_defaults_hold_the_grippers_and_wait_for_the_rope_to_settle():
    # No initial_action: the executor holds what its gripper_positions input reads at
    # initialisation, and the empty plan before the first does not ask for a plan until the
    # settle time (1 s by default) has passed.
    the_plan = direct_plan(2, 1)
    executor = PlanExecutor(6)
    simulator = Simulator(executor)
    context = simulator.get_mutable_context()
    from focus_drake.planning.rrt import Plan

    executor.GetInputPort("plan").FixValue(context, Plan.empty(START, GOAL, 6))
    executor.GetInputPort("action_done").FixValue(context, [1.0])
    executor.GetInputPort("gripper_positions").FixValue(context, START[75:])
    simulator.Initialize()
    done = executor.GetOutputPort("plan_done")
    np.testing.assert_array_equal(executor.GetOutputPort("action").Eval(context), START[75:])
    assert done.Eval(context)[0] == 0.0
    simulator.AdvanceTo(0.995)
    assert done.Eval(context)[0] == 0.0
    np.testing.assert_array_equal(executor.GetOutputPort("action").Eval(context), START[75:])
    simulator.AdvanceTo(1.0)
    assert done.Eval(context)[0] == 1.0
    # A finished plan reports done only a settle time after its last action completed.
    executor.GetInputPort("plan").FixValue(context, the_plan)
    t = 1.0
    while True:
        t += 0.01
        simulator.AdvanceTo(t)
        if np.array_equal(executor.GetOutputPort("action").Eval(context), the_plan.actions[-1]):
            break
    simulator.AdvanceTo(t + 0.05)
    assert done.Eval(context)[0] == 0.0
    simulator.AdvanceTo(t + 1.1)
    assert done.Eval(context)[0] == 1.0
    # Neither initial_action nor gripper_positions: a clear error, not a drive to the origin.
    bare = PlanExecutor(6)
    sim = Simulator(bare)
    bare.GetInputPort("plan").FixValue(sim.get_mutable_context(), Plan.empty(START, GOAL, 6))
    bare.GetInputPort("action_done").FixValue(sim.get_mutable_context(), [1.0])
    with pytest.raises(RuntimeError, match="gripper_positions"):
        sim.Initialize()


def test_planner_system_assembles_other_layouts():
    water = get_domain("water")

    class ContainerKinematics:
        def predict(self, states, actions):
            nxt = np.array(states, dtype=float)
            nxt[:, [0, 1, 3]] = actions
            return nxt

    def sample_actions(state, k, rng):
        return state[[0, 1, 3]] + rng.uniform(-0.05, 0.05, (k, 3)), np.ones(k, dtype=int)

    planner = RRTPlannerSystem(water, ContainerKinematics(), None, None, sample_actions,
                               PlannerConfig(max_extensions=3, smoothing_tries=0), goal_size=2,
                               state_port_name="object_state",
                               gripper_port_name="container_pose")
    assert planner.GetInputPort("object_state").size() == 6
    assert planner.GetInputPort("container_pose").size() == 3
    context = planner.CreateDefaultContext()
    state = np.array([-0.3, 0.1, 0.2, 0.4, 0.2, 0.0, 0.0, 1.0, 0.0])
    planner.GetInputPort("object_state").FixValue(context, state[[2, 4, 5, 6, 7, 8]])
    planner.GetInputPort("container_pose").FixValue(context, state[[0, 1, 3]])
    planner.GetInputPort("goal").FixValue(context, [0.75, 0.02])
    result = planner.plan_now(context)
    np.testing.assert_array_equal(result.states[0], state)
    np.testing.assert_array_equal(result.tree_states[0], state)
    assert result.stats.extensions == 3
