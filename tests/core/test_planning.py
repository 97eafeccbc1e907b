"""The batched kinodynamic RRT over an exact analytic rope model (no Drake)."""

from __future__ import annotations

import numpy as np
import pytest

from focus_drake.domains.base import get_domain
from focus_drake.rope.analytic import AnalyticRopeDynamics, SphereRegionMDE, rope_start_state
from focus_drake.rope.planning import make_rope_feasibility, rope_target_box
from focus_drake.planning.rrt import PlannerConfig, plan
from focus_drake.planning.sampling import (
    default_projection,
    make_box_target_sampler,
    make_displacement_sampler,
    per_point_max_norm,
    uniform_unit_vectors,
)
from focus_drake.planning.smoothing import rollout, shortcut_smooth

WS_LO = np.array([-0.8, -0.8, 0.3])
WS_HI = np.array([0.8, 0.8, 1.4])
MAX_GRIPPER_DISTANCE = 0.78


@pytest.fixture(scope="module")
def domain():
    return get_domain("rope")


@pytest.fixture(scope="module")
def dynamics():
    return AnalyticRopeDynamics()


@pytest.fixture(scope="module")
def start(dynamics):
    return rope_start_state(dynamics)


@pytest.fixture(scope="module")
def feasible():
    return make_rope_feasibility(WS_LO, WS_HI, MAX_GRIPPER_DISTANCE)


@pytest.fixture(scope="module")
def sampler(domain):
    return make_displacement_sampler(domain, max_displacement=0.10)


class CountingDynamics:
    """Wraps the real analytic model and records the batch size of every call."""

    def __init__(self, inner):
        self.inner = inner
        self.batch_sizes = []

    def predict(self, states, actions):
        self.batch_sizes.append(len(states))
        return self.inner.predict(states, actions)


def middle_point(state):
    return state[:75].reshape(25, 3)[12]


def check_plan_consistent(p, start, dynamics, mde, feasible, domain, d_max):
    """The plan's states are what the model predicts for its actions, every edge is feasible,
    and every edge is under d_max unless flagged as a random accept."""
    assert p.actions.shape == (p.num_actions, 6)
    assert p.states.shape == (p.num_actions + 1, 81)
    np.testing.assert_allclose(p.states[0], start)
    states, errors, ok = rollout(start, p.actions, dynamics, mde, feasible)
    np.testing.assert_allclose(states, p.states, atol=1e-12)
    assert ok.all()
    if mde is not None:
        np.testing.assert_allclose(errors, p.errors)
        assert np.all((p.errors < d_max) | p.random_accepted)
    per_step = per_point_max_norm(np.diff(p.states[:, 75:], axis=0))
    assert np.all(per_step <= 0.10 + 1e-9)


def test_analytic_rope_keeps_its_length_and_hangs(dynamics):
    left = np.array([[-0.25, 0.0, 1.0], [0.0, -0.1, 1.1], [0.2, 0.3, 0.9]])
    right = np.array([[0.25, 0.0, 1.0], [0.3, 0.2, 0.8], [0.2, 0.3, 1.3]])
    pts = dynamics.rope_points(left, right)
    lengths = np.linalg.norm(np.diff(pts, axis=1), axis=2).sum(axis=1)
    np.testing.assert_allclose(lengths, 0.8, atol=2e-3)
    np.testing.assert_allclose(pts[:, 0], left, atol=1e-12)
    np.testing.assert_allclose(pts[:, -1], right, atol=1e-12)
    # The rope sags: its lowest point is below both grippers, its middle below the chord's.
    assert np.all(pts[:, :, 2].min(axis=1) < np.minimum(left[:, 2], right[:, 2]) - 0.05)
    assert np.all(pts[:, 12, 2] < 0.5 * (left[:, 2] + right[:, 2]) - 0.1)
    # Horizontal grippers: symmetric, the middle lowest.
    assert pts[0, 12, 2] == pytest.approx(pts[0, :, 2].min())
    np.testing.assert_array_equal(dynamics.rope_points(left, right), pts)


def test_direction_sampler_is_uniform_and_bounded(domain, start, sampler):
    rng = np.random.default_rng(3)
    v = uniform_unit_vectors(rng, (20000,))
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0)
    # Uniform on the sphere: mean ~ 0 and each coordinate's second moment ~ 1/3.
    assert np.abs(v.mean(axis=0)).max() < 0.02
    np.testing.assert_allclose((v**2).mean(axis=0), 1 / 3, atol=0.01)
    actions, steps = sampler(start, 500, np.random.default_rng(0))
    assert actions.shape == (500, 6) and np.all(steps == 1)
    disp = per_point_max_norm(actions - start[75:])
    assert disp.max() <= 0.10 and disp.max() > 0.09
    again, _ = sampler(start, 500, np.random.default_rng(0))
    np.testing.assert_array_equal(actions, again)


def test_rope_feasibility_checks_each_condition(dynamics, start):
    inside_box = np.array([0.05, 0.0, 0.0])
    obstacle_center = np.array([0.0, 0.0, 1.3])
    reach_calls = []

    def point_in_obstacle(points):
        return np.linalg.norm(points - obstacle_center, axis=1) < 0.05

    def reachable(left, right):
        reach_calls.append(len(left))
        return left[:, 1] < 0.5  # the left arm cannot reach far in +y

    feasible = make_rope_feasibility(WS_LO, WS_HI, 0.6, point_in_obstacle, reachable)
    grippers = start[75:]
    actions = np.stack([
        grippers + np.tile(inside_box, 2),  # fine
        grippers + np.array([0, 0, 0.5, 0, 0, 0]),  # left above the workspace
        grippers + np.array([-0.1, 0, 0, 0.1, 0, 0]),  # 0.7 m apart: over-stretched
        np.array([-0.25, 0.0, 1.3, 0.25, 0.0, 1.0]) + np.array([0.25, 0, 0, 0, 0, 0]),  # into it
        grippers + np.array([0, 0.6, 0, 0, 0.3, 0]),  # left unreachable
    ])
    states = np.repeat(start[None], len(actions), axis=0)
    states[3, 75:78] = [-0.25, 0.0, 1.3]
    nxt = dynamics.predict(states, actions)
    np.testing.assert_array_equal(feasible(states, actions, nxt),
                                  [True, False, False, False, False])
    # Inverse kinematics runs only where the cheaper tests passed (candidates 0 and 4).
    assert reach_calls == [2]
    # A straight path through a thin obstacle is caught although both ends are free.
    states2 = start[None].copy()
    states2[0, 75:78] = [-0.1, 0.0, 1.3]
    through = np.array([[0.1, 0.0, 1.3, 0.25, 0.0, 1.0]])
    assert not feasible(states2, through, dynamics.predict(states2, through))[0]


@pytest.mark.parametrize("num_e", [1, 16])
def test_planner_reaches_free_space_goal_with_one_batched_call_per_round(
        domain, dynamics, start, feasible, sampler, num_e):
    goal = middle_point(start) + np.array([0.25, 0.3, 0.25])
    counting = CountingDynamics(dynamics)
    config = PlannerConfig(num_candidates=64, extensions_per_round=num_e, smoothing_tries=0)
    p = plan(start, goal, counting, None, feasible, sampler, domain, config, 0)
    assert p.reached_goal
    assert p.stats.stop_reason == "goal_reached"
    assert p.goal_distance < domain.goal_tolerance
    # The model is exact, so executing the actions in it ends in the goal too.
    executed, _, _ = rollout(start, p.actions, dynamics, None, feasible)
    assert domain.goal_reached(executed[-1:], goal)[0]
    check_plan_consistent(p, start, dynamics, None, feasible, domain, domain.d_max)
    # One batched call of all E x K candidates per round (E = 1: per extension).
    assert p.stats.dynamics_calls == p.stats.rounds == len(counting.batch_sizes)
    assert p.stats.extensions == num_e * p.stats.rounds
    assert set(counting.batch_sizes) == {64 * num_e}
    assert p.stats.propagations == 64 * p.stats.extensions
    assert p.stats.extensions_per_round == num_e
    # Lazy checks: feasibility only for the closest candidates, not all E x K of a round.
    assert 0 < p.stats.feasibility_checks < p.stats.propagations / 4
    # Tree bookkeeping for drawing: every parent precedes its child.
    parents = p.tree_parents
    assert parents[0] == -1 and np.all(parents[1:] < np.arange(1, len(parents)))
    assert p.tree_states.shape == (p.stats.tree_size, 81)
    assert np.isnan(p.errors).all()  # no MDE: no predicted errors


def test_multi_step_candidates_repeat_the_displacement(domain, dynamics, start, feasible):
    sampler = make_displacement_sampler(domain, max_displacement=0.05, max_steps=4)
    goal = middle_point(start) + np.array([0.3, 0.0, 0.1])
    counting = CountingDynamics(dynamics)
    p = plan(start, goal, counting, None, feasible, sampler, domain,
             PlannerConfig(num_candidates=32, extensions_per_round=2, smoothing_tries=0), 1)
    assert p.reached_goal
    check_plan_consistent(p, start, dynamics, None, feasible, domain, domain.d_max)
    # At most one call per step and round, the first step with all E x K candidates.
    assert p.stats.dynamics_calls <= 4 * p.stats.rounds
    assert max(counting.batch_sizes) == 2 * 32
    assert p.stats.tree_size > p.stats.accepted_extensions + 1  # intermediate nodes exist
    # More nodes than extensions: the preallocated tree has to grow, keeping its contents.
    small = plan(start, goal, dynamics, None, feasible, sampler, domain,
                 PlannerConfig(num_candidates=32, extensions_per_round=2, max_extensions=6,
                               smoothing_tries=0), 1)
    assert small.stats.tree_size > 7
    np.testing.assert_array_equal(small.tree_states[:7], p.tree_states[:7])
    np.testing.assert_array_equal(small.tree_parents, p.tree_parents[:small.stats.tree_size])
    # The default round size reaches the goal with multi-step candidates too.
    q = plan(start, goal, dynamics, None, feasible, sampler, domain,
             PlannerConfig(num_candidates=32, smoothing_tries=0), 1)
    assert q.reached_goal and q.stats.extensions_per_round > 1
    check_plan_consistent(q, start, dynamics, None, feasible, domain, domain.d_max)


@pytest.mark.parametrize("num_e,max_steps,staged", [(1, 1, False), (16, 1, False), (8, 3, False),
                                                    (16, 1, True), (4, 3, True)])
def test_lazy_checks_choose_what_checking_every_candidate_chooses(
        domain, dynamics, start, feasible, num_e, max_steps, staged):
    if staged:
        # A second, "expensive" feasibility stage (as the robot's inverse kinematics), which
        # the planner defers until after the MDE: the left gripper cannot go far to +y.
        calls = []

        def reachable(left, right):
            calls.append(len(left))
            return left[:, 1] < 0.3

        feasible = make_rope_feasibility(WS_LO, WS_HI, MAX_GRIPPER_DISTANCE, reachable=reachable)
        assert len(feasible.stages) == 2
    sampler = make_displacement_sampler(domain, max_displacement=0.10, max_steps=max_steps)
    goal = middle_point(start) + np.array([0.0, 0.45, 0.0])
    mde = SphereRegionMDE(center=middle_point(start) + np.array([0.0, 0.22, 0.1]), radius=0.15)
    plans = [plan(start, goal, dynamics, mde, feasible, sampler, domain,
                  PlannerConfig(d_max=domain.d_max, extensions_per_round=num_e, lazy_checks=lazy,
                                random_accept_prob=0.2, max_extensions=400), 3)
             for lazy in (False, True)]
    eager, lazy = plans
    for name in ("actions", "states", "errors", "random_accepted", "tree_states",
                 "tree_parents", "tree_errors"):
        np.testing.assert_array_equal(getattr(lazy, name), getattr(eager, name))
    assert lazy.stats.random_accepts == eager.stats.random_accepts > 0
    assert lazy.stats.mde_edges < eager.stats.mde_edges / 4
    assert lazy.stats.feasibility_checks < eager.stats.feasibility_checks / 4
    assert lazy.reached_goal
    if staged:
        assert np.all(lazy.tree_states[1:, 76] < 0.3 + 1e-9)  # the left gripper's y
        check_plan_consistent(lazy, start, dynamics, mde, feasible, domain, domain.d_max)


def test_no_edge_above_d_max_without_random_accepts(domain, dynamics, start, feasible, sampler):
    # An untrusted ball right between the start and the goal.
    goal = middle_point(start) + np.array([0.0, 0.45, 0.0])
    mde = SphereRegionMDE(center=middle_point(start) + np.array([0.0, 0.22, 0.1]), radius=0.15)
    config = PlannerConfig(d_max=domain.d_max, random_accepts=False, random_accept_prob=0.5, smoothing_tries=25)
    p = plan(start, goal, dynamics, mde, feasible, sampler, domain, config, 0,
             action_norm=per_point_max_norm)
    assert p.stats.mde_rejections > 0  # the region was in the way
    assert p.stats.random_accepts == 0
    assert np.all(p.tree_errors[1:] < domain.d_max)
    assert np.all(p.errors < domain.d_max) and not p.random_accepted.any()
    assert p.reached_goal
    check_plan_consistent(p, start, dynamics, mde, feasible, domain, domain.d_max)
    # The same problem with random accepts on lets some high-error edges in.
    p_on = plan(start, goal, dynamics, mde, feasible, sampler, domain,
                PlannerConfig(d_max=domain.d_max, random_accepts=True, random_accept_prob=0.5, smoothing_tries=0), 0)
    assert p_on.stats.random_accepts > 0
    assert np.any(p_on.tree_errors[1:] >= domain.d_max)


def test_closest_plan_when_goal_unreachable(domain, dynamics, start, feasible, sampler):
    goal = np.array([0.0, 0.0, 3.0])  # far above the workspace
    config = PlannerConfig(max_extensions=150, smoothing_tries=0)
    p = plan(start, goal, dynamics, None, feasible, sampler, domain, config, 0)
    assert not p.reached_goal
    assert p.stats.stop_reason == "max_extensions"
    assert p.stats.extensions == 150
    tree_min = domain.goal_distance(p.tree_states, goal).min()
    assert p.goal_distance == pytest.approx(tree_min, abs=1e-12)
    assert p.num_actions > 0
    start_distance = domain.goal_distance(start[None], goal)[0]
    assert p.goal_distance < start_distance - 0.2
    check_plan_consistent(p, start, dynamics, None, feasible, domain, domain.d_max)
    # Smoothing never ends farther from the goal than the closest node.
    smoothed = plan(start, goal, dynamics, None, feasible, sampler, domain,
                    PlannerConfig(max_extensions=150), 0)
    assert smoothed.goal_distance <= tree_min + 1e-12


def test_not_progressing_stops_the_planner(domain, dynamics, start, sampler):
    # Every transition is infeasible: a workspace the grippers are already outside of.
    feasible = make_rope_feasibility([2.0, 2.0, 2.0], [3.0, 3.0, 3.0], MAX_GRIPPER_DISTANCE)
    config = PlannerConfig(not_progressing_extensions=20)
    p = plan(start, np.zeros(3), dynamics, None, feasible, sampler, domain, config, 0)
    assert p.stats.stop_reason == "not_progressing"
    assert p.stats.extensions == 20 and p.stats.tree_size == 1
    assert p.num_actions == 0 and not p.reached_goal


def test_same_seed_same_plan(domain, dynamics, start, feasible, sampler):
    goal = middle_point(start) + np.array([-0.2, 0.3, 0.2])
    mde = SphereRegionMDE(center=middle_point(start) + np.array([-0.1, 0.15, 0.1]), radius=0.1)
    lo, hi = rope_target_box(WS_LO, WS_HI)
    kwargs = dict(sample_target=make_box_target_sampler(lo, hi), action_norm=per_point_max_norm)
    a = plan(start, goal, dynamics, mde, feasible, sampler, domain, PlannerConfig(d_max=domain.d_max), 7, **kwargs)
    b = plan(start, goal, dynamics, mde, feasible, sampler, domain, PlannerConfig(d_max=domain.d_max),
             np.random.default_rng(7), **kwargs)
    c = plan(start, goal, dynamics, mde, feasible, sampler, domain, PlannerConfig(d_max=domain.d_max), 8, **kwargs)
    np.testing.assert_array_equal(a.actions, b.actions)
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.tree_states, b.tree_states)
    np.testing.assert_array_equal(a.tree_parents, b.tree_parents)
    assert a.stats.extensions == b.stats.extensions
    assert (a.tree_states.shape != c.tree_states.shape
            or not np.array_equal(a.tree_states, c.tree_states))


def test_smoothing_never_longer_or_invalid(domain, dynamics, start, feasible, sampler):
    mde = SphereRegionMDE(center=middle_point(start) + np.array([0.2, 0.0, 0.25]), radius=0.12)
    rng = np.random.default_rng(11)
    shortened = 0
    for k in range(6):
        goal = middle_point(start) + np.array([0.3, 0.25 * (k - 2.5) / 2.5, 0.15])
        raw = plan(start, goal, dynamics, mde, feasible, sampler, domain,
                   PlannerConfig(d_max=domain.d_max, smoothing_tries=0), k)
        smooth = plan(start, goal, dynamics, mde, feasible, sampler, domain,
                      PlannerConfig(d_max=domain.d_max, smoothing_tries=25), k, action_norm=per_point_max_norm)
        # Smoothing runs after tree growth on the same stream: the raw path is the same.
        np.testing.assert_array_equal(raw.tree_states, smooth.tree_states)
        assert smooth.stats.unsmoothed_length == raw.num_actions
        assert smooth.num_actions <= raw.num_actions
        assert smooth.reached_goal or not raw.reached_goal
        if not raw.reached_goal:
            assert smooth.goal_distance <= raw.goal_distance + 1e-12
        check_plan_consistent(smooth, start, dynamics, mde, feasible, domain, domain.d_max)
        shortened += smooth.num_actions < raw.num_actions
    assert shortened > 0

    # A deliberately wasteful path (out and back, then to the goal) gets shortened.
    grippers = start[75:]
    detour = [grippers + np.tile([0.0, 0.08 * s, 0.0], 2) for s in (1, 2, 3, 2, 1, 0)]
    detour += [grippers + np.tile([0.08 * s, 0.0, 0.0], 2) for s in (1, 2, 3)]
    actions = np.array(detour)
    mde = SphereRegionMDE(center=middle_point(start) + np.array([0.0, -0.3, 0.0]), radius=0.1)
    states, errors, ok = rollout(start, actions, dynamics, mde, feasible)
    assert ok.all() and np.all(errors < domain.d_max)
    goal = middle_point(states[-1])
    out = shortcut_smooth(states, actions, errors, np.zeros(len(actions), bool), goal, dynamics,
                          mde, feasible, domain, d_max=domain.d_max, tries=25, max_step=0.10,
                          rng=rng, action_norm=per_point_max_norm)
    assert out.shortcuts > 0 and len(out.actions) < len(actions)
    assert domain.goal_reached(out.states[-1:], goal)[0]
    re_states, re_errors, re_ok = rollout(start, out.actions, dynamics, mde, feasible)
    np.testing.assert_allclose(re_states, out.states)
    assert re_ok.all() and np.all(re_errors < domain.d_max)


def test_default_projection_is_centroid_and_grippers(domain, start):
    proj = default_projection(domain)(start[None])
    np.testing.assert_allclose(proj[0, :3], start[:75].reshape(25, 3).mean(axis=0))
    np.testing.assert_allclose(proj[0, 3:], start[75:])


def test_bad_inputs_name_the_field(domain, dynamics, start, feasible, sampler):
    with pytest.raises(ValueError, match="num_candidates"):
        plan(start, np.zeros(3), dynamics, None, feasible, sampler, domain,
             PlannerConfig(num_candidates=0), 0)
    with pytest.raises(ValueError, match="start_state"):
        plan(start[:10], np.zeros(3), dynamics, None, feasible, sampler, domain, None, 0)
    with pytest.raises(ValueError, match="workspace_upper"):
        make_rope_feasibility(WS_HI, WS_LO, 0.7)


def test_planning_core_imports_no_drake():
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import focus_drake.planning.rrt, focus_drake.planning.sampling\n"
        "import focus_drake.planning.smoothing, focus_drake.rope.planning\n"
        "import focus_drake.rope.analytic\n"
        "bad = [m for m in sys.modules if m.split('.')[0] == 'pydrake']\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


class PouringKinematics:
    """Exact kinematics for the watering layout: the container goes to the action's (x, y,
    angle); tilted past 1.5 rad over the target container it pours 60% of what it still holds
    into it. Only here to show that the planner core knows no rope."""

    def predict(self, states, actions):
        nxt = np.array(states, dtype=float)
        nxt[:, [0, 1, 3]] = actions
        over = np.linalg.norm(nxt[:, 0:2] - nxt[:, 4:6], axis=1) < 0.05
        pouring = over & (nxt[:, 3] > 1.5)
        poured = np.where(pouring, 0.6 * nxt[:, 7], 0.0)
        nxt[:, 7] -= poured
        nxt[:, 8] += poured
        return nxt


def test_planner_core_is_generic_over_domains():
    water = get_domain("water")
    start = np.array([-0.3, 0.0, 0.2, 0.0, 0.2, 0.0, 0.0, 1.0, 0.0])
    step = np.array([0.1, 0.1, 0.6])

    def sample_actions(state, k, rng):
        deltas = rng.uniform(-step, step, size=(k, 3))
        return state[[0, 1, 3]] + deltas, np.ones(k, dtype=int)

    def feasible(states, actions, next_states):
        return (np.abs(actions[:, 2]) <= 2.5) & (np.abs(actions[:, :2]) <= 0.5).all(axis=1)

    p = plan(start, None, PouringKinematics(), None, feasible, sample_actions, water,
             PlannerConfig(goal_bias=0.2), 0)
    assert p.reached_goal and p.goal is None
    assert water.goal_reached(p.states[-1:], None)[0]
    assert p.actions.shape[1] == 3 and p.states.shape[1] == 9
    np.testing.assert_allclose(np.abs(np.diff(p.states[:, [0, 1, 3]], axis=0)).max(axis=0)
                               <= step + 1e-9, True)


def test_plan_round_trips_through_npz(tmp_path, domain, dynamics, start, feasible, sampler):
    from focus_drake.planning.rrt import Plan

    goal = middle_point(start) + np.array([0.2, 0.0, 0.2])
    p = plan(start, goal, dynamics, SphereRegionMDE([5, 5, 5], 0.1), feasible, sampler, domain,
             PlannerConfig(d_max=domain.d_max), 4)
    p.save(tmp_path / "plan.npz")
    q = Plan.load(tmp_path / "plan.npz")
    for name in Plan._ARRAYS + ("goal",):
        np.testing.assert_array_equal(getattr(q, name), getattr(p, name))
    assert q.stats == p.stats and q.reached_goal == p.reached_goal
    assert q.goal_distance == p.goal_distance
    np.savez(tmp_path / "other.npz", actions=np.zeros((1, 6)))
    with pytest.raises(ValueError, match="meta_json"):
        Plan.load(tmp_path / "other.npz")


def test_planner_benchmark_without_a_model_is_one_line(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "benchmarks" / "planner_speed.py"
    out = subprocess.run([sys.executable, str(script), "--model", str(tmp_path / "none.pt")],
                         capture_output=True, text=True)
    assert out.returncode == 2
    assert out.stdout == "" and out.stderr.count("\n") == 1 and "none.pt" in out.stderr
