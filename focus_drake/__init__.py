"""focus-drake: FOCUS (focused adaptation of learned dynamics) as a Drake systems framework.

Layout (README "Layout"), lowest layer first: the generic cores ``checks``, ``domains`` (the
Domain base, the domain table, the scenario registry), ``learning`` and ``planning`` (pure
torch/numpy, no Drake), ``systems`` (domain-generic Drake systems), ``voxels``; one package per
domain with the same shape, ``rope`` and ``water`` (domain, station, systems, env, planning,
replay style); ``runs`` (collect, validation, online loop, sweeps, stats); ``cli`` and
``commands``. Each domain's ``scenario`` module holds its typed scenario YAML schema and loader
(``rope.scenario``, ``water.scenario``; shared checks in ``checks.scenarios``), ``data`` the
crash-safe datasets.
"""

__version__ = "0.1.0"
