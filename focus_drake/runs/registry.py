"""Scenario -> loader and environment, by the scenario's ``domain:`` field.

The one place that knows every domain's scenario loader and environment class. The domains'
own modules never import this one, so there is no import cycle: ``collect``, ``online``, the
command-line checks and the verbs come here to turn a scenario (a path, a shipped name or a
loaded scenario) into an environment.

=========  ========================================================  ==============================================
domain     scenario loader                                           environment
=========  ========================================================  ==============================================
rope       :func:`focus_drake.rope.scenario.load_scenario`           :class:`focus_drake.rope.env.RopeEnvironment`
water      :func:`focus_drake.water.scenario.load_watering_scenario`  :class:`focus_drake.water.env.WaterEnvironment`
=========  ========================================================  ==============================================
"""

from __future__ import annotations

from pathlib import Path

from focus_drake.scenario_checks import domain_of, parse_mapping, read_scenario_text


def load_any_scenario(spec, text: str | None = None):
    """A rope ``Scenario`` or a ``WateringScenario``, by the file's ``domain`` field (``spec``: a
    path or a shipped name; with ``text``, ``spec`` only names it in errors)."""
    if text is None:
        path, text = read_scenario_text(spec)
        source = str(path)
    else:
        path, source = spec, str(spec)
    domain = domain_of(parse_mapping(text, source), source)
    if domain == "water":
        from focus_drake.water.scenario import load_watering_scenario

        return load_watering_scenario(path, text=text)
    from focus_drake.rope.scenario import load_scenario

    return load_scenario(path, text=text)


def environment_class(domain: str):
    """The Environment subclass of a domain ("rope", "water")."""
    if domain == "water":
        from focus_drake.water.env import WaterEnvironment

        return WaterEnvironment
    if domain == "rope":
        from focus_drake.rope.env import RopeEnvironment

        return RopeEnvironment
    raise KeyError(f"unknown domain {domain!r}; known: rope, water")


def make_environment(scenario, meshcat=None):
    """The environment a scenario describes (rope or watering), by its ``domain`` field.
    ``scenario``: a loaded scenario, a YAML path or a shipped name."""
    if isinstance(scenario, (str, Path)):
        scenario = load_any_scenario(scenario)  # ScenarioError naming the file and field
    return environment_class(getattr(scenario, "domain", "rope"))(scenario, meshcat=meshcat)
