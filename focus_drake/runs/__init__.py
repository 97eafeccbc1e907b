"""The experiment machinery above the domains: which scenario loader and environment a scenario's
``domain:`` field names (:mod:`focus_drake.runs.registry`), and, re-exported at their old paths
for now, data collection, the offline validation, the online loop and sweeps."""
