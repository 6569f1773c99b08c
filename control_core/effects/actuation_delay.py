"""``actuation_delay``: a commanded tension acts a fixed time after its command.

Everything of the effect is here (``control_core.effects.base.Effect``): its delay
(``ArmTerms.tension_delay``: the simulated world's tension timing, the declared model's, the
correction layer's Smith predictor), its residual fits (whole periods on the actuation channel,
a delay below one period on the force channel), the check that it is one delay over the run,
and its regressor.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from control_core.config import Field

from .base import Array, Definition, Effect, Evidence, Fit, Parameter, Signals
from .checks import halves, one_value

PHYSICS = (
    "A commanded tension reaches the tendon a fixed time d (s) after its command: the "
    "fieldbus, a PLC's cycle, an amplifier's processing (a lag, such as a motor's electrical "
    "time constant, is another behaviour). The arm's dynamics are unchanged, and the "
    "tension cells measure what acts. The measured "
    "generalized force at t then equals the command of t - d, not the latest one: the "
    "actuation residual is the change of the command over d, zero while the command holds "
    "and largest where it changes fastest; and the arm answers to the command late.")

BOUNDS = (0.0, 0.1)  # s
MIN_SIZE = 2e-3  # s: an eighth of a 60 Hz log period; a choice, no physical floor argued
SHARE = 0.2  # the halves' delays may differ by 20 % of the whole run's


def terms(effects: Any) -> dict[str, float]:
    return {"tension_delay": effects.actuation_delay}


def fitted(effects: Any, x: float) -> dict[str, float]:
    return {"actuation_delay": x}


def below_a_period(period: float) -> tuple[Fit, ...]:
    """The delay below one log period, fitted on the force channel: the actuation channel
    cannot see it (the tension measured at t_k is the last command either way), the measured
    motion can (it answers to the switching instants t_j + d, which the force residual's
    kernel places continuously). Above a period the force channel sees only the delay modulo
    the period; the actuation channel's step gives the whole periods."""
    return (Fit("delay_s", "force", (0.0, period), fitted, MIN_SIZE, pin_high=False),)


def check(evidence: Evidence, x: float) -> Definition:
    """One delay over the run: fitted on each half in time (each run, with several), within
    ``max(MIN_SIZE, SHARE d, one log period)``: the actuation channel gives the whole periods
    exactly; the phase within one is the force channel's, which a loop oscillating under the
    delay can leave unresolved in a part."""
    fits = [float(evidence.fit(masks)) for masks in halves(evidence.runs)]
    period = float(np.median(np.diff(evidence.runs[0].t)))
    tolerance = max(MIN_SIZE, SHARE * abs(float(x)), period)
    return one_value("actuation_delay", fits, tolerance, "the same delay over the run", 1e3,
                     "ms", "one delay", "fits_s")


def regressor(run: Any, signals: Signals) -> tuple[Array, str]:
    commanded = run.command[:, 2:] - run.command[:, :2]
    return np.vstack([np.zeros((1, 2)), np.diff(commanded, axis=0)]), "change of commanded Q (N)"


EFFECT = Effect(
    name="actuation_delay", physics=PHYSICS, rank=10,
    parameters=(Parameter("actuation_delay", "delay", Field("time", lo=0.0, hi=1.0, default=0.0),
                          plant_schema=Field("time", lo=0.0, hi=1.0)),),
    compiled=False, refusal="the plant has an actuation delay", terms=terms,
    fit=Fit("delay_s", "actuation", BOUNDS, fitted, MIN_SIZE), variants=below_a_period,
    check=check, regressor=regressor)
