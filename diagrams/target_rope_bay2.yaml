# Second engine-bay scene (issue 25 item 5): the 16-DOF dual-arm robot holds the soft target rope
# (the rope of target_rope_soft.yaml) in models/engine_bay/engine_bay_v2.sdf, a bay whose tasks
# leave room for free-space paths: every start is >= 10 cm from every obstacle, every goal has a
# path whose rope keeps >= 5 cm (one 5 cm MDE voxel; 3 cm asked) from every surface, shown in the
# real station by experiments/scenario_clearance.py (table: docs/scenarios.md). Goals are in the
# front slot (a 19 cm passage between the cross-member and the engine, 15 cm at its hook), under
# the alternator (a protrusion the rope must straddle, coming in front of its pulley) and in the
# left well (26 cm between the engine and the strut tower: narrower than the rope's 22 cm loop
# plus 5 cm each side, so the rope enters it turned, its loop along x). Touching can snag: a clip
# hook on the cross-member, the alternator's pulley and the strut tower's lip (collision
# geometries named snag_*).
name: target_rope_bay2
domain: rope
engine_bay: package://focus_drake/engine_bay/engine_bay_v2.sdf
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
  # The study's soft target rope (target_rope_soft.yaml): with 1.0 the free-space dynamics
  # already differ from the source's (docs/results/dynamics_gap/), so free space would not
  # stand for "source and target agree", the premise of FOCUS.
  bending_stiffness: 0.2
  friction: 0.8
  collision_filter_neighbours: 2
robot:
  speed: 0.1                # m/s, straight tool paths
grippers:                   # the tools' start positions
  left_initial: [0.52, 0.18, 1.00]
  right_initial: [0.52, -0.18, 1.00]
workspace:
  lower: [0.35, -0.55, 0.30]
  upper: [1.30, 0.55, 1.20]
max_stretch_ratio: 0.97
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
# Start/goal tasks: any of rope points 7..17 within 0.045 m of the goal. Starts hang in front of
# the bay (x 0.50..0.55, grippers at z ~1.0, rope >= 10 cm from everything).
tasks:
  - {name: front_slot,         left_start: [0.52, 0.18, 1.00], right_start: [0.52, -0.18, 1.00], goal: [0.765, 0.20, 0.35]}
  - {name: front_right_floor,  left_start: [0.50, 0.20, 0.98], right_start: [0.54, -0.14, 1.00], goal: [0.68, -0.38, 0.34]}
  - {name: under_alternator,   left_start: [0.52, 0.18, 1.00], right_start: [0.52, -0.18, 1.00], goal: [0.765, -0.22, 0.35]}
  - {name: left_well,          left_start: [0.52, 0.18, 1.00], right_start: [0.52, -0.18, 1.00], goal: [0.845, 0.33, 0.40]}
  - {name: left_well_floor,    left_start: [0.54, 0.22, 0.98], right_start: [0.50, -0.12, 1.00], goal: [0.845, 0.33, 0.32]}
  - {name: above_engine,       left_start: [0.52, 0.18, 1.00], right_start: [0.52, -0.18, 1.00], goal: [0.88, -0.05, 0.75]}
