"""The declared Dahl/capstan friction integrated *between* the log's rows.

A log row every 16.7 ms (60 Hz) sees only the net displacement of each cycle. Under a chattering
controller the motion reverses inside a cycle; a Dahl state whose presliding travel f_c / sigma
(~0.1 mm) is shorter than a cycle's travel then changes by a large part of f_c within a row, and
an update on the row's net displacement misses it (CONVENTIONS.md: the law turns stiff where
f_c passes through zero, so the bound |f| <= f_c must be kept at every step).

Here each row is cut into ``substeps`` equal sub-steps along a path that follows the motion
within the row:

* **encoder path**: the cubic Hermite interpolant of q through the rows, with slopes the logged
  velocities ``dq`` corrected for their lag (below). A held tension gives a nearly constant
  acceleration within a cycle (the force jumps only at the rows), i.e. a quadratic q(t) whose
  velocity may change sign within the row: the Hermite cubic, which matches q and dq at both
  rows, follows it, where a line or a smoothing spline through q alone cannot (their reversals
  fall at the rows).
* **velocity lag**: a drive's velocity is an estimate, e.g. the difference of the encoder over
  a short window w, which reads v(t - w / 2). The lag tau is estimated from the data as the one
  that makes the Hermite cubic closest to constant acceleration in each row (its cubic
  coefficient, 2 (q_k - q_{k+1}) + h (m_k + m_{k+1}), is linear in tau), with
  m_k = dq_k + tau (dq_k - dq_{k-1}) / h, bounded to [0, h / 2]. On the simulated rig (5 ms
  window) it finds 2.5-3.2 ms; on exact velocities 0.5 ms.
* **tension path**: the tension acting over each sub-step (the held command, or its delayed
  timeline), so f_c = T_pull (1 - exp(-mu theta)) follows theta along the sub-steps.

Each sub-step is the physics kernel's exact Dahl update at fixed f_c (|f| <= f_c kept). Measured
against the simulator's own 1 ms friction state (experiment robot, free-space circle x2, 40 s;
``python experiments/design_choices.py --only 4``): a clean SMC run on the rig plant, 0.108 N RMS
with one update per row, about 5 mN with 16 sub-steps on this path; a clean AFSMC run 4 mN and
2 mN.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from control_core import physics
from control_core.robot import Robot

Array = NDArray[np.float64]

SUBSTEPS = 16  # per row: at 60 Hz about 1 ms, the simulator's own step


def velocity_lag(t: Array, q: Array, dq: Array) -> float:
    """The lag tau (s) of the logged velocities: least squares on the rows' departure from a
    constant acceleration within each row (module docstring), bounded to [0, h / 2]."""
    h = np.diff(t)[:, None]
    slope = np.vstack([np.zeros((1, 2)), np.diff(dq, axis=0) / h])  # dq's backward slope
    base = h * (dq[:-1] + dq[1:]) - 2.0 * np.diff(q, axis=0)
    gain = h * (slope[:-1] + slope[1:])
    denominator = float(np.sum(gain * gain))
    if not denominator > 0.0:
        return 0.0
    tau = -float(np.sum(base * gain)) / denominator
    return float(min(max(tau, 0.0), 0.5 * float(np.median(h))))


def row_slopes(t: Array, q: Array, dq: Array | None) -> Array:
    """The velocities at the rows the encoder path uses: the logged ones, lag-corrected; without
    logged velocities, those of scipy's C2 cubic spline through q (reversals then fall near the
    rows, a coarser path)."""
    if dq is None:
        from scipy.interpolate import CubicSpline

        return CubicSpline(t, q, axis=0)(t, 1)
    tau = velocity_lag(t, q, dq)
    h = np.diff(t)[:, None]
    return np.vstack([dq[:1], dq[1:] + tau * np.diff(dq, axis=0) / h])


def hermite_path(t: Array, q: Array, slopes: Array, substeps: int) -> tuple[Array, Array]:
    """Times (n-1) m + 1 and positions ((n-1) m + 1, 2) of the cubic Hermite interpolant at m
    equal sub-steps per row (row k is fine index k m)."""
    m = int(substeps)
    s = np.arange(m) / m  # fraction of the row at each sub-step's start
    h = np.diff(t)
    h00 = 2 * s ** 3 - 3 * s ** 2 + 1
    h10 = s ** 3 - 2 * s ** 2 + s
    h01 = -2 * s ** 3 + 3 * s ** 2
    h11 = s ** 3 - s ** 2
    p0, p1 = q[:-1, None, :], q[1:, None, :]
    m0, m1 = slopes[:-1, None, :] * h[:, None, None], slopes[1:, None, :] * h[:, None, None]
    inner = (h00[None, :, None] * p0 + h10[None, :, None] * m0 + h01[None, :, None] * p1
             + h11[None, :, None] * m1)
    times = (t[:-1, None] + h[:, None] * s[None, :]).reshape(-1)
    return (np.append(times, t[-1]), np.vstack([inner.reshape(-1, 2), q[-1:]]))


@njit(cache=True)
def _integrate(q: np.ndarray, pull: np.ndarray, f0: np.ndarray, sigma: float,
               alpha: float) -> np.ndarray:
    """Dahl state at every fine point: an exact update per sub-step at that step's f_c."""
    out = np.empty_like(q)
    out[0, 0], out[0, 1] = f0[0], f0[1]
    f1, f2 = f0[0], f0[1]
    for j in range(q.shape[0] - 1):
        f1 = physics.dahl_update(f1, q[j + 1, 0] - q[j, 0], pull[j, 0], sigma, alpha)
        f2 = physics.dahl_update(f2, q[j + 1, 1] - q[j, 1], pull[j, 1], sigma, alpha)
        out[j + 1, 0], out[j + 1, 1] = f1, f2
    return out


def friction_path(robot: Robot, t: Array, q: Array, tensions_at: Array, slopes: Array,
                  substeps: int = SUBSTEPS, f0: Array | None = None) -> tuple[Array, Array]:
    """The declared friction (N) at the fine points of :func:`hermite_path`: returns (times,
    f ((n-1) m + 1, 2)); row k is f[k m]. ``tensions_at`` ((n-1) m, 4) are the tensions acting
    over each sub-step; f_c of a sub-step is taken at its end (theta there), as the simulator
    does (Eq. B.2)."""
    friction = robot.friction
    times, path = hermite_path(t, q, slopes, substeps)
    if friction is None:
        return times, np.zeros_like(path)
    theta = np.hypot(path[1:, 0], path[1:, 1]) / robot.R
    pull = (np.maximum(tensions_at[:, :2], tensions_at[:, 2:])
            * (1.0 - np.exp(-float(friction.mu) * theta))[:, None])
    start = np.zeros(2) if f0 is None else np.asarray(f0, dtype=float).reshape(2)
    values = _integrate(np.ascontiguousarray(path), np.ascontiguousarray(pull), start,
                        float(friction.sigma), float(friction.alpha))
    return times, values


def substep_count(substeps: int) -> int:
    if not (isinstance(substeps, (int, np.integer)) and 1 <= substeps <= 1000):
        raise ValueError(f"substeps must be an integer in 1..1000, got {substeps!r}")
    return int(substeps)


__all__ = ["SUBSTEPS", "friction_path", "hermite_path", "row_slopes", "substep_count",
           "velocity_lag"]
