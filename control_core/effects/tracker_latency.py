"""``tracker_latency``: the tracker reports the tip as it was a fixed time earlier.

Everything of the effect is here (``control_core.effects.base.Effect``): its delay
(``tracker_delay``), which the simulated world's tracker, the declared model's tip and the
correction layer's tracker shift each apply; its residual fit; its regressor.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from control_core.config import Field

from .base import Array, Effect, Fit, Parameter, Signals

PHYSICS = (
    "The tracker reports the tip as it was a fixed time l (s) earlier: the camera's exposure, "
    "its processing and its transport take that long, and the sample is stamped when it "
    "arrives. The arm, its encoders and its tensions are unchanged. A tracked tip then lags "
    "the tip of the encoders by l, so the kinematic residual is about -l times the tip's "
    "velocity: zero at rest, largest where the arm moves fastest, and its sign follows the "
    "direction of motion.")

BOUNDS = (0.0, 0.1)  # s
MIN_SIZE = 2e-3  # s: below it, less than an eighth of a 60 Hz period


def tracker_delay(effects: Any) -> float:
    return effects.tracker_latency


def fitted(effects: Any, x: float) -> dict[str, float]:
    return {"tracker_latency": x}


def regressor(run: Any, signals: Signals) -> tuple[Array, str]:
    return np.gradient(run.tip, run.t, axis=0), "tip velocity (m/s)"


EFFECT = Effect(
    name="tracker_latency", physics=PHYSICS,
    parameters=(Parameter("tracker_latency", "latency",
                          Field("time", lo=0.0, hi=1.0, default=0.0),
                          plant_schema=Field("time", lo=0.0, hi=1.0)),),
    compiled=False, refusal="the plant has a tracker latency", tracker_delay=tracker_delay,
    fit=Fit("latency_s", "kinematic", BOUNDS, fitted, MIN_SIZE), regressor=regressor)
