"""Domain -> its episode recorder: ``record_episode(env, models, task, cfg, out_html, rng=None,
evaluation=True) -> metrics`` of the domain's ``replay`` module.

=========  ===============================================
domain     episode recorder
=========  ===============================================
rope       :func:`focus_drake.rope.replay.record_episode`
water      :func:`focus_drake.water.replay.record_episode`
=========  ===============================================

Next to :mod:`focus_drake.runs.registry` (scenario -> loader and environment) but a module of
its own: the recorders run the online episode (:mod:`focus_drake.runs.online`), which builds
environments through the registry, so the registry importing them would be an import cycle.
"""

from __future__ import annotations


def episode_recorder(domain: str):
    """The ``record_episode`` function of a domain ("rope", "water")."""
    if domain == "rope":
        from focus_drake.rope.replay import record_episode

        return record_episode
    if domain == "water":
        from focus_drake.water.replay import record_episode

        return record_episode
    raise KeyError(f"no episode recorder for domain {domain!r}; known: rope, water")


def record_episode(env, models, task, cfg, out_html, rng=None, evaluation: bool = True) -> dict:
    """Record one planned-and-executed episode of ``env`` (built with a Meshcat) into
    ``out_html`` with its domain's recorder; returns the episode's metrics."""
    return episode_recorder(env.domain.name)(env, models, task, cfg, out_html, rng=rng,
                                             evaluation=evaluation)
