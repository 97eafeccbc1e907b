"""focus_drake.env.random_action: the one random-action rule of the rope and the water scenes.

Checked against the two rules as they were written in each environment before they shared the
helper (copied below): the same seed gives the same actions and tokens, call after call, and
leaves the generator in the same state (the stream is consumed in the same order).
"""

import numpy as np
import pytest

from focus_drake.env import random_action, uniform_in_box

REPEAT = 0.7
LOWER, UPPER = (0.0, -0.2, -1.9), (0.45, 0.2, 1.9)  # a watering workspace (x, y, angle)


def _displacements(rng, max_displacement=0.05):
    """The rope's draw (focus_drake.rope.env.random_displacements, n = 1)."""
    d = rng.standard_normal((1, 2, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return (d * rng.uniform(0.0, max_displacement, size=(1, 2, 1))).reshape(1, 6)[0]


def _old_rope(rng, start, previous):
    if previous is not None and rng.random() < REPEAT:
        disp = np.asarray(previous, float)
    else:
        disp = _displacements(rng)
    return start + disp, disp


def _old_water(rng, previous, feasible):
    if previous is not None and rng.random() < REPEAT:
        prev = np.asarray(previous, dtype=float)
        if feasible(prev):
            return prev.copy(), prev.copy()
    action = np.array([rng.uniform(LOWER[0], UPPER[0]), rng.uniform(LOWER[1], UPPER[1]),
                       rng.uniform(LOWER[2], UPPER[2])])
    return action, action.copy()


def test_rope_rule_consumes_the_stream_as_before():
    old, new = np.random.default_rng(3), np.random.default_rng(3)
    start = np.array([0.0, 0.2, 0.5, 0.0, -0.2, 0.5])
    prev_old = prev_new = None
    repeats = 0
    for _ in range(300):
        a_old, prev_old_next = _old_rope(old, start, prev_old)
        a_new, prev_new = random_action(new, prev_new, REPEAT, draw=_displacements,
                                        to_action=lambda d: start + d)
        repeats += prev_old is not None and np.array_equal(prev_old_next, prev_old)
        prev_old = prev_old_next
        np.testing.assert_array_equal(a_new, a_old)
        np.testing.assert_array_equal(prev_new, prev_old)
    assert 150 < repeats < 270  # both branches ran
    assert old.random() == new.random()


@pytest.mark.parametrize("refuse_above", [None, 0.3])
def test_water_rule_consumes_the_stream_as_before(refuse_above):
    def feasible(target):  # with refuse_above, a repeat of a target beyond x = 0.3 is refused
        return refuse_above is None or target[0] <= refuse_above

    old, new = np.random.default_rng(11), np.random.default_rng(11)
    prev_old = prev_new = None
    for _ in range(300):
        a_old, prev_old = _old_water(old, prev_old, feasible)
        a_new, prev_new = random_action(new, prev_new, REPEAT,
                                        draw=lambda r: uniform_in_box(r, LOWER, UPPER),
                                        can_repeat=feasible)
        np.testing.assert_array_equal(a_new, a_old)
        np.testing.assert_array_equal(prev_new, prev_old)
        assert a_new is not prev_new  # the caller may change the action without the token
        assert np.all(np.asarray(LOWER) <= a_new) and np.all(a_new <= np.asarray(UPPER))
    assert old.random() == new.random()


def test_no_previous_means_no_repeat_draw():
    rng = np.random.default_rng(0)
    action, token = random_action(rng, None, 1.0, draw=lambda r: r.uniform(0, 1, 2))
    np.testing.assert_array_equal(action, np.random.default_rng(0).uniform(0, 1, 2))
    np.testing.assert_array_equal(token, action)
