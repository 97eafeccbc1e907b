name: target_rope_bay2
domain: rope
plant_config:
  time_step: 0.01
  use_sampled_output_ports: true
  penetration_allowance: 0.002
  stiction_tolerance: 0.0001
  contact_model: point
  discrete_contact_approximation: lagged
  sap_near_rigid_threshold: 1.0
  contact_surface_representation: polygon
  adjacent_bodies_collision_filters: true
rope:
  num_points: 25
  length: 0.8
  radius: 0.01
  mass: 0.2
  joint_damping: 0.1
  bending_stiffness: 0.2
  friction: 0.8
  collision_filter_neighbours: 2
grippers:
  left_initial: [0.52, 0.18, 1.0]
  right_initial: [0.52, -0.18, 1.0]
  radius: 0.02
  mass: 0.5
  kp: 4000.0
  kd: 200.0
  speed: 0.1
robot:
  speed: 0.1
  q_initial: []
workspace:
  lower: [0.35, -0.55, 0.3]
  upper: [1.3, 0.55, 1.2]
obstacles: []
model_files: []
engine_bay: package://focus_drake/engine_bay/engine_bay_v2.sdf
max_stretch_ratio: 0.97
settle_time: 0.3
settle_speed_threshold: 0.003
settle_quiet_time: 0.1
settle_time_max: 4.0
settle_damping: 0.3
contact_check_period: 0.02
random_actions:
  max_displacement: 0.1
  repeat_probability: 0.7
  actions_per_trajectory: 100
  max_resamples: 200
tasks:
- name: front_slot
  left_start: [0.52, 0.18, 1.0]
  right_start: [0.52, -0.18, 1.0]
  goal: [0.765, 0.2, 0.35]
- name: front_right_floor
  left_start: [0.5, 0.2, 0.98]
  right_start: [0.54, -0.14, 1.0]
  goal: [0.68, -0.38, 0.34]
- name: under_alternator
  left_start: [0.52, 0.18, 1.0]
  right_start: [0.52, -0.18, 1.0]
  goal: [0.765, -0.22, 0.35]
- name: left_well
  left_start: [0.52, 0.18, 1.0]
  right_start: [0.52, -0.18, 1.0]
  goal: [0.845, 0.33, 0.4]
- name: left_well_floor
  left_start: [0.54, 0.22, 0.98]
  right_start: [0.5, -0.12, 1.0]
  goal: [0.845, 0.33, 0.32]
- name: above_engine
  left_start: [0.52, 0.18, 1.0]
  right_start: [0.52, -0.18, 1.0]
  goal: [0.88, -0.05, 0.75]
seed: 1
