"""``tip_payload``: a point mass at the tip that the model does not know of.

Everything of the effect is here (``control_core.effects.base.Effect``): its mass in the arm's
dynamics (``ArmTerms.tip_mass``: the simulated world's, the controllers' and the analysis's
model), its residual fit on the force channel, the check that it is one mass over the run, and
its regressor.
"""

from __future__ import annotations

from typing import Any

from control_core.config import Field

from .base import Array, Definition, Effect, Evidence, Fit, Parameter, Signals
from .checks import halves, one_value

PHYSICS = (
    "A point mass m (kg) at the arm's tip that the model does not have: a tool, a camera, a "
    "clamp, a weight hung there. It adds m times gravity at the tip to the generalized "
    "forces, and its inertia to the tip's. The encoders, the tensions and the tracker are "
    "unchanged; the tendons must hold the arm against the heavier tip, so the force residual "
    "is about -m J_tip^T g (its inertia's part is small at the arm's accelerations): it "
    "follows the bend direction against gravity, at rest as in motion.")

BOUNDS = (0.0, 0.3)  # kg
MIN_SIZE = 2e-3  # kg: a choice of the catalogue's, no physical floor argued
SHARE = 0.2  # the halves' masses may differ by 20 % of the whole run's


def terms(effects: Any) -> dict[str, float]:
    return {"tip_mass": effects.tip_payload}


def fitted(effects: Any, x: float) -> dict[str, float]:
    """The model's payload with x (kg) more."""
    return {"tip_payload": effects.tip_payload + x}


def check(evidence: Evidence, x: float) -> Definition:
    """One mass over the run: fitted on each half in time (each run, with several), within
    ``max(MIN_SIZE, SHARE |m|)``; a load switched on during a run and not recorded is then not
    reported as its average."""
    fits = [float(evidence.fit(masks)) for masks in halves(evidence.runs)]
    tolerance = max(MIN_SIZE, SHARE * abs(float(x)))
    return one_value("tip_payload", fits, tolerance, "one mass over the run", 1e3, "g",
                     "one mass", "fits_kg", ": a load that changed during the run?")


def regressor(run: Any, signals: Signals) -> tuple[Array, str]:
    return signals.tip_gravity(), "-J_tip^T g (N/kg)"


EFFECT = Effect(
    name="tip_payload", physics=PHYSICS, rank=40,
    parameters=(Parameter("tip_payload", "mass", Field("mass", lo=0.0, hi=1.0, default=0.0),
                          plant_schema=Field("mass", lo=0.0, hi=1.0)),),
    terms=terms, fit=Fit("mass_kg", "force", BOUNDS, fitted, MIN_SIZE), check=check,
    regressor=regressor)
