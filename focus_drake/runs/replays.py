"""Domain -> its episode recorder and its replay of recorded episodes.

* :func:`episode_recorder`: ``record_episode(env, models, task, cfg, out_html, rng=None,
  evaluation=True) -> metrics`` of the domain (``focus-drake plan --record``, the demo);
* the replay of a recorded episode of an online run, the same for every domain and drawn by the
  domain's style, is :mod:`focus_drake.runs.episode_replay` (``replay_style``,
  ``replay_recorded_episode``; ``focus-drake view --run DIR --episode N``).

Which function or style a domain has is the domain table's (:mod:`focus_drake.domains.table`:
``episode_recorder``, ``replay_style``), imported on first use:

=========  ===============================================  ===============================================
domain     episode recorder                                 replay style
=========  ===============================================  ===============================================
rope       :func:`focus_drake.runs.episode_replay.record_episode`   :func:`focus_drake.rope.replay.replay_style`
water      :func:`focus_drake.runs.episode_replay.record_episode`   :func:`focus_drake.water.replay.replay_style`
=========  ===============================================  ===============================================
"""

from __future__ import annotations

from focus_drake.domains.table import domain_piece


def episode_recorder(domain: str):
    """The ``record_episode`` function of a domain ("rope", "water"); unknown:
    ``UnknownDomainError`` (a KeyError) naming the known ones."""
    return domain_piece(domain, "episode_recorder")


def record_episode(env, models, task, cfg, out_html, rng=None, evaluation: bool = True) -> dict:
    """Record one planned-and-executed episode of ``env`` (built with a Meshcat) into
    ``out_html`` with its domain's recorder; returns the episode's metrics."""
    return episode_recorder(env.domain.name)(env, models, task, cfg, out_html, rng=rng,
                                             evaluation=evaluation)
