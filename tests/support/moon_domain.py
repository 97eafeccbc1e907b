"""A fake third domain, "moon", for the domain-table tests (tests/core/test_domain_table.py).

Every piece the domain table names lives here, made of plain Python (no Drake, no scene): the
Domain (registered on import, as a real domain's module does), a scenario loader, an
environment class, an episode recorder and a replay style. Each records that it was the one
called, so the tests can tell the fake domain's pieces were found.
"""

from __future__ import annotations

from types import SimpleNamespace

import yaml

from focus_drake.domains.base import Domain, register_domain
from focus_drake.replay_style import ReplayStyle

CALLS: list[str] = []


def moon_domain() -> Domain:
    return Domain(name="moon", state_dim=3, action_dim=3, state_names=("x", "y", "z"), gamma=0.1,
                  d_max=0.05, centred_position_slices=((0, 3),), reference_slice=(0, 3),
                  action_reference_indices=(0, 1, 2), distance_indices=(0, 1, 2),
                  goal_indices=(0, 1, 2))


register_domain("moon", moon_domain)


def load_moon_scenario(path, text=None):
    CALLS.append("scenario_loader")
    raw = yaml.safe_load(text if text is not None else open(path).read())
    return SimpleNamespace(domain=raw["domain"], name=raw.get("name", "moon"), source=str(path))


class MoonEnvironment:
    def __init__(self, scenario, meshcat=None):
        CALLS.append("environment")
        self.scenario, self.meshcat = scenario, meshcat
        from focus_drake.domains.base import get_domain

        self.domain = get_domain(scenario.domain)


def record_episode(env, models, task, cfg, out_html, rng=None, evaluation: bool = True) -> dict:
    CALLS.append("episode_recorder")
    return {"recorded_by": "moon", "task": task, "replay": str(out_html), "evaluation": evaluation}


class MoonReplayStyle(ReplayStyle):
    planned_name = "planned_moon"

    def __init__(self, env):
        self.env = env


def replay_style(env) -> MoonReplayStyle:
    CALLS.append("replay_style")
    return MoonReplayStyle(env)
