"""The planner's "not progressing" rule, its closest-node rule and its random accepts (issue 25),
over the exact analytic rope model (no Drake)."""

import numpy as np
import pytest

from focus_drake.domains.base import get_domain
from focus_drake.rope.analytic import AnalyticRopeDynamics, rope_start_state
from focus_drake.rope.planning import make_rope_feasibility
from focus_drake.planning.rrt import PlannerConfig, plan
from focus_drake.planning.sampling import make_displacement_sampler
from repo_scripts import load_script  # tests/support

DOMAIN = get_domain("rope")
DYNAMICS = AnalyticRopeDynamics()
START = rope_start_state(DYNAMICS)
FEASIBLE = make_rope_feasibility([-0.8, -0.8, 0.3], [0.8, 0.8, 1.4], 0.78)
SAMPLER = make_displacement_sampler(DOMAIN, max_displacement=0.10)
# A goal the rope cannot reach (1 m above the workspace): growth ends by the stop rules only.
FAR_GOAL = np.array([0.0, 0.0, 2.5])


class RejectAll:
    """An MDE that trusts no edge: only random accepts can add nodes."""

    def predict_error(self, states, actions, next_states):
        return np.full(len(states), np.inf)


class TrustsOnlyItsFirstCall:
    """An MDE that trusts every edge of its first call and none afterwards: the first round adds
    its edges, every later extension is rejected."""

    def __init__(self):
        self.calls = 0

    def predict_error(self, states, actions, next_states):
        self.calls += 1
        return np.full(len(states), 0.0 if self.calls == 1 else np.inf)


class RigidRope:
    """A cheap stand-in model: the grippers go to the action and the rope moves with their mean
    displacement (the random-accept count does not depend on the model, only on the draws)."""

    def predict(self, states, actions):
        states, actions = np.asarray(states, float), np.asarray(actions, float)
        shift = (actions - states[:, 75:81]).reshape(-1, 2, 3).mean(axis=1)
        rope = states[:, :75].reshape(-1, 25, 3) + shift[:, None, :]
        return np.concatenate([rope.reshape(-1, 75), actions], axis=1)


def _plan(mde, config, seed=0, goal=FAR_GOAL, feasible=FEASIBLE, dynamics=DYNAMICS):
    return plan(START, goal, dynamics, mde, feasible, SAMPLER, DOMAIN, config, seed)


def test_the_original_rule_grows_on_after_one_accepted_extension():
    """Default (the original's): after the first round added edges, 400 rejected extensions do
    not stop the planner; it uses its whole extension budget. The rule before issue 25 stopped
    after 128 rejections in a row."""
    config = PlannerConfig(max_extensions=400, random_accepts=False, smoothing_tries=0, d_max=0.05)
    assert config.not_progressing == "first_extensions" and config.not_progressing_extensions == 128
    p = _plan(TrustsOnlyItsFirstCall(), config)
    assert p.stats.accepted_extensions >= 1 and p.stats.tree_size > 1
    assert p.stats.stop_reason == "max_extensions" and p.stats.extensions == 400

    old = _plan(TrustsOnlyItsFirstCall(), PlannerConfig(
        max_extensions=400, random_accepts=False, smoothing_tries=0, d_max=0.05,
        not_progressing="in_a_row"))
    assert old.stats.stop_reason == "not_progressing"
    # the first round's 16 extensions, then exactly 128 rejected ones in a row
    assert 128 < old.stats.extensions <= 16 + 128


@pytest.mark.parametrize("rule", ["first_extensions", "in_a_row"])
def test_first_extensions_all_rejected_stop_at_exactly_the_limit(rule):
    config = PlannerConfig(not_progressing=rule, not_progressing_extensions=40, random_accepts=False,
                           d_max=0.05)
    p = _plan(RejectAll(), config)
    assert p.stats.stop_reason == "not_progressing" and p.stats.extensions == 40
    assert p.stats.tree_size == 1 and p.num_actions == 0


def _expected_random_accepts(prob, limit, budget, rule):
    """The exact mean number of random-accept nodes per plan for an MDE that rejects every
    edge (every random-accepted extension finds a feasible candidate)."""
    q = 1.0 - prob
    if rule == "in_a_row":
        # accepts until `limit` rejections in a row: geometric, ignoring the budget (tiny here)
        return (1 - q ** limit) / q ** limit
    # P(first accept at extension t) = q^(t-1) p for t <= limit; then Binomial(budget - t, p)
    t = np.arange(1, limit + 1)
    return float(np.sum(q ** (t - 1) * prob * (1 + (budget - t) * prob)))


def test_random_accept_nodes_per_plan_with_an_mde_that_rejects_everything():
    """About 12 random-accept nodes per plan under the original's rule (the issue's count for the
    original), about 2.6 under the rule before issue 25."""
    means = {}
    for rule in ("first_extensions", "in_a_row"):
        config = PlannerConfig(not_progressing=rule, num_candidates=1, extensions_per_round=64,
                               smoothing_tries=0, d_max=0.05)
        counts = [_plan(RejectAll(), config, seed=s, dynamics=RigidRope()).stats.random_accepts
                  for s in range(40)]
        means[rule] = float(np.mean(counts))
        expected = _expected_random_accepts(0.01, 128, 1600, rule)
        # within 3.5 standard errors of the exact mean
        sem = np.std(counts, ddof=1) / np.sqrt(len(counts))
        assert abs(means[rule] - expected) < 3.5 * sem + 0.3, (rule, means[rule], expected)
    assert _expected_random_accepts(0.01, 128, 1600, "first_extensions") == pytest.approx(11.9, abs=0.1)
    assert _expected_random_accepts(0.01, 128, 1600, "in_a_row") == pytest.approx(2.6, abs=0.05)
    assert means["first_extensions"] > 2.5 * means["in_a_row"]


def test_a_plan_that_misses_the_goal_ends_at_the_closest_added_node():
    """When every feasible edge moves the rope away from the goal, the original's approximate
    solution (OMPL never counts the start) is still a plan; the rule before issue 25 counted the
    start and returned no action."""
    goal = START[:75].reshape(25, 3)[12] + np.array([0.0, 0.0, -0.2])
    start_distance = float(DOMAIN.goal_distance(START[None], goal)[0])

    def away_from_goal(states, actions, next_states):
        ok = np.asarray(FEASIBLE(states, actions, next_states), dtype=bool)
        return ok & (np.asarray(DOMAIN.goal_distance(next_states, goal)) > start_distance)

    config = PlannerConfig(max_extensions=64, smoothing_tries=0)
    p = _plan(None, config, goal=goal, feasible=away_from_goal)
    assert p.stats.tree_size > 1 and p.num_actions >= 1 and not p.reached_goal
    tree_distance = DOMAIN.goal_distance(p.tree_states[1:], goal)
    assert p.goal_distance == pytest.approx(float(np.min(tree_distance)))
    assert p.goal_distance > start_distance

    old = _plan(None, PlannerConfig(max_extensions=64, smoothing_tries=0, closest_node="with_root"),
                goal=goal, feasible=away_from_goal)
    assert old.stats.tree_size > 1 and old.num_actions == 0


@pytest.mark.parametrize("field, value", [("not_progressing", "forever"),
                                          ("not_progressing_extensions", 0),
                                          ("closest_node", "start")])
def test_bad_stop_rule_settings_name_the_field(field, value):
    with pytest.raises(ValueError, match=f"PlannerConfig: invalid {field}="):
        PlannerConfig(**{field: value}).validate()


class CountingRigidRope(RigidRope):
    def __init__(self):
        self.batch_sizes = []

    def predict(self, states, actions):
        self.batch_sizes.append(len(states))
        return super().predict(states, actions)


def test_random_target_candidates_one_is_the_originals_single_random_control():
    """The original applied one random control per extension and steered only toward the goal:
    with random_target_candidates=1 only goal-biased extensions propagate all K candidates.
    The default (None) keeps all K for every extension."""
    assert PlannerConfig().random_target_candidates is None
    counting = CountingRigidRope()
    config = PlannerConfig(num_candidates=8, random_target_candidates=1, max_extensions=320,
                           random_accepts=False, smoothing_tries=0, goal_bias=0.2)
    p = _plan(None, config, dynamics=counting)
    assert p.stats.extensions == 320 and p.stats.rounds == 20
    # per round: 16 extensions, g of them goal-biased with 8 candidates, the rest with 1
    goal_biased = [(b - 16) / 7 for b in counting.batch_sizes]
    assert all(g == int(g) and 0 <= g <= 16 for g in goal_biased)
    assert 0 < sum(goal_biased) < 320 and p.stats.propagations == sum(counting.batch_sizes)
    # all K for every extension (the default): 16 x 8 per round
    every = CountingRigidRope()
    _plan(None, PlannerConfig(num_candidates=8, max_extensions=320, random_accepts=False,
                              smoothing_tries=0, goal_bias=0.2), dynamics=every)
    assert set(every.batch_sizes) == {128}


def test_the_stop_rule_benchmark_reads_its_run_specs():
    bench = load_script("benchmarks/planner_stop_rule.py")
    assert bench.parse_spec("old:mde=focus_it7,rule=in_a_row,time_limit=5,candidates=1") == (
        "old", {"mde": "focus_it7", "rule": "in_a_row", "time_limit": 5.0, "candidates": 1})
    with pytest.raises(SystemExit, match="unknown key 'budget'"):
        bench.parse_spec("x:budget=3")
    assert np.isinf(bench.RejectAll().predict_error(np.zeros((3, 81)), None, None)).all()
