"""An attempt whose plan has no action (issue 25, item 7): the original's random recovery action,
or (the rule before) a used-up attempt; and the plan records' random-accept counts. A pure-numpy
stand-in environment (the analytic rope) keeps this fast and free of Drake."""

from dataclasses import dataclass

import numpy as np
import pytest

from focus_drake.domains.base import get_domain
from focus_drake.rope.analytic import AnalyticRopeDynamics, rope_start_state
from focus_drake.rope.planning import make_rope_feasibility
from focus_drake.planning.problem import PlanningProblem
from focus_drake.planning.sampling import make_displacement_sampler
from focus_drake.runs.online.config import OnlineConfig
from focus_drake.runs.online.episode import Models, recovery_plan, run_episode

DOMAIN = get_domain("rope")
ROPE = AnalyticRopeDynamics()
START = rope_start_state(ROPE)
FEASIBLE = make_rope_feasibility([-0.8, -0.8, 0.3], [0.8, 0.8, 1.4], 0.78)
PROBLEM = PlanningProblem(feasible=FEASIBLE, sample_actions=make_displacement_sampler(DOMAIN))


@dataclass
class Task:
    name: str
    goal: np.ndarray


@dataclass
class Transition:
    action: np.ndarray
    next_state: np.ndarray
    feasible: bool = True
    contact: bool = False


class AnalyticEnv:
    """The analytic rope as the 'real' environment: reset to the start, step = the model."""

    domain = DOMAIN

    def __init__(self):
        self.state = START.copy()
        self.steps = 0

    def reset_to_task(self, task):
        self.state = START.copy()
        return self.state.copy()

    def step(self, action):
        self.steps += 1
        self.state = ROPE.predict(self.state[None], np.asarray(action, float)[None])[0]
        return Transition(action=np.asarray(action, float), next_state=self.state.copy())


class RejectAll:
    def predict_error(self, states, actions, next_states):
        return np.full(len(states), np.inf)


TASK = Task("unreachable", np.array([0.0, 0.0, 2.5]))  # above the workspace: never reached


def _episode(empty_plan, **overrides):
    """Every plan of this episode adds no edge (the MDE rejects all, no random accepts)."""
    cfg = OnlineConfig(pretrained="analytic", empty_plan=empty_plan, attempts_per_episode=3,
                       planner_random_accepts=False, planner_max_extensions=64,
                       planner_not_progressing_extensions=32, d_max=0.05, **overrides)
    env = AnalyticEnv()
    plans = []
    traj, metrics = run_episode(env, Models(ROPE, RejectAll()), TASK, np.random.default_rng(0), cfg,
                                PROBLEM, on_plan=lambda p, _s: plans.append(p))
    return env, traj, metrics, plans


def test_a_plan_without_actions_executes_one_random_feasible_action_by_default():
    assert OnlineConfig().empty_plan == "recovery"
    env, traj, metrics, plans = _episode("recovery")
    assert all(p.num_actions == 0 and p.stats.stop_reason == "not_progressing" for p in plans)
    # 3 attempts, each a recovery action: 3 transitions collected
    assert metrics["plans"] == 3 and metrics["transitions"] == 3 and env.steps == 3
    assert [r["recovery"] for r in metrics["plan_records"]] == [True, True, True]
    assert list(traj["attempt"]) == [0, 1, 2]
    # each recovery action was feasible under the model, and what it predicted is recorded
    for t in range(3):
        x, u = traj["states"][t][None], traj["actions"][t][None]
        assert FEASIBLE(x, u, ROPE.predict(x, u))[0]
        np.testing.assert_allclose(traj["planned_next"][t], ROPE.predict(x, u)[0])


def test_the_rule_before_issue_25_uses_the_attempt_up_and_collects_nothing():
    env, traj, metrics, _ = _episode("use_attempt")
    assert metrics["plans"] == 3 and metrics["transitions"] == 0 and env.steps == 0
    assert [r["recovery"] for r in metrics["plan_records"]] == [False, False, False]


def test_no_feasible_recovery_action_collects_nothing():
    nowhere = PlanningProblem(feasible=lambda x, u, xn: np.zeros(len(x), dtype=bool),
                              sample_actions=PROBLEM.sample_actions)
    assert recovery_plan(START, ROPE, nowhere, DOMAIN, np.random.default_rng(0), 8) is None
    p = recovery_plan(START, ROPE, PROBLEM, DOMAIN, np.random.default_rng(0), 8)
    assert p.num_actions == 1 and p.random_accepted.all()
    np.testing.assert_allclose(p.states[1], ROPE.predict(START[None], p.actions)[0])


def test_plan_records_count_random_accept_nodes():
    cfg = OnlineConfig(pretrained="analytic", attempts_per_episode=1, planner_max_extensions=400,
                       planner_num_candidates=2, planner_smoothing_tries=0, d_max=0.05)
    from focus_drake.planning.rrt import PlannerConfig

    assert cfg.planner_random_accepts and PlannerConfig().random_accept_prob == 0.01
    counts = []
    for seed in range(4):
        _, _, metrics, plans = _episode_with(cfg, seed)
        (record,) = metrics["plan_records"]
        assert record["random_accepts"] == plans[0].stats.random_accepts
        assert record["accepted_extensions"] == plans[0].stats.accepted_extensions
        counts.append(record["random_accepts"])
    # only random accepts grow a tree here: every accepted extension is one
    assert sum(counts) > 0


def _episode_with(cfg, seed):
    env = AnalyticEnv()
    plans = []
    traj, metrics = run_episode(env, Models(ROPE, RejectAll()), TASK, np.random.default_rng(seed), cfg,
                                PROBLEM, on_plan=lambda p, _s: plans.append(p))
    return env, traj, metrics, plans


@pytest.mark.parametrize("field, value", [("empty_plan", "skip"),
                                          ("planner_not_progressing", "sometimes"),
                                          ("planner_closest_node", "start"),
                                          ("planner_not_progressing_extensions", 0)])
def test_bad_settings_name_the_field(field, value):
    from focus_drake.errors import UserError

    with pytest.raises(UserError, match=f"OnlineConfig.{field}"):
        OnlineConfig(pretrained="source_rope", **{field: value}).validate()


def test_run_folders_from_before_issue_25_keep_their_rules():
    old = OnlineConfig.from_dict({"pretrained": "source_rope", "planner_time_limit_s": 5.0})
    assert (old.planner_not_progressing, old.planner_closest_node, old.empty_plan) == (
        "in_a_row", "with_root", "use_attempt")
    new = OnlineConfig()
    assert (new.planner_not_progressing, new.planner_closest_node, new.empty_plan) == (
        "first_extensions", "tree", "recovery")
