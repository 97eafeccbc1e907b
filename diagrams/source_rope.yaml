# Source scene of the rope domain (paper Fig. 5, left): two floating grippers hold a 25-point
# rope in free space. No robot, no obstacles, low joint damping, no bending stiffness.
# Loaded into focus_drake.rope.scenario.Scenario; every field is
# documented there.
name: source_rope
domain: rope
plant_config:
  time_step: 0.01
  discrete_contact_approximation: lagged   # SAP: needed for PD actuators and ball constraints
  contact_model: point
  penetration_allowance: 0.002
rope: &source_rope
  num_points: 25
  length: 0.8            # m
  radius: 0.01           # m
  mass: 0.2              # kg, whole rope
  joint_damping: 0.01    # N m s / rad per bending joint (original: 0.01)
  bending_stiffness: 0.0 # N m / rad per bending joint
  friction: 0.5
  collision_filter_neighbours: 2
grippers:
  left_initial: [0.0, 0.25, 1.0]
  right_initial: [0.0, -0.25, 1.0]
  radius: 0.02
  mass: 0.5
  kp: 4000.0
  kd: 200.0
  speed: 0.1             # m/s, straight-line motion to each target
workspace:
  lower: [-0.5, -0.7, 0.4]
  upper: [0.5, 0.7, 1.4]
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
  max_displacement: 0.10 # m per gripper per action
  repeat_probability: 0.7
  actions_per_trajectory: 100
  max_resamples: 200
seed: 0
# Free-space tasks (start gripper positions, goal point for any of rope points 7..17): used by
# the planner tests and the online loop when run in the source scene.
tasks:
  - {name: forward, left_start: [0.0, 0.25, 1.0], right_start: [0.0, -0.25, 1.0], goal: [0.2, 0.0, 0.75]}
  - {name: back_left, left_start: [0.0, 0.25, 1.0], right_start: [0.0, -0.25, 1.0], goal: [-0.2, 0.1, 0.8]}
  - {name: low_left, left_start: [0.0, 0.25, 1.0], right_start: [0.0, -0.25, 1.0], goal: [0.0, 0.2, 0.62]}
  - {name: high_right, left_start: [0.0, 0.25, 1.0], right_start: [0.0, -0.25, 1.0], goal: [0.15, -0.15, 0.9]}
