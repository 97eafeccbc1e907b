"""Config dataclasses that pydrake's ``yaml_load_typed`` / ``yaml_dump_typed`` can read and write.

pydrake's typed YAML knows ``list[T]``, ``dict[str, T]``, ``Optional``/``Union``, numpy arrays
and nested dataclasses, but not ``tuple``; and it cannot read a module that uses
``from __future__ import annotations`` (string annotations give a bare ``AssertionError``) or a
frozen dataclass (it assigns fields one by one). The config classes (``PlannerConfig``,
``DynamicsConfig``, ``MDEConfig``, ``TrainConfig``, ``OnlineConfig``, ``ValidationConfig``,
the scenarios) therefore have real annotations, are not frozen, and annotate their sequence
fields as lists; those that keep tuples at run time (hashable, comparable with the defaults)
derive from :class:`KeepsTuples`. No Drake import here: the learning and planning cores use it.

``yaml_dump_typed`` leaves out fields whose value is None (Drake's convention for optional
values), so such a field reads back as its default: write ``null`` explicitly to load a None,
and use 0 rather than None for "off" in the gradient-clipping norms (both treat 0 as off).

Round trip (any config)::

    from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed
    text = yaml_dump_typed(PlannerConfig(max_extensions=400))
    config = yaml_load_typed(schema=PlannerConfig, data=text)
"""


def _deep_tuple(value):
    if isinstance(value, (list, tuple)):
        return tuple(_deep_tuple(v) for v in value)
    return value


class KeepsTuples:
    """Mixin: the fields named in ``_tuple_fields`` are stored as (nested) tuples whatever
    sequence is assigned, e.g. the lists ``yaml_load_typed`` builds."""

    _tuple_fields: tuple = ()

    def __setattr__(self, name, value):
        if name in self._tuple_fields and value is not None:
            value = _deep_tuple(value)
        super().__setattr__(name, value)
