# Offline-validation defaults of the plant-watering domain (fields of
# focus_drake.runs.validation.ValidationConfig) for `focus-drake validate --domain water`: the
# watering scenes, a 3 x 128 MLP, phi 5 j + 3, and the paper's sizes (about 854 training and 130
# validation transitions: 43 x 20 target training, 10 x 20 target validation trajectories).
# With --small the small-run sizes replace the sizes (not the scenes or phi).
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
