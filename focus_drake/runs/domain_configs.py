"""Per-domain defaults of the online and validation runs: ``focus_drake/<domain>/configs/
{online,validation}.yaml``.

A YAML file maps config fields (of :class:`~focus_drake.runs.online.config.OnlineConfig` or
:class:`~focus_drake.runs.validation.ValidationConfig`) to the domain's values; the command line
starts a new run from them and a flag overrides a field. An unknown field or a file that is not a
mapping is a :class:`~focus_drake.errors.InputError` naming the file and the field.
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

from focus_drake.errors import InputError

KINDS = ("online", "validation")
_PACKAGE = Path(__file__).resolve().parents[1]  # focus_drake/


def config_path(domain: str, kind: str) -> Path:
    if kind not in KINDS:
        raise ValueError(f"config kind must be one of {KINDS}, got {kind!r}")
    return _PACKAGE / domain / "configs" / f"{kind}.yaml"


def domain_defaults(domain: str, kind: str, schema) -> dict:
    """The ``kind`` defaults of ``domain`` as a dict of ``schema``'s fields ({} for a domain
    without the file). Lists stay lists (the config classes turn them into tuples)."""
    import yaml

    path = config_path(domain, kind)
    if not path.is_file():
        return {}
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise InputError(f"{path}: cannot read the {domain} {kind} defaults: {exc}") from None
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a mapping of {schema.__name__} fields")
    known = {f.name for f in fields(schema)}
    for key in data:
        if key not in known:
            raise InputError(f"{path}: {key}: not a {schema.__name__} field")
    return dict(data)


def scenario_domain(spec) -> str | None:
    """The ``domain:`` of a scenario (a path or a shipped name), or None if it cannot be read
    (the scenario's own check reports why)."""
    from focus_drake.errors import UserError
    from focus_drake.scenario_checks import domain_of, parse_mapping, read_scenario_text

    try:
        path, text = read_scenario_text(spec)
        return domain_of(parse_mapping(text, str(path)), str(path))
    except UserError:
        return None
