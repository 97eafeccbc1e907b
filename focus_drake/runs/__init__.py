"""The experiment machinery above the domains: which scenario loader and environment a scenario's
``domain:`` field names (:mod:`focus_drake.domains.registry`, by the domain table
:mod:`focus_drake.domains.table`), data collection, the offline validation, the online loop
and sweeps. Each name is imported from its own module; this file holds none."""
