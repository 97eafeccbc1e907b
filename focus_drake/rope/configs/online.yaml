# Online-run defaults of the rope domain (fields of focus_drake.runs.online.config.OnlineConfig).
# `focus-drake online` / `sweep` use them for a new run in a rope scenario; a flag overrides a
# field. OnlineConfig's own defaults are the rope's (see docs/online.md), so nothing is listed.
{}
