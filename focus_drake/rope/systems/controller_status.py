"""The bimanual controller's status words (the part of ``controller_status`` before any ':').

Importable without Drake, so that environments, replays and reports compare against these
names instead of retyping the strings. ``action_done`` is 1 for every status but MOVING.
"""

IDLE = "idle"
MOVING = "moving"
REACHED = "reached"
UNREACHABLE = "unreachable"
JOINT_LIMIT = "joint_limit"
OVER_STRETCHED = "over-stretched"
# The statuses after which the robot stopped short of its target (the transition is kept,
# flagged with the status as its reason).
STOPPED = (UNREACHABLE, JOINT_LIMIT, OVER_STRETCHED)


def status_word(status: str) -> str:
    """``"unreachable: left tool ..."`` -> ``"unreachable"``."""
    return status.split(":")[0]
