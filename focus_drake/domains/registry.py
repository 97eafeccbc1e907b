"""Scenario -> loader and environment, by the scenario's ``domain:`` field.

``collect``, ``online``, the command-line checks and the verbs come here to turn a scenario (a
path, a shipped name or a loaded scenario) into an environment. Which loader and environment
class a domain has is the domain table's (:mod:`focus_drake.domains.table`: ``scenario_loader``
and ``environment``, imported on first use), not this module's: a new domain needs no edit here.

=========  ========================================================  ==============================================
domain     scenario loader                                           environment
=========  ========================================================  ==============================================
rope       :func:`focus_drake.rope.scenario.load_scenario`           :class:`focus_drake.rope.env.RopeEnvironment`
water      :func:`focus_drake.water.scenario.load_watering_scenario`  :class:`focus_drake.water.env.WaterEnvironment`
=========  ========================================================  ==============================================
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from focus_drake.domains.table import domain_piece
from focus_drake.checks.scenarios import check_not_a_shipped_block, domain_of, parse_mapping, read_scenario_text

if TYPE_CHECKING:  # annotations only
    from pydrake.geometry import Meshcat


def load_any_scenario(spec, text: str | None = None):
    """The scenario (rope ``Scenario``, ``WateringScenario``, ...) of the domain the file's
    ``domain`` field names (``spec``: a path or a shipped name; with ``text``, ``spec`` only
    names it in errors). An unknown domain is a ScenarioError naming the file and the field."""
    if text is None:
        path, text = read_scenario_text(spec)
        source = str(path)
        check_not_a_shipped_block(path, source)
    else:
        path, source = spec, str(spec)
    domain = domain_of(parse_mapping(text, source), source)
    return domain_piece(domain, "scenario_loader")(path, text=text)


def environment_class(domain: str):
    """The Environment subclass of a domain ("rope", "water"); unknown:
    ``UnknownDomainError`` (a KeyError) naming the known ones."""
    return domain_piece(domain, "environment")


def make_environment(scenario, meshcat: Meshcat | None = None):
    """The environment a scenario describes (rope or watering), by its ``domain`` field.
    ``scenario``: a loaded scenario, a YAML path or a shipped name."""
    if isinstance(scenario, (str, Path)):
        scenario = load_any_scenario(scenario)  # ScenarioError naming the file and field
    return environment_class(getattr(scenario, "domain", "rope"))(scenario, meshcat=meshcat)


def scenario_domain_object(scenario):
    """The Domain a scenario's environment will have (its state layout and distances), without
    building the scene. ``scenario``: a loaded scenario, a YAML path or a shipped name."""
    if isinstance(scenario, (str, Path)):
        scenario = load_any_scenario(scenario)
    return environment_class(getattr(scenario, "domain", "rope")).domain_for(scenario)
