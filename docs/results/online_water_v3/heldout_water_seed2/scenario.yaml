name: target_watering
domain: water
time_step: 0.025
seed: 0
control:
  ticks_per_action: 80
  tick_period: 0.05
  k_pos: 1.5
  k_angle: 2.0
  kp_translation: 400.0
  kd_translation: 40.0
  kp_tilt: 20.0
  kd_tilt: 1.0
container:
  width: 0.1
  depth: 0.1
  height: 0.12
  wall_thickness: 0.005
  mass: 0.3
  initial_position: [0.05, 0.0, 0.25]
  initial_angle: 0.0
  initial_jitter_xy: [0.05, 0.05]
target:
  position: [0.4, 0.0, 0.0]
  width: 0.2
  depth: 0.2
  height: 0.12
  wall_thickness: 0.005
plant:
  offset_xy: [0.05, 0.0]
  stem_height: 0.27
  stem_radius: 0.008
  leaf_count: 5
  leaf_length: 0.05
  leaf_width: 0.03
  leaf_thickness: 0.004
  leaf_height_fraction: [0.7, 1.0]
water:
  fill_height: 0.08
  viscosity: 3.0
  viscosity_ref: 1.0
  discharge_coefficient: 0.6
  splash_fraction: 0.5
workspace:
  x: [-0.1, 0.45]
  y: [-0.15, 0.15]
  angle: [-0.3, 1.9]
random_actions:
  repeat_probability: 0.7
  actions_per_trajectory: 20
  max_resamples: 200
distance_weights: [1.0, 1.0, 1.0, 0.5, 0.5]
planning:
  max_displacement_xy: 0.15
  max_delta_angle: 0.9
  angle_scale: 0.2
  volume_scale: 0.5
tasks:
- name: centre
  container_start: [0.05, 0.0]
  goal: [0.75, 0.02]
- name: back_left
  container_start: [-0.05, 0.1]
  goal: [0.75, 0.02]
- name: near_right
  container_start: [0.12, -0.1]
  goal: [0.75, 0.02]
- name: target_moved
  container_start: [0.0, 0.0]
  target_position: [0.36, 0.06, 0.0]
  goal: [0.75, 0.02]
