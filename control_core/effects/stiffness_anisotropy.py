"""``stiffness_anisotropy``: a backbone stiffer in one bending plane than in the other. A test
world's effect: no plant-file table, no model declares it, and no term of the residual catalogue
has its shape (tests/test_residual_remainder.py: what the analysis leaves then). Everything of
it is here (``control_core.effects.base.Effect``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from control_core.config import Field

from .base import Array, Effect, Parameter

PHYSICS = (
    "The backbone's bending stiffness in the plane of tendons 2 and 4 is (1 + a) times that in "
    "the plane of tendons 1 and 3: a cross-section that is not round (a flattened tube, a "
    "notch pattern, a spine). The arm then has an extra restoring force a E I / (L R^2) q_2 "
    "on pair 2, which a model with one E I lacks. It acts inside the arm, so the tension "
    "sensors do not see it; the force residual is proportional to q_2 alone, and a fitted "
    "E I scale (which acts on both pairs) cannot take it up.")


def arm_force(effects: Any, q: Array, robot: Any) -> Array:
    """The extra restoring force (N, actuator space) at tendon lengths q: pair 2's only."""
    extra = effects.stiffness_anisotropy * (robot.E * robot.I / (robot.L * robot.R * robot.R))
    return np.array([0.0, extra * float(q[1])])


EFFECT = Effect(
    name="stiffness_anisotropy", physics=PHYSICS,
    parameters=(Parameter("stiffness_anisotropy", "a", Field(lo=0.0, hi=1.0, default=0.0)),),
    declared=False, plant_file=False, compiled=False,
    refusal="the plant's backbone is anisotropic", arm_force=arm_force)
