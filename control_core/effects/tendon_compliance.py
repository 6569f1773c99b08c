"""``tendon_compliance``: each tendon stretches under its tension between motor and arm.

Everything of the effect is here (``control_core.effects.base.Effect``): its series stiffness
(``ArmTerms.stiffness``: what the simulated world's motor-side encoders read, and what a
declared model and the correction layer take back out), its residual fit on the kinematic
channel (in 1/k, where the reading is linear) and its regressor.
"""

from __future__ import annotations

import math
from typing import Any

from control_core.config import Field, positive

from .base import Array, Effect, Fit, Parameter, Signals

PHYSICS = (
    "Each tendon stretches T / k under its tension T between its motor and the arm (k, N/m: "
    "the tendon's own elasticity over its length, a spring in its termination). With the "
    "encoders on the motor side and force-controlled amplifiers the arm's dynamics are "
    "unchanged, but the encoders read q_i + Q_i / (2 k), the pair's stretch difference: the "
    "kinematic residual follows the generalized force Q, not the motion.")

BOUNDS = (0.0, 1e-3)  # m/N, of 1/k: k >= 1000 N/m
# k <= 200 000 N/m: a stretch of 25 um or more at Q = 10 N; a choice of the catalogue's (the
# kinematic channel's floor is the tracker's noise, 0.15 mm a sample, averaged over the run)
MIN_SIZE = 1.0 / 2e5


def terms(effects: Any) -> dict[str, float]:
    return {"stiffness": effects.tendon_compliance}


def fitted(effects: Any, x: float) -> dict[str, float]:
    """The model's tendons with compliance x = 1/k (m/N; 0: rigid)."""
    return {"tendon_compliance": 1.0 / x if x > 0 else 0.0}


def stiffness(x: float) -> float:
    return 1.0 / x if x > 0 else math.inf


def regressor(run: Any, signals: Signals) -> tuple[Array, str]:
    return run.tensions[:, 2:] - run.tensions[:, :2], "Q = T_(i+2) - T_i (N)"


EFFECT = Effect(
    name="tendon_compliance", physics=PHYSICS, rank=20, combine="series",
    parameters=(Parameter("tendon_compliance", "stiffness",
                          Field("stiffness", lo=0.0, hi=1e9, default=0.0,
                                doc="series tendon stiffness k, 0 for rigid"),
                          plant_schema=positive("stiffness", hi=1e9)),),
    terms=terms, fit=Fit("stiffness_N_per_m", "kinematic", BOUNDS, fitted, MIN_SIZE,
                         to_si=stiffness), regressor=regressor)
