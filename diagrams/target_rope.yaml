# Target scene of the rope domain (paper Fig. 5, right): the 16-DOF dual-arm robot holds the
# target rope (10x damping, bending stiffness) in the engine-bay mock-up. Same state, action and
# ports as the source scene; the robot's tools are the "grippers".
name: target_rope
domain: rope
plant_config:
  time_step: 0.01
  discrete_contact_approximation: lagged
  contact_model: point
  penetration_allowance: 0.002
rope:
  num_points: 25
  length: 0.8
  radius: 0.01
  mass: 0.2
  joint_damping: 0.1        # 10x the source rope
  bending_stiffness: 1.0    # N m / rad on both bending axes (original: 1.0)
  friction: 0.8
  collision_filter_neighbours: 2
robot:
  speed: 0.1                # m/s, straight tool paths
grippers:                   # the tools' start positions (nominal configuration)
  left_initial: [0.62, 0.18, 0.90]
  right_initial: [0.62, -0.18, 0.90]
workspace:
  lower: [0.35, -0.55, 0.30]
  upper: [1.30, 0.55, 1.20]
max_stretch_ratio: 0.97
# Quasi-static transitions (docs/physics.md): after each motion the rope settles until its
# largest point speed stays below settle_speed_threshold for settle_quiet_time, with the rope's
# bending joints damped at settle_damping during the settle only (the motion keeps the rope's
# own damping); at least settle_time, at most settle_time_max (then flagged settle_capped).
settle_time: 0.3               # s, minimum settle
settle_speed_threshold: 0.003  # m/s
settle_quiet_time: 0.1         # s
settle_time_max: 4.0           # s
settle_damping: 0.3            # N m s / rad, during the settle only
contact_check_period: 0.02
random_actions:
  max_displacement: 0.10
  repeat_probability: 0.7
  actions_per_trajectory: 100
  max_resamples: 200
seed: 1
# Start/goal tasks: any of rope points 7..17 within 0.045 m of the goal. The passage tasks need
# the rope lowered through the 9 cm gap between the engine and the strut tower; the
# alternator/right-side ones need it taken around the alternator; under_engine_* are hardest.
tasks:
  - {name: front_floor,        left_start: [0.62, 0.18, 0.90], right_start: [0.62, -0.18, 0.90], goal: [0.70, 0.00, 0.32]}
  - {name: across_manifold,    left_start: [0.62, 0.18, 0.90], right_start: [0.62, -0.18, 0.90], goal: [0.93, 0.00, 0.72]}
  - {name: front_left_low,     left_start: [0.66, 0.22, 0.88], right_start: [0.64, -0.12, 0.88], goal: [0.72, 0.22, 0.33]}
  - {name: behind_alternator,  left_start: [0.60, 0.15, 0.95], right_start: [0.60, -0.20, 0.95], goal: [0.74, -0.12, 0.42]}
  - {name: right_rail_gap,     left_start: [0.62, 0.18, 0.90], right_start: [0.62, -0.18, 0.90], goal: [0.80, -0.32, 0.42]}
  - {name: right_of_engine,    left_start: [0.66, 0.22, 0.88], right_start: [0.64, -0.12, 0.88], goal: [0.93, -0.29, 0.40]}
  - {name: passage_entry,      left_start: [0.58, 0.20, 0.92], right_start: [0.70, -0.12, 0.90], goal: [0.90, 0.245, 0.52]}
  - {name: passage_bottom,     left_start: [0.62, 0.18, 0.90], right_start: [0.62, -0.18, 0.90], goal: [0.93, 0.245, 0.36]}
  - {name: under_engine_front, left_start: [0.62, 0.18, 0.90], right_start: [0.62, -0.18, 0.90], goal: [0.80, 0.00, 0.33]}
  - {name: under_engine_left,  left_start: [0.60, 0.15, 0.95], right_start: [0.60, -0.20, 0.95], goal: [0.82, 0.07, 0.34]}
  - {name: under_engine_right, left_start: [0.68, 0.10, 0.85], right_start: [0.56, -0.24, 0.92], goal: [0.82, -0.07, 0.34]}
  - {name: under_engine_deep,  left_start: [0.62, 0.18, 0.90], right_start: [0.62, -0.18, 0.90], goal: [0.88, 0.00, 0.32]}
