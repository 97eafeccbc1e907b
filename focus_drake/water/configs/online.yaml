# Online-run defaults of the plant-watering domain (fields of
# focus_drake.runs.online.config.OnlineConfig): `focus-drake online --scenario target_watering`
# (and `sweep`) start a new run with these; a flag overrides a field. The paper's watering
# settings (original implementation: docs/online.md): phi 5 j + 3 (the paper; the original code
# had 3 j + 5), 27 episodes per iteration, up to 3000 RRT extensions or 120 s per plan. gamma and
# d_max: the pre-trained checkpoint's calibrated values, as for the rope.
phi: "5j+3"
episodes_per_iteration: 27
planner_max_extensions: 3000
planner_time_limit_s: 120.0
