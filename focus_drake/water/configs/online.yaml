# Online-run defaults of the plant-watering domain (fields of
# focus_drake.runs.online.config.OnlineConfig): `focus-drake online --scenario target_watering`
# (and `sweep`) start a new run with these; a flag overrides a field, a resumed run keeps its
# own config.json. The paper's watering settings (original implementation: docs/online.md):
# phi 5 j + 3 (the paper; the original code had 3 j + 5), 27 episodes per iteration, up to 3000
# RRT extensions or 120 s per plan. gamma and d_max are not listed: the pre-trained checkpoint's
# calibrated values (the water domain's 0.10 and 0.07 for a checkpoint without them), as for the
# rope. The dynamics model's size (3 x 128) is the pre-trained checkpoint's
# (`focus-drake pretrain --hidden 128,128,128`; validation.yaml's `hidden`).
phi: "5j+3"
episodes_per_iteration: 27
planner_max_extensions: 3000
planner_time_limit_s: 120.0
