"""Names and defaults of the learning core that need no torch, so that the command lines' help
can show them without importing torch (about 2 s): the adaptation methods and the dynamics
model's default hidden layers."""

# The adaptation methods of focus_drake.learning.losses (the paper's FOCUS and its two baselines).
METHODS = ("focus", "all_data", "low_initial_error")

# Default hidden layers of focus_drake.learning.dynamics. The original used [1024, 1024]; on the
# 2-core CPU here that model is compute-bound at about 100k transitions/s at batch 1024, a
# 512 x 512 one reaches about 390k/s. See docs/learning.md for the accuracy/speed comparison
# behind this choice.
DEFAULT_HIDDEN = (512, 512)
