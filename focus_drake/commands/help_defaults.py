"""The "(default ...)" of a flag whose default depends on the domain, for ``--help``.

A new ``online`` / ``sweep`` run starts from the defaults of its scenario's domain and
``validate`` from those of ``--domain`` (``focus_drake/<domain>/configs/{online,validation}.yaml``,
read by :mod:`focus_drake.runs.domain_configs`). The help shows every domain's value, read from
the same files the run reads, so it cannot drift from what is used::

    (default 10)                                   # the same in every domain
    (default: the domain's; rope 10, water 27)     # differs

Nothing here changes which value a run uses.
"""

from __future__ import annotations

from focus_drake.domains.table import known_domains


def show(value, none: str = "none") -> str:
    """A default as the help prints it: ``128,128,128`` for a sequence, ``none`` for None."""
    if value is None:
        return none
    if isinstance(value, (tuple, list)):
        return ",".join(str(v) for v in value)
    return str(value)


def default_text(by_domain: dict, none: str = "none", prefix: str = "default") -> str:
    """``default X`` when every domain has X, else ``default: the domain's; rope X, water Y``
    (``none``: what None means, e.g. "the checkpoint's calibrated gamma")."""
    shown = {domain: show(value, none) for domain, value in by_domain.items()}
    if len(set(shown.values())) == 1:
        sep = ":" if all(v is None for v in by_domain.values()) else ""  # "default: the checkpoint's"
        return f"{prefix}{sep} {next(iter(shown.values()))}"
    return f"{prefix}: the domain's; " + ", ".join(f"{d} {v}" for d, v in shown.items())


def online_defaults() -> dict:
    """``{domain: OnlineConfig}`` a new online run of a scenario of that domain starts from."""
    from focus_drake.runs.domain_configs import domain_defaults
    from focus_drake.runs.online.config import OnlineConfig

    return {d: OnlineConfig(**domain_defaults(d, "online", OnlineConfig)) for d in known_domains()}


def validation_defaults(small: bool = False) -> dict:
    """``{domain: ValidationConfig}`` ``validate --domain DOMAIN [--small]`` starts from."""
    from focus_drake.runs.domain_configs import validation_start
    from focus_drake.runs.validation.config import ValidationConfig, small_config

    make = small_config if small else ValidationConfig
    return {d: make(**validation_start(d, ValidationConfig, small=small)) for d in known_domains()}
