# Source watering scene: free-space pours, viscosity 1, tall controlled container, no plant.
# Units: metres, seconds, radians, kilograms. Schema: focus_drake/water/scenario.py.
name: source_watering
domain: water
time_step: 0.025           # plant and water-model period (0.01 gives the same states to ~3e-3, 2x slower)
seed: 0
control:
  ticks_per_action: 80     # the original's 80 controller steps per action
  tick_period: 0.05        # 80 x 0.05 s = 4 s per action
  k_pos: 1.5               # proportional gains of the action follower (1/s)
  k_angle: 2.0
  kp_translation: 400.0    # joint PD servos (N/m, N s/m, N m/rad, N m s/rad)
  kd_translation: 40.0
  kp_tilt: 20.0
  kd_tilt: 1.0
container:
  width: 0.10
  depth: 0.10
  height: 0.16
  wall_thickness: 0.005
  mass: 0.3
  initial_position: [0.05, 0.0, 0.25]   # inner-floor centre; z is held there
  initial_angle: 0.0
  initial_jitter_xy: [0.05, 0.05]
target:
  position: [0.40, 0.0, 0.0]           # inner-floor centre
  width: 0.20
  depth: 0.20
  height: 0.12
  wall_thickness: 0.005
water:
  fill_height: 0.08        # initial volume 0.1 x 0.1 x 0.08 = 0.8 l
  viscosity: 1.0
  viscosity_ref: 1.0
  discharge_coefficient: 0.6
  splash_fraction: 0.5
workspace:
  x: [-0.10, 0.45]
  y: [-0.15, 0.15]
  angle: [-0.3, 1.9]
random_actions:
  repeat_probability: 0.7   # else a new target uniform over the workspace
  actions_per_trajectory: 20
  max_resamples: 200
distance_weights: [1.0, 1.0, 1.0, 0.5, 0.5]   # x, y, angle, control volume, target volume
planning:                  # the planner's action sampler and projection (WaterEnvironment.planning_problem)
  max_displacement_xy: 0.15   # m per sampled action
  max_delta_angle: 0.9        # rad per sampled action
  angle_scale: 0.2            # projection weights of the tilt and of the target volume
  volume_scale: 0.5
# Start/goal pairs of the planner and the online loop. Goal (paper): at least 75% of the initial
# volume in the target container, at most 2% spilled. A task may move the target container (and
# the plant with it) with target_position [x, y, z].
tasks:
  - {name: centre,       container_start: [0.05, 0.00],  goal: [0.75, 0.02]}
  - {name: back_left,    container_start: [-0.05, 0.10], goal: [0.75, 0.02]}
  - {name: near_right,   container_start: [0.12, -0.10], goal: [0.75, 0.02]}
  - {name: target_moved, container_start: [0.00, 0.00],  target_position: [0.36, 0.06, 0.0], goal: [0.75, 0.02]}
