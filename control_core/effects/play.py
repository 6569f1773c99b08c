"""The play operators, written once for the simulator, the residual analysis and the correction
layer: a play is a dead band of width b between two parts of a drive, and which side of it is
taken up is all its state.

* Set by the direction of **motion** (``encoder_play``: a loose encoder coupling, gear backlash
  between a motor and its capstan): the follower e of a position q obeys the play operator
  ``e = min(max(e_prev, q - b/2), q + b/2)`` (:func:`play`), so it lags q by b/2 behind the
  motion and stands still for a travel b after each reversal. Seen from the follower's side,
  the side of the play is the direction of its latest motion, which :class:`MotionSide` tracks
  causally (flipping once the reading has come back ``PLAY_HYSTERESIS`` from its extreme, so a
  count's dither at rest does not flip it) and :func:`motion_direction` offline.
* Set by the **force** (``backlash``: the side that last pulled takes the play up): the side is
  sgn(Q) of the latest non-zero generalized force of the pair, +1 before any
  (:func:`pulled_side` per sample, compiled so the simulator's kernels call it too;
  :func:`pulled_sides` over a recorded series).
"""

from __future__ import annotations

import numpy as np
from numba import njit

PLAY_HYSTERESIS = 1e-6  # m: two counts of the rig's 0.5 um encoder


def play(e: float, q: float, b: float) -> float:
    """The play operator of width ``b``: the follower's new position after q moved to ``q``
    from a follower at ``e``."""
    return min(max(e, q - 0.5 * b), q + 0.5 * b)


class MotionSide:
    """The side of a play set by the direction of motion, causal, from a reading fed one sample
    at a time: ``side`` is +1 / -1, the direction of the latest motion (+1 before any)."""

    def __init__(self, hysteresis: float = PLAY_HYSTERESIS) -> None:
        self.hysteresis = hysteresis
        self.side, self.extreme = 1.0, None

    def step(self, value: float) -> str | None:
        """Feed the next reading: ``"extreme"`` if it moved on in the direction of ``side``,
        ``"flip"`` if it came back more than the hysteresis from the extreme (``side`` flips,
        the extreme starts again there), None otherwise."""
        if self.extreme is None:
            self.extreme = value
        if (value > self.extreme) if self.side > 0.0 else (value < self.extreme):
            self.extreme = value
            return "extreme"
        if abs(value - self.extreme) > self.hysteresis:
            self.side, self.extreme = -self.side, value
            return "flip"
        return None


def motion_direction(e: np.ndarray, hysteresis: float = PLAY_HYSTERESIS) -> np.ndarray:
    """:class:`MotionSide` over a whole reading ``e`` (n,), offline: between the first row at an
    extreme (where the motion reversed and the reading stopped) and the flip (where it moves
    again) the side goes linearly from one to the other - the play is being crossed then, at
    about the speed the motion had (offline, so the flip's row is known)."""
    out = np.empty(e.size)
    tracker, at = MotionSide(hysteresis), 0
    flips: list[tuple[int, int, float]] = []  # (row of the extreme, row of the flip, new side)
    for k, value in enumerate(e.tolist()):
        seen = tracker.step(value)
        if seen == "extreme":
            at = k
        elif seen == "flip":
            flips.append((at, k, tracker.side))
            at = k
        out[k] = tracker.side
    for start, end, new_side in flips:
        if end > start + 1:
            ramp = (np.arange(start, end) - start) / (end - start)
            out[start:end] = -new_side + 2.0 * new_side * ramp
    return out


@njit(cache=True)
def pulled_side(side: float, force: float) -> float:
    """The side of a force-set play after a sample of the pair's generalized force ``force``:
    its sign where it pulls (non-zero), else the side it had."""
    if force != 0.0:
        return 1.0 if force > 0.0 else -1.0
    return side


def pulled_sides(force: np.ndarray) -> np.ndarray:
    """:func:`pulled_side` along a series of forces (n,) from side +1: the sign of the latest
    non-zero force at each row."""
    sign = np.sign(force)
    held = np.maximum.accumulate(np.where(sign != 0.0, np.arange(sign.size), -1))
    return np.where(held >= 0, sign[np.maximum(held, 0)], 1.0)
