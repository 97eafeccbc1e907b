"""One check style for every typed YAML file: the rope and watering scenarios
(:mod:`focus_drake.rope.scenario`, :mod:`focus_drake.water.scenario`) and the per-domain run
defaults (:mod:`focus_drake.runs.domain_configs`).

Every failure is ONE line ``<file>: <dotted.field>: <what is wrong>``, with the value found::

    bad.yaml: rope.lenght: unknown field (known fields: num_points, length, radius, ...)
    bad.yaml: rope.length: expected float, got str 'long'
    bad.yaml: rope.length: must be > 0, got -0.8
    bad.yaml: water.splash_fraction: must be in [0, 1], got 2.0

The three kinds of check:

* :func:`check_types` walks the parsed YAML against a dataclass schema before Drake's
  ``yaml_load_typed`` reads it (Drake's own messages name neither the file nor, often, the
  field): an unknown field, or a value of the wrong type (``expected float, got str 'long'``).
  Numbers are read as Drake's reader reads a float field (``"2e-3"``, which PyYAML leaves a
  string, is 0.002), and must be finite and of magnitude at most ``MAX_MAGNITUDE`` (no quantity
  of these scenes in SI units comes near it; larger values make Drake's solvers fail far from
  the field that caused it).
* :func:`check_range` / :func:`check_rule`: a number outside its range (``must be > 0``,
  ``must be >= 1``, ``must be in [0, 1]``, ``must be in (0, 1.2]``).
* :func:`check_count` (``expected 3 numbers [x, y, z]``) and :func:`require` (any other rule,
  the message given by the caller).
* :func:`check_choice`: a name that must be one of a fixed set (a backend, a convention), for
  settings of the Python API as well as YAML fields:
  ``inference_backend: 'fast' is not one of numba, numpy``.
* :func:`check_names`: a list of names from a fixed set (methods), each known and listed once.
* :func:`check_field_rules`: a table ``{dotted.field: rule}`` over a loaded config (every
  numeric field of a scenario schema has its rule there; see the domains' ``FIELD_RULES``).

Every YAML file of the package is parsed by :func:`load_yaml` (PyYAML's safe loader that refuses
a key given twice in one mapping, which PyYAML and Drake would silently resolve to the last
value): ``line 12: key 'seed' given twice in one mapping (first on line 3)``.

Every JSON file the package wrote and reads back (config.json, manifests, episode and iteration
records, sidecars) is parsed by :func:`load_json`, which refuses a key given twice in one object
in the same way (``json.loads`` keeps the last value: a hand-edited config.json with a second
``"seed"`` would silently change a resumed run): :class:`DuplicateJSONKeyError`, a
``json.JSONDecodeError``, so every reader's "corrupt file" message names the file.

The error class is a parameter (``ScenarioError`` for scenarios, ``InputError`` for the run
defaults); both are :class:`~focus_drake.errors.UserError`, which the command line prints as
that one line. Nothing here imports Drake.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from collections import Counter

import yaml

from focus_drake.errors import ScenarioError

MAX_MAGNITUDE = 1e6

# Range rules (lower bound, inclusive?, upper bound or None[, upper inclusive?]), as
# focus_drake.checks.inputs re-exports them for the flags.
AT_LEAST_1 = (1, True, None)
AT_LEAST_0 = (0, True, None)
POSITIVE = (0, False, None)
# Every random seed (a scenario's, a flag's, a run's or a validation's): numpy's generators
# take any integer >= 0; 2**32 - 1 keeps it a valid seed of every generator the runs use
# (numpy's legacy RandomState, torch) and of the seeds derived from it (a fine-tune's
# seed * 1000 + iteration stays below 2**63; a seed of 10**18 overflowed torch's there).
SEED_RULE = (0, True, 2**32 - 1)

_SCALAR_TYPES = {float: (int, float), int: (int,), str: (str,), bool: (bool,)}


def field_error(source: str, path: str, message: str, error=ScenarioError) -> Exception:
    """The error ``<source>: <path>: <message>`` (``top level`` for an empty path)."""
    return error(f"{source}: {path or 'top level'}: {message}")


def require(ok: bool, source: str, path: str, message: str, error=ScenarioError) -> None:
    """Raise ``<source>: <path>: <message>`` unless ``ok``."""
    if not ok:
        raise field_error(source, path, message, error)


# --- numbers -------------------------------------------------------------------------------
def yaml_number(value):
    """``value`` as Drake's YAML reader sees a float field: numbers, and strings that parse as
    one (``"2e-3"``). Returns None if it is not a number."""
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, str):
        try:
            return float(value.strip())
        except ValueError:
            return None
    return None


def check_number(value: float, path: str, source: str, error=ScenarioError) -> None:
    """A finite number of magnitude at most ``MAX_MAGNITUDE``."""
    if not math.isfinite(value):
        raise field_error(source, path, f"must be a finite number, got {value}", error)
    if abs(value) > MAX_MAGNITUDE:
        raise field_error(source, path, f"{value:g} is out of range (|value| <= {MAX_MAGNITUDE:g})", error)


def _g(bound) -> str:
    return str(bound) if isinstance(bound, int) else f"{bound:g}"  # 4294967295, not 4.29497e+09


def _bound(low, high, low_open, high_open) -> str:
    if high is None:
        return f"{'>' if low_open else '>='} {_g(low)}"
    if low is None:
        return f"{'<' if high_open else '<='} {_g(high)}"
    return f"in {'(' if low_open else '['}{_g(low)}, {_g(high)}{')' if high_open else ']'}"


def check_range(value, source: str, path: str, low=None, high=None, low_open: bool = False,
                high_open: bool = False, error=ScenarioError) -> None:
    """Raise ``<path>: must be > 0, got -0.8`` (or ``>= 1``, ``in [0, 1]``, ``in (0, 1.2]``)
    unless ``low <= value <= high`` (``<`` for an open end; None: no bound on that side)."""
    ok = ((low is None or (value > low if low_open else value >= low))
          and (high is None or (value < high if high_open else value <= high)))
    if not ok:
        raise field_error(source, path, f"must be {_bound(low, high, low_open, high_open)}, got {value}", error)


def check_positive(value, source: str, path: str, strict: bool = True, error=ScenarioError) -> None:
    """``> 0`` (``>= 0`` with ``strict=False``)."""
    check_range(value, source, path, low=0, low_open=strict, error=error)


def check_rule(value, source: str, path: str, rule, error=ScenarioError) -> None:
    """:func:`check_range` with a rule ``(low, low inclusive?, high[, high inclusive?])`` as in
    :mod:`focus_drake.checks.inputs` (``AT_LEAST_1``, ``POSITIVE``, ...); None passes."""
    if value is None:
        return
    low, low_inclusive, high = rule[:3]
    high_inclusive = rule[3] if len(rule) > 3 else True
    check_range(value, source, path, low=low, high=high, low_open=not low_inclusive,
                high_open=not high_inclusive, error=error)


def check_count(values, n: int, source: str, path: str, what: str = "numbers", error=ScenarioError) -> None:
    """Raise ``<path>: expected 3 numbers [x, y, z], got [0, 1]`` unless ``len(values) == n``
    (``what``: what the numbers are, e.g. ``"numbers [x, y, z]"``)."""
    if len(values) != n:
        raise field_error(source, path, f"expected {n} {what}, got {list(values)}", error)


def check_choice(field: str, value, choices, source: str = "", error=ValueError) -> None:
    """Raise ``<field>: 'fast' is not one of numba, numpy`` (``<source>: `` first when given)
    unless ``value`` is one of ``choices``. A value of another type than the choice it equals
    (a list or an array; ``True`` for ``1``) is not one of them. ``error``: ValueError by
    default (settings of the Python API); ``ScenarioError`` or ``InputError`` for a file's
    or a flag's field."""
    if not any(isinstance(value, type(choice)) and isinstance(value, bool) == isinstance(choice, bool)
               and value == choice for choice in choices):  # no array == str comparisons
        message = f"{field}: {value!r} is not one of {', '.join(map(str, choices))}"
        raise error(f"{source}: {message}" if source else message)


def listed_twice(items) -> list:
    """The items of ``items`` listed more than once, each once, in the order first listed."""
    counts = Counter(items)
    return [item for item in counts if counts[item] > 1]


def check_names(field: str, names, choices, required: str | None = None, why: str = "",
                error=ValueError) -> tuple:
    """``names`` (a list of methods) as a tuple, each one of ``choices``, none listed twice,
    ``required`` among them; else one line ``<field>: unknown foucs; known: focus, all_data``,
    ``<field>: focus listed twice``, ``<field>: <why>: include focus`` or ``<field>: none given``
    (no ``<field>: `` with an empty ``field``: argparse names a flag itself). ``error`` as for
    :func:`check_choice`."""
    names = tuple(names)
    unknown = [n for n in names if n not in choices]
    twice = listed_twice(names)
    if not names:
        message = f"none given; known: {', '.join(map(str, choices))}"
    elif unknown:
        message = f"unknown {', '.join(map(str, unknown))}; known: {', '.join(map(str, choices))}"
    elif twice:
        message = f"{', '.join(map(str, twice))} listed twice"
    elif required is not None and required not in names:
        message = f"{why}: include {required}" if why else f"include {required}"
    else:
        return names
    raise error(f"{field}: {message}" if field else message)


def check_field_rules(config, rules: dict, source: str, error=ScenarioError) -> None:
    """Check every field a ``rules`` table names in the loaded ``config`` (a dataclass):
    ``{"rope.length": POSITIVE, "tasks[].goal": None, ...}`` with rules as :func:`check_rule`'s
    (None: finite and bounded only, which :func:`check_types` already made sure of). ``[]``
    stands for every item of a list (of dataclasses, or of numbers: each number is checked);
    an Optional block that is None is skipped."""
    for dotted, rule in rules.items():
        if rule is None:
            continue
        for path, value in _field_values(config, dotted.split("."), ""):
            if isinstance(value, (list, tuple)):
                for i, item in enumerate(value):
                    check_rule(item, source, f"{path}[{i}]", rule, error=error)
            else:
                check_rule(value, source, path, rule, error=error)


def _field_values(obj, parts, prefix):
    """(dotted path, value) of the field ``parts`` of ``obj`` (``name[]``: each list item)."""
    if obj is None:
        return
    if not parts:
        yield prefix, obj
        return
    head, rest = parts[0], parts[1:]
    name = head[:-2] if head.endswith("[]") else head
    value = getattr(obj, name)
    path = f"{prefix}.{name}" if prefix else name
    if head.endswith("[]"):
        for i, item in enumerate(value or ()):
            yield from _field_values(item, rest, f"{path}[{i}]")
    else:
        yield from _field_values(value, rest, path)


# --- YAML ----------------------------------------------------------------------------------
class DuplicateKeyError(yaml.YAMLError):
    """A YAML mapping gives a key twice (the message names the key and both lines)."""


class UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's SafeLoader, refusing a mapping that gives a key twice."""

    def construct_mapping(self, node, deep=False):
        seen = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # "<<: *anchor" is not a key
                continue
            key = self.construct_object(key_node, deep=True)
            line = key_node.start_mark.line + 1
            try:
                first = seen.get(key)
                seen[key] = line
            except TypeError:  # an unhashable key: PyYAML's own error follows
                continue
            if first is not None:
                raise DuplicateKeyError(f"line {line}: key {key!r} given twice in one mapping "
                                        f"(first on line {first})")
        return super().construct_mapping(node, deep=deep)


def yaml_problem(exc: Exception) -> str:
    """A YAML error as one line, where and what: ``line 24, column 10: found character '\\t' that
    cannot start any token (while scanning for the next token)``, without the quoted source
    lines, carets and ``in "<unicode string>"`` of PyYAML's own text. An error without a place
    (a key given twice names its lines itself) is its own text."""
    mark, problem = getattr(exc, "problem_mark", None), getattr(exc, "problem", None)
    if mark is None or not problem:
        return str(exc)
    text = f"line {mark.line + 1}, column {mark.column + 1}: {problem}"
    context, at = getattr(exc, "context", None), getattr(exc, "context_mark", None)
    if context:
        if at is not None and (at.line, at.column) != (mark.line, mark.column):
            context += f" at line {at.line + 1}, column {at.column + 1}"
        text += f" ({context})"
    return text


def load_yaml(text: str):
    """``yaml.safe_load(text)``, except that a key given twice in one mapping raises
    :class:`DuplicateKeyError` (a ``yaml.YAMLError``, one line naming the key and both lines)
    where PyYAML (and Drake) would keep the last value. Every YAML file of the package is
    parsed here."""
    return yaml.load(text, Loader=UniqueKeyLoader)


class DuplicateJSONKeyError(json.JSONDecodeError):
    """A JSON object with a key given twice (a ``json.JSONDecodeError``: readers that report a
    corrupt file report this one too)."""

    def __init__(self, key):
        self.key = key
        ValueError.__init__(self, f"key {key!r} given twice in one object")
        self.msg, self.doc, self.pos, self.lineno, self.colno = self.args[0], "", 0, 0, 0

    def __str__(self) -> str:
        return self.args[0]

    def __reduce__(self):  # (JSONDecodeError's would pass the message as the key)
        return type(self), (self.key,)


def _unique_keys(pairs):
    seen = {}
    for key, value in pairs:
        if key in seen:
            raise DuplicateJSONKeyError(key)
        seen[key] = value
    return seen


def load_json(text):
    """``json.loads(text)``, except that a key given twice in one object raises
    :class:`DuplicateJSONKeyError` where ``json.loads`` would keep the last value."""
    return json.loads(text, object_pairs_hook=_unique_keys)


# --- types and field names -----------------------------------------------------------------
def check_types(schema, data, source: str, where: str = "", error=ScenarioError) -> None:
    """Walk parsed YAML ``data`` against the dataclass ``schema``; raise naming the first
    unknown field or value of the wrong type (``where``: the dotted path of ``data``)."""
    if not dataclasses.is_dataclass(schema):
        return
    if not isinstance(data, dict):
        raise field_error(source, where, f"expected a mapping, got {data!r}", error)
    hints = typing.get_type_hints(schema)
    names = [f.name for f in dataclasses.fields(schema)]
    for key, value in data.items():
        path = f"{where}.{key}" if where else str(key)
        if key not in names:
            raise field_error(source, path, f"unknown field (known fields: {', '.join(names)})", error)
        check_value(hints[key], value, path, source, error)


def check_value(hint, value, path: str, source: str, error=ScenarioError) -> None:
    """One value against its annotation (Optional/union, list, float, int, str, bool, a
    dataclass, or a Drake config class listing its ``__fields__``)."""
    origin = typing.get_origin(hint)
    if origin is typing.Union or origin is types.UnionType:
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None:
            return
        return check_value(args[0], value, path, source, error)
    if origin in (list, tuple):
        if not isinstance(value, list):
            raise field_error(source, path, f"expected a list, got {value!r}", error)
        item = typing.get_args(hint)[0]
        for i, v in enumerate(value):
            check_value(item, v, f"{path}[{i}]", source, error)
        return
    if hint is float:
        number = yaml_number(value)  # "2e-3" is a number, as for Drake's reader
        if number is None:
            raise field_error(source, path, f"expected float, got {type(value).__name__} {value!r}", error)
        check_number(number, path, source, error)
        return
    if hint in _SCALAR_TYPES:
        ok = isinstance(value, _SCALAR_TYPES[hint]) and not (hint is not bool and isinstance(value, bool))
        if not ok:
            raise field_error(source, path, f"expected {hint.__name__}, got {type(value).__name__} {value!r}",
                              error)
        return
    if dataclasses.is_dataclass(hint):
        check_types(hint, value, source, path, error)
    elif hasattr(hint, "__fields__"):
        # Drake's own config classes (MultibodyPlantConfig) list their fields in __fields__.
        if not isinstance(value, dict):
            raise field_error(source, path, f"expected a mapping, got {value!r}", error)
        fields = {f.name: f.type for f in hint.__fields__}
        for key, item in value.items():
            if key not in fields:
                raise field_error(source, f"{path}.{key}", f"unknown field (known fields: {', '.join(fields)})",
                                  error)
            check_value(fields[key], item, f"{path}.{key}", source, error)
