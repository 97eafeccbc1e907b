"""Scenario checks beyond types: readable file, known domain, bounded sizes, tasks inside the
workspace, model files that exist; and :func:`load_yaml_typed`, the loader of both domains'
scenarios. Each failure is a ``ScenarioError`` (a ``UserError``) of one line naming the file and
the dotted field, in the style of :mod:`focus_drake.checks.fields` (which holds the type and
range checks of every YAML file).
"""

from __future__ import annotations

import math
from pathlib import Path

from focus_drake.checks.fields import check_types, load_yaml, yaml_problem
from focus_drake.errors import ScenarioError

MAX_ROPE_POINTS = 200
MAX_ACTIONS_PER_TRAJECTORY = 100_000
MAX_LIST = 10_000  # obstacles, tasks, model files, leaves
MAX_TICKS_PER_ACTION = 10_000
MAX_LEAVES = 1000


def _error(message):
    return ScenarioError(message)


def read_scenario_text(spec) -> tuple[Path, str]:
    """The resolved path and text of a scenario given as a path or a shipped name."""
    from focus_drake.paths import resolve_scenario_path, shipped_scenarios

    try:
        path = resolve_scenario_path(spec)
    except FileNotFoundError:
        raise _error(f"scenario file not found: {spec} (a path, or a shipped name: "
                     f"{', '.join(shipped_scenarios())})") from None
    if path.is_dir():
        raise _error(f"{path}: is a folder, not a scenario YAML file")
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise _error(f"{path}: cannot read the scenario file: {exc}") from None
    return path, text


def parse_mapping(text: str, source: str) -> dict:
    """The top-level YAML mapping of a scenario (empty file, list or scalar: an error)."""
    import yaml

    try:
        raw = load_yaml(text)
    except yaml.YAMLError as exc:
        raise _error(f"{source}: not valid YAML: {yaml_problem(exc)}") from None
    if raw is None:
        raise _error(f"{source}: the file is empty; a scenario is a YAML mapping of fields "
                     f"(see diagrams/source_rope.yaml)")
    if not isinstance(raw, dict):
        raise _error(f"{source}: top level: expected a mapping of fields, got a "
                     f"{type(raw).__name__}")
    return raw


def load_yaml_typed(schema, path, text=None):
    """Load ``path`` (a file or a shipped scenario's name; or ``text``, then ``path`` only names
    it in errors) into the dataclass ``schema`` (a rope or a watering scenario, or a part of
    one): the file's top level must be a mapping, every field known and of its type
    (:func:`focus_drake.checks.fields.check_types`), then pydrake's ``yaml_load_typed`` reads
    it. Range checks are the caller's (each domain's ``check_scenario_values``)."""
    from pydrake.common.yaml import yaml_load_typed

    source = str(path)
    if text is None:
        path, text = read_scenario_text(path)
        source = str(path)
    raw = parse_mapping(text, source)
    check_schema_domain(schema, raw, source)
    check_types(schema, raw, source)
    try:
        return yaml_load_typed(schema=schema, data=text)
    except Exception as exc:  # noqa: BLE001 - add the file name to Drake's message
        raise ScenarioError(f"{source}: {exc}") from None


def scenario_to_yaml(scenario) -> str:
    """A typed scenario of any domain as YAML (saved next to every dataset and run; what
    :func:`load_yaml_typed` reads back)."""
    from pydrake.common.yaml import yaml_dump_typed

    return yaml_dump_typed(scenario)


def check_schema_domain(schema, raw: dict, source: str) -> None:
    """Refuse, in one line naming the domain and how to build and load its scenarios, a
    scenario of another domain than ``schema``'s (a dataclass whose ``domain`` field's default
    names its domain: the rope ``Scenario``, the ``WateringScenario``). Without it a watering
    file given to the rope loader failed on its first watering field (``time_step: unknown
    field``). A schema without a ``domain`` field (a block such as ``RopeConfig``) is not
    checked."""
    import dataclasses

    from focus_drake.domains.table import other_domain_hint

    own = {f.name: f.default for f in dataclasses.fields(schema)}.get("domain")
    if not isinstance(own, str) or "domain" not in raw:
        return  # a file that states no domain is checked field by field against the schema
    domain = domain_of(raw, source)
    if domain != own:
        raise _error(f"{source}: domain: a {domain} scenario, not a {own} one: "
                     f"{other_domain_hint(domain)}")


def check_not_a_shipped_block(path, source: str) -> None:
    """Refuse, as a scenario, a file of the shipped scenarios' folder that is not one (a block
    the scenarios reuse, e.g. ``target_rope_parameters.yaml``), naming the shipped scenarios."""
    from focus_drake.paths import scenarios_dir, shipped_scenarios

    path = Path(path)
    try:
        shipped_folder = path.resolve().parent == scenarios_dir().resolve()
    except FileNotFoundError:
        return
    known = shipped_scenarios()
    if shipped_folder and path.suffix == ".yaml" and path.stem not in known:
        raise _error(f"{source}: not a scenario but a block of fields that scenario files reuse; "
                     f"the shipped scenarios: {', '.join(known)}")


def domain_of(raw: dict, source: str) -> str:
    """The scenario's ``domain:`` field (default ``rope``), a name of the domain table
    (:mod:`focus_drake.domains.table`)."""
    from focus_drake.domains.table import known_domains

    domain = raw.get("domain", "rope")
    known = known_domains()
    if not isinstance(domain, str) or domain not in known:
        raise _error(f"{source}: domain: unknown domain {domain!r} (known: {', '.join(known)})")
    return domain


def _inside(point, lower, upper) -> bool:
    return all(lo <= p <= hi for p, lo, hi in zip(point, lower, upper))


def _dist(a, b) -> float:
    return math.dist([float(v) for v in a], [float(v) for v in b])


def check_rope(s, source: str) -> None:
    """Checks of a rope Scenario not expressible per field (the per-field ranges, sizes
    included, are rope.scenario's FIELD_RULES)."""
    if s.domain != "rope":
        raise _error(f"{source}: domain: must be 'rope' for a rope scenario, got {s.domain!r}")
    for name in ("obstacles", "tasks", "model_files"):
        if len(getattr(s, name)) > MAX_LIST:
            raise _error(f"{source}: {name}: at most {MAX_LIST} entries")
    lower, upper = s.workspace.lower, s.workspace.upper
    limit = s.max_stretch_ratio * s.rope.length
    gap = 2 * s.grippers.radius
    starts = [("grippers", "left_initial", "right_initial", s.grippers)] if s.robot is None else []
    starts += [(f"tasks[{i}]", "left_start", "right_start", t) for i, t in enumerate(s.tasks)]
    for where, left_name, right_name, obj in starts:
        left, right = getattr(obj, left_name), getattr(obj, right_name)
        for name, p in ((left_name, left), (right_name, right)):
            if not _inside(p, lower, upper):
                raise _error(f"{source}: {where}.{name}: {list(p)} is outside the workspace "
                             f"[{list(lower)}, {list(upper)}]")
        d = _dist(left, right)
        if d > limit:
            raise _error(f"{source}: {where}: the grippers start {d:.3f} m apart, over-stretching "
                         f"the rope (limit max_stretch_ratio * rope.length = {limit:.3f} m)")
        if d < gap:
            raise _error(f"{source}: {where}: the grippers start {d:.3f} m apart, closer than "
                         f"their diameter {gap:.3f} m")
    for i, t in enumerate(s.tasks):
        if not _inside(t.goal, lower, upper):
            raise _error(f"{source}: tasks[{i}].goal: {list(t.goal)} is outside the workspace "
                         f"[{list(lower)}, {list(upper)}]")
    named = [(f"model_files[{i}]", url) for i, url in enumerate(s.model_files)]
    if getattr(s, "engine_bay", None):
        named.append(("engine_bay", s.engine_bay))
    for where, url in named:
        found = model_file_path(url)
        if found is not None and not found.is_file():
            raise _error(f"{source}: {where}: file not found: {url}"
                         f"{'' if str(found) == url else f' (looked for {found})'}")


def model_file_path(url: str) -> Path | None:
    """Where a model file is on disk (None for packages other than focus_drake and drake)."""
    if "://" not in url:
        return Path(url)
    scheme, rest = url.split("://", 1)
    if scheme != "package":
        return Path(rest) if scheme == "file" else None
    package, _, relative = rest.partition("/")
    if package == "focus_drake":
        from focus_drake.paths import models_dir

        return models_dir() / relative
    if package == "drake":
        try:
            from pydrake.common import FindResourceOrThrow

            return Path(FindResourceOrThrow(f"drake/{relative}"))
        except Exception:  # noqa: BLE001 - a missing resource is reported by the caller
            return Path(f"<drake>/{relative}")
    return None


def check_water(s, source: str) -> None:
    """Size bounds of a WateringScenario not expressible per field (the per-field ranges,
    sizes included, are water.scenario's FIELD_RULES)."""
    if len(s.tasks) > MAX_LIST:
        raise _error(f"{source}: tasks: at most {MAX_LIST} entries")
