"""The colours a replay's screenshot is read by (tests/rope/test_replay_browser.py), and that no
other object of a scene may take (tests/rope/test_robot.py): one predicate for both."""

import numpy as np


def masks(image) -> dict:
    """Boolean masks of an (H, W, 3) image of 0-255 values: the rope's orange, the goal's purple,
    the planned rope's and trusted tree's green."""
    image = np.asarray(image, float)
    R, G, B = image[..., 0], image[..., 1], image[..., 2]
    return {
        "rope": (R > 140) & (R - G > 50) & (G - B > 25) & (B < 90),
        # The goal is a translucent purple sphere (the left gripper is blue, the right red).
        "goal": (B - G > 50) & (R - G > 25) & (B >= R),
        "green": (G - R > 60) & (G - B > 50),
    }
