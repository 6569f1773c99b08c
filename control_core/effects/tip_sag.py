"""``tip_sag``: the tip sits below the constant-curvature arc's end, more where the arm bends
toward gravity. A test world's effect: no plant-file table, no model declares it, and no term of
the residual catalogue has its shape (tests/test_residual_remainder.py: what the analysis leaves
then). Everything of it is here (``control_core.effects.base.Effect``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from control_core.config import Field

from .base import Array, Effect, Parameter

PHYSICS = (
    "The backbone's own weight and the end effector's bend it beyond the constant-curvature "
    "arc: the tip sits below the arc's end, along gravity, by s0 + s1 (u . g) tanh(theta / "
    "0.05) (m), u the arm's bend direction and g gravity's direction in the base's xy plane, "
    "theta the bend. Where the arm bends toward gravity the weight's moment adds to the "
    "tendons' and the tip sags more, where it bends away less; a straight arm sags s0. The "
    "dynamics are the CC model's. The kinematic residual is then a vector along gravity whose "
    "length follows the bend direction: not one vector (a tip offset), not a function of the "
    "motion (a latency or a play).")


def tip_shift(effects: Any, q: Array, robot: Any) -> Array:
    """The sag at tendon lengths q (2,) (base xy, m): along gravity, zero without gravity."""
    g = np.asarray(robot.gravity_xyz[:2], dtype=float)
    norm = float(np.hypot(*g))
    if norm == 0.0:
        return np.zeros(2)
    down = g / norm
    theta = float(np.hypot(q[0], q[1])) / robot.R
    bend = -np.asarray(q, dtype=float) / max(float(np.hypot(q[0], q[1])), 1e-12)
    sag = effects.tip_sag + effects.tip_sag_bend * float(bend @ down) * math.tanh(
        theta / 0.05)
    return sag * down


_LENGTH = Field("length", lo=-0.05, hi=0.05, default=0.0)

EFFECT = Effect(
    name="tip_sag", physics=PHYSICS,
    parameters=(Parameter("tip_sag", "s0", _LENGTH), Parameter("tip_sag_bend", "s1", _LENGTH)),
    declared=False, plant_file=False, compiled=False, refusal="the plant has a tip sag",
    tip_shift=tip_shift)
