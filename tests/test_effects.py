"""The effects' shared pieces (control_core/effects): the play operators, written once."""

from __future__ import annotations

import numpy as np

from control_core.effects.play import (PLAY_HYSTERESIS, MotionSide, motion_direction, play,
                                       pulled_side, pulled_sides)


def test_the_follower_of_a_play_lags_half_of_it_and_stands_still_after_a_reversal():
    b = 4e-4
    q = np.concatenate([np.linspace(0.0, 2e-3, 201), np.linspace(2e-3, 0.0, 201)[1:]])
    e, out = 0.0, []
    for value in q:
        e = play(e, value, b)
        out.append(e)
    out = np.array(out)
    forward, back = slice(50, 200), slice(260, 400)
    assert np.allclose(q[forward] - out[forward], b / 2)  # dragged behind the motion
    assert np.allclose(out[back] - q[back], b / 2)
    assert np.all(out[200:240] == out[200])  # a travel b (40 steps of 10 um) standing still
    assert out[241] < out[200]


def test_the_motion_side_follows_the_reading_with_its_hysteresis():
    rng = np.random.default_rng(5)
    # a reading that moves, reverses, dithers by a count at rest, and moves back
    e = np.concatenate([np.linspace(0, 1e-3, 50), np.full(30, 1e-3)
                        + 0.4e-6 * rng.integers(-1, 2, 30), np.linspace(1e-3, 0, 50)])
    tracker = MotionSide()
    sides = []
    for value in e:
        tracker.step(value)
        sides.append(tracker.side)
    sides = np.array(sides)
    assert np.all(sides[:80] == 1.0)  # a dither of one count (< PLAY_HYSTERESIS) flips nothing
    assert np.all(sides[83:] == -1.0)
    offline = motion_direction(e)
    # offline the crossing is a ramp from the extreme to the flip, elsewhere the same sides
    flip = int(np.flatnonzero(sides < 0)[0])
    assert np.array_equal(offline[flip:], sides[flip:]) and offline[0] == 1.0
    assert np.all(np.abs(offline) <= 1.0) and abs(e[flip] - e.max()) > PLAY_HYSTERESIS


def test_the_force_side_is_the_latest_pull_per_sample_and_over_a_series():
    rng = np.random.default_rng(2)
    force = rng.normal(size=200) * (rng.random(200) < 0.6)  # many exact zeros (slack)
    force[:5] = 0.0
    side, each = 1.0, []
    for value in force:
        side = pulled_side(side, float(value))
        each.append(side)
    assert np.array_equal(pulled_sides(force), np.array(each))
    assert np.all(np.array(each)[:5] == 1.0)
