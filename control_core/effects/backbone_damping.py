"""``backbone_damping``: a viscous damping of the backbone's bending that the model lacks.

Everything of the effect is here (``control_core.effects.base.Effect``): its damping in the
arm's dynamics (``ArmTerms.damping``: the simulated world's, the controllers' and the
analysis's model), its residual fit on the force channel and its regressor.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from control_core.config import Field

from .base import Array, Effect, Fit, Parameter, Signals

PHYSICS = (
    "A viscous damping D (N s/m) of the backbone's bending, in tendon space: the material's "
    "internal losses, a sheath or a fluid around the arm. It adds D dq to the left of the "
    "equations of motion. The encoders, tensions and tracker are unchanged; the tendons "
    "must pull D dq more to move the arm as it moves, so the force residual is about D dq: "
    "zero at rest, proportional to the tendons' velocity and along it.")

BOUNDS = (0.0, 50.0)  # N s/m
MIN_SIZE = 0.5  # N s/m: a choice of the catalogue's, no physical floor argued


def terms(effects: Any) -> dict[str, float]:
    return {"damping": effects.backbone_damping}


def fitted(effects: Any, x: float) -> dict[str, float]:
    """The model's damping with x (N s/m) more."""
    return {"backbone_damping": effects.backbone_damping + x}


def regressor(run: Any, signals: Signals) -> tuple[Array, str]:
    return np.gradient(run.q, run.t, axis=0), "dq (m/s)"


EFFECT = Effect(
    name="backbone_damping", physics=PHYSICS, rank=50,
    parameters=(Parameter("backbone_damping", "damping",
                          Field("damping", lo=0.0, hi=1e4, default=0.0),
                          plant_schema=Field("damping", lo=0.0, hi=1e4)),),
    terms=terms, fit=Fit("damping_N_s_per_m", "force", BOUNDS, fitted, MIN_SIZE),
    regressor=regressor)
