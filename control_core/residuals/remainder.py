"""What an answer leaves: the remainder of the final model on held-out blocks, per channel.

Called by ``tdcr residual`` (:func:`app.studies.residual.analyse`) and the confusion study
after the attribution and the greedy search, whatever they answered. Per channel (kinematic,
force) the held-out residual of the final model (every row from the model fitted without its
block; the declared model itself when no effect was named) is put to the test that decides
``unexplained`` on the declared model (:func:`.attribution.structured_residual`): can a
generic linear model of the state predict it on held-out blocks, significantly (one-sided
Diebold-Mariano, alpha / 2 over the two channels) and by at least ``min_score`` of its mean
square? If so, structure is left that the named effects do not explain, and the answer is not
complete. What it follows most is the regressor group (position, bend direction, velocity,
tension, time, one frequency) with the largest held-out cut alone; that is description, not
the decision.

The force channel is judged on the blocks where the declared model predicts the generalized
force better than zero does (:func:`.attribution.force_skill`), the kinematic channel where
the tracker gave samples; a channel with neither has no skill and does not count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy import signal

from .attribution import (RunData, _squared, _state_features, channel_residual, force_skill,
                          held_out_prediction)
from .model_residuals import DEFAULT_WINDOW_S

Array = np.ndarray
CHANNELS = ("kinematic", "force")
UNITS = {"kinematic": (1e3, "mm"), "force": (1.0, "N")}


@dataclass
class ChannelRemainder:
    channel: str
    has_skill: bool  # the channel judges anything (tracker samples; force skill)
    declared_rms: float  # of the declared model's residual, mm or N
    remainder_rms: float  # of the final model's held-out residual, mm or N
    removed: float  # share of the declared model's mean square the named effects removed
    structured: bool
    score: float  # held-out cut of the remainder's MSE by the generic state model
    p_value: float
    follows: str | None  # the regressor group with the largest held-out cut, if >= min_score
    follows_scores: dict[str, float]
    frequency_hz: float  # the remainder's periodogram peak (the "frequency" group's)

    def as_dict(self) -> dict:
        return {"has_skill": self.has_skill, "declared_rms": self.declared_rms,
                "remainder_rms": self.remainder_rms, "removed": self.removed,
                "structured": self.structured, "score": self.score, "p_value": self.p_value,
                "follows": self.follows, "follows_scores": self.follows_scores,
                "frequency_hz": self.frequency_hz, "unit": UNITS[self.channel][1]}


def _peak_frequency(t: Array, residual: Array) -> float:
    """The frequency (Hz) of the largest periodogram peak of an (n, 2) residual (NaN rows as
    its mean), above the lowest two bins (a drift is the ``time`` group's)."""
    values = np.where(np.isfinite(residual), residual, np.nan)
    values = values - np.nanmean(values, axis=0)
    values = np.nan_to_num(values)
    f, power = signal.periodogram(values, fs=1.0 / float(np.median(np.diff(t))), axis=0)
    power = power.sum(axis=1)
    if f.size < 4:
        return math.nan
    k = 2 + int(np.argmax(power[2:]))
    return float(f[k])


def regressor_groups(run: RunData, frequency: float) -> dict[str, Array]:
    """What a remainder may follow, each with an offset column: the encoders (position), the
    bend direction (cos, sin of phi = atan2(-q2, -q1), CONVENTIONS.md), the velocity and its
    sign, the generalized force and sgn(dq) |Q| (tension), a linear trend (time), and a
    sinusoid at ``frequency``."""
    q, t = run.q, run.t
    ones = np.ones(t.size)
    dq = np.gradient(q, t, axis=0)
    force = run.tensions[:, 2:] - run.tensions[:, :2]
    phi = np.arctan2(-q[:, 1], -q[:, 0])
    groups = {"position": [ones, *q.T], "bend direction": [ones, np.cos(phi), np.sin(phi)],
              "velocity": [ones, *dq.T, *np.sign(dq).T],
              "tension": [ones, *force.T, *(np.sign(dq) * np.abs(force)).T],
              "time": [ones, (t - t[0]) / max(t[-1] - t[0], 1e-9)]}
    if math.isfinite(frequency) and frequency > 0.0:
        groups["frequency"] = [ones, np.cos(2 * math.pi * frequency * t),
                               np.sin(2 * math.pi * frequency * t)]
    return {name: np.column_stack(columns) for name, columns in groups.items()}


def _rms(residuals: Sequence[Array], scale: float) -> float:
    loss = np.concatenate([_squared(r) for r in residuals])
    loss = loss[np.isfinite(loss)]
    return float(math.sqrt(loss.mean()) * scale) if loss.size else math.nan


def channel_remainder(runs: Sequence[RunData], channel: str, final: Sequence[Array],
                      blocks: list[list[Array]], *, alpha: float, min_score: float,
                      window_s: float = DEFAULT_WINDOW_S) -> ChannelRemainder:
    """The remainder of one channel: ``final`` holds per run the final model's held-out
    residual (the declared one when nothing was named)."""
    declared = [channel_residual(r.robot, r, channel, window_s) for r in runs]
    if channel == "force":  # judged where the declared model has skill
        judged = force_skill([r.robot for r in runs], runs, blocks, window_s)
        declared = [np.where(j[:, None], d, np.nan) for d, j in zip(declared, judged)]
        final = [np.where(j[:, None], f, np.nan) for f, j in zip(final, judged)]
    scale = UNITS[channel][0]
    finite = sum(int(np.all(np.isfinite(f), axis=1).sum()) for f in final)
    declared_ms = _rms(declared, 1.0) ** 2
    remainder_ms = _rms(final, 1.0) ** 2
    removed = 1.0 - remainder_ms / declared_ms if declared_ms > 0.0 else 0.0
    if finite < 100:
        return ChannelRemainder(channel, False, _rms(declared, scale), _rms(final, scale),
                                removed, False, 0.0, 1.0, None, {}, math.nan)
    score, p_value = held_out_prediction(final, [_state_features(r, channel) for r in runs],
                                         blocks)
    longest = int(np.argmax([r.t.size for r in runs]))
    frequency = _peak_frequency(runs[longest].t, final[longest])
    groups = [regressor_groups(r, frequency) for r in runs]
    scores = {name: held_out_prediction(final, [g[name] for g in groups], blocks)[0]
              for name in groups[0]}
    best = max(scores, key=scores.get)
    return ChannelRemainder(
        channel=channel, has_skill=True, declared_rms=_rms(declared, scale),
        remainder_rms=_rms(final, scale), removed=removed,
        structured=bool(p_value < alpha / len(CHANNELS) and score >= min_score),
        score=score, p_value=p_value, follows=best if scores[best] >= min_score else None,
        follows_scores=scores, frequency_hz=frequency)


def final_residuals(runs: Sequence[RunData], search, window_s: float = DEFAULT_WINDOW_S
                    ) -> dict[str, list[Array]]:
    """Per channel, per run: the held-out residual of the search's final model
    (:class:`.greedy.Search`), or the declared model's where ``search`` is None."""
    out = {}
    for channel in CHANNELS:
        def residual(robot, run, channel=channel):
            return channel_residual(robot, run, channel, window_s)

        out[channel] = ([residual(r.robot, r) for r in runs] if search is None
                        else search.held_out(runs, residual))
    return out


def remainder(runs: Sequence[RunData], blocks: list[list[Array]],
              final: dict[str, Sequence[Array]], *, alpha: float = 0.05,
              min_score: float = 0.3, window_s: float = DEFAULT_WINDOW_S
              ) -> tuple[bool, dict[str, ChannelRemainder]]:
    """``complete`` (no channel with skill has structure left) and the channels' remainders;
    ``final[channel]`` per run as in :func:`channel_remainder`."""
    out = {channel: channel_remainder(runs, channel, final[channel], blocks, alpha=alpha,
                                      min_score=min_score, window_s=window_s)
           for channel in CHANNELS}
    complete = not any(c.structured for c in out.values() if c.has_skill)
    return complete, out
