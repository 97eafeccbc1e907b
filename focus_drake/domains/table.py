"""The domain table: for each domain name, where each of its pieces lives.

The one place that knows every domain. Everything that needs a domain's scenario loader, its
environment, its episode recorder or its replay drawing (the command line, the online loop,
``focus-drake plan --record`` and ``view --run``, the checks of a scenario's ``domain:`` field)
looks the piece up here by the domain's name. The entries are strings (``"module"`` or
``"module:attribute"``) resolved with :mod:`importlib` on first use, so this module imports
nothing of the package: importing it (or :mod:`focus_drake.domains`, or :mod:`focus_drake.runs`)
imports no domain and no Drake, a domain that is never asked for is never imported, and the
learning and planning cores stay free of Drake.

=================  ======================================================================
piece              what it is
=================  ======================================================================
domain             module that defines the :class:`~focus_drake.domains.base.Domain` and
                   registers it (``register_domain``) on import; :func:`get_domain` imports it
scenario_loader    ``load(path, text=None) -> scenario`` (the file's ``domain:`` field picks it)
environment        the Environment class, ``Env(scenario, meshcat=None)``
episode_recorder   ``record_episode(env, models, task, cfg, out_html, rng=None, evaluation=True)
                   -> metrics`` (``focus-drake plan --record``, the demo); rope and water use
                   the generic one, :func:`focus_drake.runs.episode_replay.record_episode`,
                   which draws in the domain's ``replay_style``
replay_style       ``replay_style(env) -> ReplayStyle``: how a replay draws the domain's
                   episodes (:mod:`focus_drake.runs.episode_replay`; ``focus-drake view --run``)
pretrained         the name of the domain's shipped source model (``models/pretrained/NAME.pt``)
station            ``"module:function"`` of the domain's station builder
                   (``MakeRopeStation``), named (not imported) by the one-line refusal of a
                   scenario given to another domain's loader; optional
=================  ======================================================================

A new domain is one entry here (plus its package; its run defaults live in
``focus_drake/<domain>/configs/``): nothing in :mod:`focus_drake.runs` or the verbs changes. A
plug-in or a test may also add an entry at run time (``DOMAIN_TABLE[name] = DomainEntry(...)``).
A name that is not in the table is :class:`~focus_drake.errors.UnknownDomainError`, one line:
``unknown domain 'moon'; known: rope, water``.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, fields

from focus_drake.errors import UnknownDomainError


@dataclass(frozen=True)
class DomainEntry:
    """Where a domain's pieces live (see the module docstring); ``"module:attribute"`` strings,
    ``domain`` a module name, ``pretrained`` a model name."""

    domain: str
    scenario_loader: str
    environment: str
    episode_recorder: str
    replay_style: str
    pretrained: str
    station: str = ""


PIECES = tuple(f.name for f in fields(DomainEntry) if f.name not in ("domain", "pretrained", "station"))

DOMAIN_TABLE: dict[str, DomainEntry] = {
    "rope": DomainEntry(
        domain="focus_drake.rope.domain",
        scenario_loader="focus_drake.rope.scenario:load_scenario",
        environment="focus_drake.rope.env:RopeEnvironment",
        episode_recorder="focus_drake.runs.episode_replay:record_episode",
        replay_style="focus_drake.rope.replay:replay_style",
        pretrained="source_rope",
        station="focus_drake.rope.station:MakeRopeStation",
    ),
    "water": DomainEntry(
        domain="focus_drake.water.domain",
        scenario_loader="focus_drake.water.scenario:load_watering_scenario",
        environment="focus_drake.water.env:WaterEnvironment",
        episode_recorder="focus_drake.runs.episode_replay:record_episode",
        replay_style="focus_drake.water.replay:replay_style",
        pretrained="source_watering",
        station="focus_drake.water.station:MakeWateringStation",
    ),
}


def known_domains() -> list[str]:
    """The table's domain names, in table order (``["rope", "water"]``)."""
    return list(DOMAIN_TABLE)


def unknown_domain(name, known=None) -> UnknownDomainError:
    """The one-line error for a domain name that is not known."""
    known = known_domains() if known is None else list(known)
    return UnknownDomainError(f"unknown domain {name!r}; known: {', '.join(known) or 'none'}")


def domain_entry(name: str) -> DomainEntry:
    """The table entry of domain ``name``; :class:`UnknownDomainError` if there is none."""
    try:
        return DOMAIN_TABLE[name]
    except (KeyError, TypeError):  # TypeError: an unhashable name from a YAML file
        raise unknown_domain(name) from None


def resolve(spec: str):
    """The object a ``"module:attribute"`` string names (a bare ``"module"``: the module),
    imported on this call."""
    module_name, _, attribute = spec.partition(":")
    module = importlib.import_module(module_name)
    if not attribute:
        return module
    try:
        return getattr(module, attribute)
    except AttributeError:
        raise ImportError(f"domain table: {spec!r}: module {module_name} has no "
                          f"attribute {attribute!r}") from None


def other_domain_hint(domain: str) -> str:
    """How to build or load a scenario of ``domain`` (for the refusal of a scenario of one
    domain by another's loader), from the table's names alone (nothing imported):
    ``"build its station with MakeWateringStation (focus_drake.water.station), load it with
    load_watering_scenario (focus_drake.water.scenario)"``."""
    entry = domain_entry(domain)
    parts = []
    for verb, spec in (("build its station with", entry.station),
                       ("load it with", entry.scenario_loader)):
        module, _, attribute = spec.partition(":")
        if spec:
            parts.append(f"{verb} {attribute} ({module})" if attribute else f"{verb} {module}")
    return ", ".join(parts)


def domain_piece(name: str, piece: str):
    """Piece ``piece`` (one of :data:`PIECES`) of domain ``name``, imported on first use."""
    if piece not in PIECES:
        raise ValueError(f"no domain piece {piece!r}; pieces: {', '.join(PIECES)}")
    return resolve(getattr(domain_entry(name), piece))
