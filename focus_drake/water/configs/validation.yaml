# Offline-validation defaults of the plant-watering domain (fields of
# focus_drake.runs.validation.config.ValidationConfig) for `focus-drake validate --domain water` (or
# --target-scenario target_watering): the watering scenes, a 3 x 128 MLP, phi 5 j + 3 (the paper;
# the original code had 3 j + 5), and the paper's sizes (about 854 training and 130 validation
# transitions: 43 x 20 target training, 10 x 20 target validation trajectories). gamma is not
# listed: the pre-trained checkpoint's calibrated gamma (the water domain's 0.10 for a checkpoint
# without one). Seeds, fine-tuning epochs (20) and the rest: ValidationConfig's defaults.
source_scenario: source_watering
target_scenario: target_watering
hidden: [128, 128, 128]
phi: "5j+3"
actions_per_trajectory: 20
source_trajectories: 100
target_train_trajectories: 43
target_validation_trajectories: 10
validation_transitions: 130
pretrain_epochs: 100
# `validate --domain water --small`: these replace the quick sizes of a --small run
# (focus_drake.runs.validation.config.small_config); the sizes above do not apply there, the scenes and
# phi do. (The sizes of the former experiments/water_validate.py --small.)
small_run:
  source_trajectories: 10
  target_train_trajectories: 5
  target_validation_trajectories: 2
  actions_per_trajectory: 12
  hidden: [64, 64]
  pretrain_epochs: 20
  finetune_epochs: 3
  seeds: [0, 1, 2, 3, 4]
  bootstrap_samples: 1000
