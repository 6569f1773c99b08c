"""``backlash``: a play in a pair's drive, taken up on the side of the tendon that pulls.

Everything of the effect is here (``control_core.effects.base.Effect``): its play
(``ArmTerms.play``: what the simulated world's encoders read, and what a declared model and the
correction layer take back out), its residual fit on either pair and its regressor. The play
set by the direction of motion instead is ``encoder_play``.
"""

from __future__ import annotations

from typing import Any

from control_core.config import Field

from .base import Array, Effect, Fit, Parameter, Signals

PHYSICS = (
    "A play of width b (m) in the drive of one tendon pair, taken up toward the tendon that "
    "pulls: a loose tendon termination, a sheath that shifts under load. The arm's dynamics "
    "are unchanged; the encoder reads q + (b/2) sgn(Q) on that pair, Q its generalized force, "
    "and the reading jumps by b whenever the pair changes its pulling tendon. The kinematic "
    "residual is then two levels b apart that switch with the sign of Q, not with the "
    "direction of motion (where ``encoder_play``'s do).")

BOUNDS = (0.0, 2e-3)  # m
MIN_SIZE = 2e-5  # m: 20 um, forty counts of the rig's 0.5 um encoder; a choice of the catalogue's


def terms(effects: Any) -> dict[str, float]:
    return {"play": effects.backlash, "play_pair": effects.backlash_pair}


def fitted(effects: Any, x: float, pair: int) -> dict[str, float]:
    return {"backlash": x, "backlash_pair": pair}


def regressor(run: Any, signals: Signals) -> tuple[Array, str]:
    return run.tensions[:, 2:] - run.tensions[:, :2], "Q = T_(i+2) - T_i (N)"


EFFECT = Effect(
    name="backlash", physics=PHYSICS, rank=30, combine="one",
    parameters=(Parameter("backlash", "play", Field("length", lo=0.0, hi=0.01, default=0.0),
                          plant_schema=Field("length", lo=0.0, hi=0.01)),
                Parameter("backlash_pair", "pair", Field(kind="int", lo=1, hi=2, default=1),
                          default=1, size=False)),
    terms=terms, fit=Fit("play_m", "kinematic", BOUNDS, fitted, MIN_SIZE, paired=True),
    regressor=regressor)
