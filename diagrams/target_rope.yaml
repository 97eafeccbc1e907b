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
settle_time: 1.0
contact_check_period: 0.02
random_actions:
  max_displacement: 0.10
  repeat_probability: 0.7
  actions_per_trajectory: 100
  max_resamples: 200
seed: 1
