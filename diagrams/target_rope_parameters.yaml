# The target rope (paper Fig. 5, right): about 10x the joint damping and a bending stiffness.
# This block is reused by diagrams/target_rope.yaml; load it alone with
# focus_drake.checks.scenarios.load_yaml_typed(RopeConfig, "diagrams/target_rope_parameters.yaml")
# (RopeConfig from focus_drake.rope.scenario).
num_points: 25
length: 0.8
radius: 0.01
mass: 0.2
joint_damping: 0.1        # N m s / rad (original: 0.1, 10x the source)
bending_stiffness: 1.0    # N m / rad on both bending axes (original: 1.0)
friction: 0.8             # more friction than the source rope
collision_filter_neighbours: 2
