# Witness paths of diagrams/target_rope_bay2.yaml: per task, gripper waypoints [left xyz, right
# xyz] (m, world) that experiments/scenario_clearance.py executes in the real Drake station from
# the task's start, in steps of at most random_actions.max_displacement (the planner's actions).
# Each must keep the rope >= 5 cm from every surface and end with it at the goal; the measured
# table is in docs/scenarios.md. Found by hand from the bay's regions (engine_bay_v2.sdf), not
# by the learned model.
scenario: target_rope_bay2
paths:
  front_slot:                              # over the cross-member, then down into the slot
    - [[0.765, 0.34, 1.00], [0.765, 0.06, 1.00]]
    - [[0.765, 0.34, 0.69], [0.765, 0.06, 0.69]]
  front_right_floor:                       # right, then down in front of the alternator
    - [[0.665, -0.22, 1.00], [0.665, -0.54, 1.00]]
    - [[0.665, -0.22, 0.67], [0.665, -0.54, 0.67]]
  under_alternator:                        # a wide U in front of the pulley, then straddle it
    - [[0.67, 0.03, 0.95], [0.67, -0.49, 0.95]]
    - [[0.67, 0.03, 0.62], [0.67, -0.49, 0.62]]
    - [[0.765, 0.03, 0.62], [0.765, -0.49, 0.62]]
  left_well:                               # turn the loop along x in front, over the bay, down
    - [[0.55, 0.33, 1.00], [0.71, 0.33, 1.00]]
    - [[0.765, 0.33, 1.00], [0.925, 0.33, 1.00]]
    - [[0.765, 0.33, 0.745], [0.925, 0.33, 0.745]]
  left_well_floor:
    - [[0.55, 0.33, 1.00], [0.71, 0.33, 1.00]]
    - [[0.765, 0.33, 1.00], [0.925, 0.33, 1.00]]
    - [[0.765, 0.33, 0.665], [0.925, 0.33, 0.665]]
  above_engine:                            # high over the cross-member onto the engine
    - [[0.88, 0.13, 1.08], [0.88, -0.23, 1.08]]
# Snag checks (contact paths, the opposite of the witnesses): drop the rope onto a snag feature
# from the task's start, then pull the grippers; the feature holds the rope if the rope's middle
# stays on it (clearance < 1 cm) while the grippers move on. Measured by the same script.
snags:
  clip_hook:
    task: front_slot
    feature: snag_clip_hook_arm
    drop:                                  # the rope's bottom into the hook's pocket
      - [[0.665, 0.34, 1.00], [0.665, 0.06, 1.00]]
      - [[0.665, 0.34, 0.78], [0.665, 0.06, 0.78]]
    pull:                                  # towards the slot, as the front_slot path would
      - [[0.765, 0.34, 0.78], [0.765, 0.06, 0.78]]
      - [[0.765, 0.34, 0.69], [0.765, 0.06, 0.69]]
