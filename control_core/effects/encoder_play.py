"""``encoder_play``: a play between a pair's tendon and its encoder, set by the direction of motion.

Everything of the effect is here (``control_core.effects.base.Effect``); its operators are
:mod:`.play`'s. The simulated world's encoder follows the tendon through the play operator; a
declared model and the correction layer add back the half play on the side of the reading's
latest motion (offline with the crossing ramped, causally in the layer); the residual analysis
fits its width on either pair; the report plots the residual against the motion.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from control_core.config import Field

from .base import Array, CorrectionTerm, Effect, Fit, Parameter, Shaft, Signals
from .play import MotionSide, motion_direction, play

PHYSICS = (
    "A play of width b (m) in the drive of one tendon pair between the tendon and its encoder, "
    "whose side is set by the direction of motion: gear backlash between a motor and its "
    "capstan, or a loose encoder coupling. The encoder follows the tendon length through a "
    "play operator, e = min(max(e_prev, q - b/2), q + b/2): while the tendon moves the "
    "reading is b/2 behind the motion, and after each reversal it stands still for a travel "
    "b. The arm's dynamics are unchanged; only the reading is off, by b/2 against the "
    "direction of the latest motion (where a force-sided backlash follows the pulling tendon "
    "instead: on a circle the motion and the force are a quarter period apart).")

BOUNDS = (0.0, 2e-3)  # m
MIN_SIZE = 2e-5  # m: 20 um, forty counts of the rig's 0.5 um encoder


def _pair(effects: Any) -> int:
    return int(effects.encoder_play_pair) - 1


class Follower(Shaft):
    """The play pair's encoder shaft, from the tendon at rest where the run starts."""

    def __init__(self, effects: Any) -> None:
        self.b, self.pair, self.e = effects.encoder_play, _pair(effects), None

    def follow(self, trace: Array) -> Array:
        out = trace.copy()
        e = trace[0, self.pair] if self.e is None else self.e
        for j in range(trace.shape[0]):
            e = play(e, trace[j, self.pair], self.b)
            out[j, self.pair] = e
        self.e = e
        return out


def declared_q(effects: Any, q: Array) -> Array:
    """q + (b/2) d_k on the play pair, d_k the direction of the reading's latest motion
    (:func:`.play.motion_direction`: right while the encoder moves; ramped across the travel b
    after a reversal, where the reading stands still)."""
    pair = _pair(effects)
    q = q.copy()
    q[:, pair] += 0.5 * effects.encoder_play * motion_direction(q[:, pair])
    return q


class Reading(CorrectionTerm):
    """(b/2) d added to the play pair's reading, d the direction of its latest motion, flipped
    once the reading has come back a hysteresis from its extreme (:class:`.play.MotionSide`;
    causal, so during the travel b after a reversal, where the reading stands still, the side
    is the old one)."""

    def __init__(self, effects: Any) -> None:
        self.b, self.pair = effects.encoder_play, _pair(effects)
        self.reset()

    def reset(self) -> None:
        self.side = MotionSide()

    def encoders(self, q: Array) -> Array:
        self.side.step(float(q[self.pair]))
        q[self.pair] += 0.5 * self.b * self.side.side
        return q


def fitted(effects: Any, x: float, pair: int) -> dict[str, float]:
    return {"encoder_play": x, "encoder_play_pair": pair}


def regressor(run: Any, signals: Signals) -> tuple[Array, str]:
    return (np.gradient(run.q, run.t, axis=0),
            "dq (m/s): the play's side follows the direction of motion")


EFFECT = Effect(
    name="encoder_play", physics=PHYSICS,
    parameters=(Parameter("encoder_play", "play", Field("length", lo=0.0, hi=0.01, default=0.0),
                          plant_schema=Field("length", lo=0.0, hi=0.01)),
                Parameter("encoder_play_pair", "pair", Field(kind="int", lo=1, hi=2, default=1),
                          default=1, size=False)),
    combine="one", compiled=False, refusal="the plant has an encoder play",
    shaft=Follower, declared_q=declared_q,
    fit=Fit("play_m", "kinematic", BOUNDS, fitted, MIN_SIZE, paired=True),
    correction=Reading, regressor=regressor)
