"""Per-domain defaults of the online and validation runs: ``focus_drake/<domain>/configs/
{online,validation}.yaml``.

A YAML file maps config fields (of :class:`~focus_drake.runs.online.config.OnlineConfig` or
:class:`~focus_drake.runs.validation.config.ValidationConfig`) to the domain's values; the command line
starts a new run from them and a flag overrides a field. ``validation.yaml`` may also hold
``small_run:``, a mapping of ValidationConfig fields that ``validate --small`` puts on top of
the quick sizes of :func:`~focus_drake.runs.validation.config.small_config` (the domain's size fields
above do not apply to a ``--small`` run).

The files are checked in the style of every YAML file of the package
(:mod:`focus_drake.checks.fields`): an unknown field, a value of the wrong type or out of range
is ONE :class:`~focus_drake.errors.InputError` line naming the file and the field, e.g.
``.../water/configs/online.yaml: episodes_per_iteration: must be >= 1, got 0``.
"""

from __future__ import annotations

from pathlib import Path

from focus_drake.checks.fields import check_choice, check_rule, check_types, field_error, load_yaml, yaml_problem
from focus_drake.errors import InputError
from focus_drake.checks.inputs import ACTIONS, MAX_HIDDEN, ONLINE_RULES, TRAJECTORIES
from focus_drake.checks.fields import AT_LEAST_0, AT_LEAST_1, POSITIVE, SEED_RULE

KINDS = ("online", "validation")
SMALL_RUN = "small_run"  # validation.yaml: the domain's sizes of a --small run
_PACKAGE = Path(__file__).resolve().parents[1]  # focus_drake/

# ValidationConfig fields with a range (numbers; a list field: every item).
VALIDATION_RULES = {
    "actions_per_trajectory": ACTIONS, "source_trajectories": TRAJECTORIES,
    "target_train_trajectories": TRAJECTORIES, "target_validation_trajectories": TRAJECTORIES,
    "validation_transitions": AT_LEAST_1, "hidden": (1, True, MAX_HIDDEN), "pretrain_epochs": AT_LEAST_1,
    "pretrain_batch_size": AT_LEAST_1, "pretrain_validation_fraction": (0, True, 1, False),
    "finetune_epochs": AT_LEAST_1, "finetune_batch_size": AT_LEAST_1, "lr": POSITIVE,
    "grad_clip_norm": AT_LEAST_0, "horizon": AT_LEAST_1, "gamma": POSITIVE, "seeds": SEED_RULE,
    "finetune_repeat": AT_LEAST_1, "trajectory_window": AT_LEAST_1,
    "collect_seeds": SEED_RULE, "bootstrap_samples": AT_LEAST_1,
}


def config_path(domain: str, kind: str) -> Path:
    check_choice("config kind", kind, KINDS)
    return _PACKAGE / domain / "configs" / f"{kind}.yaml"


def _rules(schema) -> dict:
    return ONLINE_RULES if schema.__name__ == "OnlineConfig" else VALIDATION_RULES


def check_fields(data: dict, schema, source: str, where: str = "") -> None:
    """Every key a field of ``schema``, of its type and in its range (one InputError line
    naming ``source`` and the field)."""
    check_types(schema, data, source, where, error=InputError)
    rules = _rules(schema)
    for key, value in data.items():
        if key not in rules:
            continue
        path = f"{where}.{key}" if where else key
        if isinstance(value, list):
            for i, item in enumerate(value):
                check_rule(item, source, f"{path}[{i}]", rules[key], error=InputError)
        else:
            if isinstance(value, str):  # a float field's "2e-3" (PyYAML's string), as Drake reads it
                value = data[key] = float(value)
            check_rule(value, source, path, rules[key], error=InputError)


def _read(domain: str, kind: str) -> tuple[Path, dict]:
    import yaml

    path = config_path(domain, kind)
    if not path.is_file():
        return path, {}
    try:
        data = load_yaml(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise InputError(f"{path}: cannot read the {domain} {kind} defaults: {yaml_problem(exc)}") from None
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise InputError(f"{path}: top level: expected a mapping of config fields, got a {type(data).__name__}")
    return path, data


def _load(domain: str, kind: str, schema) -> tuple[dict, dict]:
    """(the fields, the small_run fields) of a domain's ``kind`` file, both checked."""
    path, data = _read(domain, kind)
    data = dict(data)
    small = data.pop(SMALL_RUN, None) if kind == "validation" else None
    check_fields(data, schema, str(path))
    if small is None:
        return data, {}
    if not isinstance(small, dict):
        raise field_error(str(path), SMALL_RUN, f"expected a mapping of {schema.__name__} fields, got {small!r}",
                          InputError)
    small = dict(small)
    check_fields(small, schema, str(path), SMALL_RUN)
    return data, small


def domain_defaults(domain: str, kind: str, schema) -> dict:
    """The ``kind`` defaults of ``domain`` as a dict of ``schema``'s fields ({} for a domain
    without the file; ``small_run`` left out, see :func:`small_run_defaults`). Lists stay
    lists (the config classes turn them into tuples)."""
    return _load(domain, kind, schema)[0]


def small_run_defaults(domain: str, schema) -> dict:
    """The ``small_run`` fields of ``domain``'s validation.yaml ({} without them)."""
    return _load(domain, "validation", schema)[1]


# ValidationConfig fields that ``validate --small`` sets to its own quick sizes (a domain's paper
# sizes do not apply there; its validation.yaml's small_run does).
SMALL_RUN_SIZES = ("actions_per_trajectory", "source_trajectories", "target_train_trajectories",
                   "target_validation_trajectories", "validation_transitions", "pretrain_epochs",
                   "finetune_epochs", "hidden", "seeds", "bootstrap_samples")


def validation_start(domain: str, schema, small: bool = False) -> dict:
    """The ValidationConfig (``schema``) fields a ``validate`` run of ``domain`` starts from
    (before its flags): the domain's validation.yaml; with ``small``, without its sizes and with
    its ``small_run`` fields on top (for :func:`~focus_drake.runs.validation.config.small_config`)."""
    defaults = domain_defaults(domain, "validation", schema)
    if small:
        defaults = {k: v for k, v in defaults.items() if k not in SMALL_RUN_SIZES}
        defaults.update(small_run_defaults(domain, schema))
    if defaults.get("hidden") is not None:
        defaults["hidden"] = tuple(int(h) for h in defaults["hidden"])
    return defaults


def scenario_domain(spec) -> str | None:
    """The ``domain:`` of a scenario (a path or a shipped name), or None if it cannot be read
    (the scenario's own check reports why)."""
    from focus_drake.errors import UserError
    from focus_drake.checks.scenarios import domain_of, parse_mapping, read_scenario_text

    try:
        path, text = read_scenario_text(spec)
        return domain_of(parse_mapping(text, str(path)), str(path))
    except UserError:
        return None
