"""The declared model's health while the arm runs: its residuals over the last seconds of
states, each against what the sensors' stated noise alone would give, and a one-line verdict.

Called by the console (every few seconds, on a thread of its own) and by a run's Rerun export,
never by the control loop. Two channels, as ``control_core.residuals.model_residuals`` defines them:

* **kinematic** (Eq. 2): ``e_k = p_k - p(q_k)``, the tracked tip minus the declared model's tip at
  the encoders. With only noise, each axis of ``e`` is the tracker's noise (stated RMS
  ``sigma_p`` per axis; the encoders' quantisation moves ``p(q)`` by far less), so
  ``S = sum |e_k|^2 / sigma_p^2`` is chi-square with ``2 n`` degrees of freedom.
* **force** (Eq. 9): ``r = Q - (M ddq + C dq + N + f)``, the generalised force the measured
  tensions give minus what the declared model needs along the measured motion. With only noise
  ``r`` is the tension sensors' noise on ``Q_i = T_{i+2} - T_i`` (``sqrt(2) sigma_T`` per pair),
  averaged by the differentiator's window: that band is an upper bound (the average shrinks it,
  so noise alone is called consistent), and neighbouring rows share a window, so the test
  counts one sample per window (``n_eff = span / window``).

A channel is *beyond noise* where the chi-square's p value is below ``ALPHA``; *steady* where
the window's mean residual carries at least half of its mean square (an offset, a constant
payload), otherwise it *varies*. Without a stated noise the band is unknown and no verdict is
given on that channel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from ..robot import Robot
from .model_residuals import DEFAULT_WINDOW_S, force_residual, kinematic_residual

ALPHA = 1e-3  # a false "beyond noise" once in a thousand windows of a consistent model
MIN_ROWS = 30  # rows a channel needs before it is judged


@dataclass(frozen=True)
class SensorNoise:
    """The sensors' stated noise (the plant file's, a rig's data sheet): RMS, SI units."""

    tracker: float  # m per axis
    tension: float  # N per load cell


@dataclass(frozen=True)
class ChannelHealth:
    """One residual over the window."""

    rms: float  # of the residual's norm (m or N)
    mean: tuple[float, float]  # the window's mean residual vector
    band: float | None  # the RMS noise alone gives (None: no stated noise)
    p_value: float | None  # of the chi-square against the band
    rows: int
    t: np.ndarray  # s, the rows' times (for a plot)
    norm: np.ndarray  # the residual's norm at each (m or N)

    @property
    def beyond(self) -> bool | None:
        return None if self.p_value is None else self.p_value < ALPHA

    @property
    def steady(self) -> bool:
        return float(np.hypot(*self.mean)) ** 2 >= 0.5 * self.rms ** 2


@dataclass(frozen=True)
class Health:
    kinematic: ChannelHealth | None  # None: too few tracked rows
    force: ChannelHealth | None  # None: too few rows for the differentiator
    verdict: str


def assess(robot: Robot, t: np.ndarray, q: np.ndarray, tensions: np.ndarray,
           tip: np.ndarray, noise: SensorNoise | None, *,
           window_s: float = DEFAULT_WINDOW_S) -> Health:
    """The health of ``robot`` (the declared model) over rows ``t`` (n,), ``q`` (n, 2),
    ``tensions`` (n, 4) and ``tip`` (n, 2, NaN where the tracker gave no sample)."""
    t, q = np.asarray(t, float), np.asarray(q, float)
    tensions, tip = np.asarray(tensions, float), np.asarray(tip, float)
    kinematic = _kinematic(robot, t, q, tip, noise)
    force = _force(robot, t, q, tensions, noise, window_s)
    return Health(kinematic, force, verdict(kinematic, force))


def _kinematic(robot: Robot, t, q, tip, noise) -> ChannelHealth | None:
    tracked = np.all(np.isfinite(tip), axis=1)
    if tracked.sum() < MIN_ROWS:
        return None
    e = kinematic_residual(robot, q[tracked], tip[tracked])
    band = None if noise is None or noise.tracker <= 0.0 else math.sqrt(2.0) * noise.tracker
    return _channel(t[tracked], e, band, len(e))


def _force(robot: Robot, t, q, tensions, noise, window_s: float) -> ChannelHealth | None:
    if t.size < MIN_ROWS or t[-1] - t[0] < 4 * window_s:
        return None
    residual = force_residual(robot, t, q, tensions, window_s=window_s)
    r, rows = residual.residual[residual.centred], t[residual.centred]
    band = None if noise is None or noise.tension <= 0.0 else 2.0 * noise.tension  # sqrt(2)^2
    independent = max(1, int((t[-1] - t[0]) / window_s))
    return _channel(rows, r, band, min(len(r), independent))


def _channel(t: np.ndarray, residual: np.ndarray, band: float | None,
             samples: int) -> ChannelHealth:
    """``band``: the RMS of the residual's norm under noise alone (two axes of sigma each)."""
    square = float(np.mean(np.sum(residual ** 2, axis=1)))
    p_value = None
    if band is not None:
        sigma_squared = band ** 2 / 2.0  # per axis
        p_value = float(chi2.sf(samples * square / sigma_squared, 2 * samples))
    mean = residual.mean(axis=0)
    return ChannelHealth(rms=math.sqrt(square), mean=(float(mean[0]), float(mean[1])),
                         band=band, p_value=p_value, rows=len(residual), t=t,
                         norm=np.linalg.norm(residual, axis=1))


def verdict(kinematic: ChannelHealth | None, force: ChannelHealth | None) -> str:
    """One line for the page: each channel beyond noise said with its size and shape."""
    said, unknown = [], []
    for name, channel, unit, scale in (("kinematic", kinematic, "mm", 1e3),
                                       ("force", force, "N", 1.0)):
        if channel is None:
            continue
        if channel.beyond is None:
            unknown.append(name)
        elif channel.beyond:
            shape = "steady" if channel.steady else "varying"
            said.append(f"{name} residual {channel.rms * scale:.2f} {unit}, {shape}: beyond "
                        f"noise ({channel.band * scale:.2f} {unit})")
    if said:
        return "; ".join(said)
    if kinematic is None and force is None:
        return "not enough data yet"
    if unknown:
        return f"no stated sensor noise: the {' and '.join(unknown)} residual not judged"
    return "model consistent: the residuals are within the sensors' noise"
