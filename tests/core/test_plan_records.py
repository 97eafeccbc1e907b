"""Plan records (plans/plans_NNNNNN.npz) round-trip what a replay draws."""

import numpy as np

from focus_drake.domains.base import get_domain
from focus_drake.runs.plan_records import load_episode_plans, save_episode_plans
from focus_drake.rope.analytic import AnalyticRopeDynamics, rope_start_state
from focus_drake.rope.planning import make_rope_feasibility
from focus_drake.planning.rrt import Plan, PlannerConfig, plan
from focus_drake.planning.sampling import make_displacement_sampler


def test_round_trip_of_real_plans_and_an_empty_one(tmp_path):
    domain = get_domain("rope")
    dynamics = AnalyticRopeDynamics()
    start = rope_start_state(dynamics)
    goal = start[:75].reshape(25, 3)[12] + [0.15, 0.1, 0.1]
    feasible = make_rope_feasibility([-0.8, -0.8, 0.3], [0.8, 0.8, 1.4], 0.78)
    plans = [plan(start, goal, dynamics, None, feasible, make_displacement_sampler(domain), domain,
                  PlannerConfig(max_extensions=30, smoothing_tries=0), np.random.default_rng(k))
             for k in range(2)]
    plans.insert(1, Plan.empty(start, goal, 6))
    path = save_episode_plans(tmp_path, 4, plans, domain)
    assert path.name == "plans_000004.npz"
    back = load_episode_plans(path)
    assert len(back) == 3 and back[1]["actions"].shape == (0, 6) and len(back[1]["tree_points"]) == 0
    for original, record in ((plans[0], back[0]), (plans[2], back[2])):
        np.testing.assert_array_equal(record["actions"], original.actions)
        np.testing.assert_array_equal(record["states"], original.states)
        np.testing.assert_array_equal(record["tree_parents"], original.tree_parents)
        np.testing.assert_allclose(record["tree_points"], domain.reference_point(original.tree_states))
        assert record["reached_goal"] == original.reached_goal
        # No MDE: the edges carry no error (drawn grey).
        assert record["tree_errors"].shape == (len(original.tree_states),)
        assert np.isnan(record["tree_errors"]).all()
