"""Jerk-limited reference: the FIR smoother of Biagiotti & Melchiorri (Control Eng. Practice 2012).

The paper's largest tracking errors occur "at points where there is a discontinuity in desired
velocities", and it names motion planning that avoids jerk as future work (Sec. 3.5). Following
Biagiotti & Melchiorri, "FIR filters for online trajectory planning with time- and
frequency-domain specifications", the base reference ``p0(t)`` is passed through three moving
averages ``M_T f(t) = (1/T) int_{t-T}^{t} f`` of windows ``T1 >= T2 >= T3``:

    p = M3 M2 M1 p0,   v = M3 M2 M1 v0 = M3 M2 D1 p0,   a = D3 (M2 M1 v0),   j = D3 D2 D1 p0,

with ``D_T f(t) = (f(t) - f(t - T)) / T`` the exact derivative of ``M_T f``: the velocity is the
filtered base velocity and the acceleration the derivative of the last-but-one stage's
velocity. Each filter adds one order of continuity: ``p0`` is continuous with velocity jumps, so
``v``, ``a`` and the jerk ``j`` of the output are continuous, and the snap is bounded. The
filters are causal, so the output starts exactly at ``p0(0)``, lags the base by
``(T1 + T2 + T3) / 2`` and reaches the end point ``T1 + T2 + T3`` after the base does (the
duration grows by that sum).

Bounds (rigorous, from the base's velocity jumps ``dv_k`` and its acceleration bound ``A`` between
jumps; ``v0`` = jump part + a part with derivative ``|a_s| <= A``):

* jerk ``|j| <= max_{(t-T1-T2, t]} sum |dv_k| / (T1 T2) + 2 A / T1``: a jump ``dv`` alone gives
  the double-S profile with ``|a| <= |dv| / T1`` and ``|j| <= |dv| / (T1 T2)``;
* acceleration ``|a| <= max_{(t-T1, t]} sum |dv_k| / T1 + A``;
* deviation from the base path ``<= V_max E|X - (T1+T2+T3)/2|``, ``X = U1 + U2 + U3`` with
  ``U_i`` uniform on ``[0, T_i]``: the output is a kernel-weighted mean of base points, each at
  most ``V_max |tau - mean|`` from ``p0(t - mean)``, which lies on the base path. This is the
  bound on how much a corner is cut.

Frequency domain (the paper's second specification): ``M_T`` has zeros at ``k / T`` Hz, so a
window equal to the period of a lightly damped mode of the arm cancels its excitation by the
reference.

Numerics: the filters run on a uniform grid of step ``h <= 1 ms`` that divides every window (the
windows must be whole multiples of 0.1 ms). ``v1 = D1 p0``, ``a2 = D2 v1``, ``a3 = D3 v2`` and
``j = D3 a2`` are exact differences of grid values; the moving averages use the trapezoidal rule
on a continuous, piecewise-smooth integrand, whose error is O(h^2) and dominated by the cells
holding a corner (about h^2 |dv| / (8 T1)). Between nodes ``p``, ``v`` and ``a`` are cubic Hermite
interpolants using ``v``, ``a`` and ``j``; this adds less than the node error. Accuracy against a
10x finer grid (h = 0.1 ms) for the bundled paths at periods 20 s and 6 s: p within 1e-7 m,
v within 5e-7 m/s, a within 5e-6 m/s^2 (tests/test_trajectories.py checks these figures); the jerk
at the nodes is exact to round-off, as it is a difference of base positions.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .trajectories import Trajectory, as_times

MAX_GRID_STEP = 1e-3  # s: the internal grid is at most 1 ms
WINDOW_QUANTUM = 1e-4  # s: windows are whole multiples of 0.1 ms, so a grid <= 1 ms divides them


def _grid(windows: Sequence[float], max_step: float) -> tuple[float, tuple[int, int, int]]:
    """The largest step ``h <= max_step`` (1 ms / k) that divides every window, and the counts."""
    for k in range(1, 11):
        h = max_step / k
        counts = [w / h for w in windows]
        if all(abs(c - round(c)) < 1e-6 * max(c, 1.0) for c in counts):
            return h, tuple(int(round(c)) for c in counts)  # type: ignore[return-value]
    raise ValueError(f"smoothing windows {tuple(windows)} s must be whole multiples of "
                     f"{WINDOW_QUANTUM * 1e3:g} ms")


def _moving_average(f: np.ndarray, n: int, h: float) -> np.ndarray:
    """Trapezoidal ``M_T f`` (T = n h) on a grid whose first value extends into the past."""
    F = np.concatenate([np.zeros((1, f.shape[1])), np.cumsum(0.5 * h * (f[1:] + f[:-1]), axis=0)])
    shifted = np.empty_like(F)
    shifted[n:] = F[:-n]
    # Before the grid the signal equals f[0] (the base holds still before t = 0).
    shifted[:n] = (np.arange(n) - n)[:, None] * h * f[0]
    return (F - shifted) / (n * h)


def _difference(f: np.ndarray, n: int, h: float) -> np.ndarray:
    """``D_T f = (f(t) - f(t - T)) / T`` (T = n h), the exact derivative of ``M_T f``."""
    shifted = np.empty_like(f)
    shifted[n:] = f[:-n]
    shifted[:n] = f[0]
    return (f - shifted) / (n * h)


def mean_abs_deviation(windows: Sequence[float]) -> float:
    """``E|X - E X|`` (s) for ``X`` the sum of independent uniforms on ``[0, T_i]``.

    ``X = U1 + Y`` with ``Y = U2 + U3`` (trapezoidal density): ``E|U1 - d|`` is a quadratic in
    ``d`` on ``[0, T1]`` and linear outside, so the integral over ``Y`` is a sum of polynomial
    pieces, each integrated exactly by 3-point Gauss-Legendre (no cancellation for any ratio).
    """
    t1, t2, t3 = sorted((float(w) for w in windows), reverse=True)
    c = 0.5 * (t1 + t2 + t3)
    nodes, weights = np.polynomial.legendre.leggauss(3)
    cuts = np.unique(np.clip([0.0, t3, t2, t2 + t3, c, c - t1], 0.0, t2 + t3))
    total = 0.0
    for lo, hi in zip(cuts[:-1], cuts[1:]):
        y = 0.5 * (hi - lo) * nodes + 0.5 * (hi + lo)
        density = np.minimum.reduce([y / (t2 * t3), np.full_like(y, 1.0 / t2),
                                     (t2 + t3 - y) / (t2 * t3)])
        d = c - y
        inner = np.where((d >= 0.0) & (d <= t1), (d * d + (t1 - d) ** 2) / (2.0 * t1),
                         np.abs(0.5 * t1 - d))
        total += 0.5 * (hi - lo) * float(np.sum(weights * inner * density))
    return total


def _max_window_sum(times: np.ndarray, sizes: np.ndarray, window: float) -> float:
    """Largest sum of ``sizes`` whose ``times`` fit in one closed interval of length ``window``."""
    order = np.argsort(times)
    times, sizes = times[order], sizes[order]
    best, lo, running = 0.0, 0, 0.0
    for hi in range(times.size):
        running += sizes[hi]
        while times[hi] - times[lo] > window * (1.0 + 1e-12):
            running -= sizes[lo]
            lo += 1
        best = max(best, running)
    return best


def _hermite(y0: np.ndarray, y1: np.ndarray, d0: np.ndarray, d1: np.ndarray, u: np.ndarray,
             h: float) -> np.ndarray:
    u = u[:, None]
    u2, u3 = u * u, u * u * u
    return ((2 * u3 - 3 * u2 + 1) * y0 + (u3 - 2 * u2 + u) * h * d0
            + (-2 * u3 + 3 * u2) * y1 + (u3 - u2) * h * d1)


class SmoothTrajectory(Trajectory):
    """``base`` passed through three moving averages of windows ``T1 >= T2 >= T3`` (s)."""

    def __init__(self, base: Trajectory, windows: Sequence[float] = (0.3, 0.15, 0.075), *,
                 max_step: float = MAX_GRID_STEP) -> None:
        windows = tuple(float(w) for w in windows)
        if len(windows) != 3 or not all(math.isfinite(w) and w > 0.0 for w in windows):
            raise ValueError(f"smoothing needs three positive windows in s, got {windows!r}")
        if not windows[0] >= windows[1] >= windows[2]:
            raise ValueError(f"smoothing windows must satisfy T1 >= T2 >= T3, got {windows} s")
        if not (0.0 < max_step <= MAX_GRID_STEP):
            raise ValueError(f"max_step must be in (0, {MAX_GRID_STEP}] s, got {max_step!r}")
        h, counts = _grid(windows, max_step)
        self.base = base
        self.windows = windows
        self.name = f"{base.name} (smoothed)"
        self.grid_step = h
        self._counts = counts
        self._pad = sum(counts)  # grid nodes before t = 0, where the base holds still
        self._duration = base.duration + h * self._pad
        self._start = np.array(base.start_point, dtype=float)
        self._end = np.array(base.end_point, dtype=float)
        n_nodes = self._pad + int(math.ceil(self._duration / h)) + 2
        self._t = (np.arange(n_nodes) - self._pad) * h
        self._p, self._v, self._a, self._j = self._filter(base.sample_many(self._t)[0])

    def _filter(self, p0: np.ndarray) -> tuple[np.ndarray, ...]:
        h, (n1, n2, n3) = self.grid_step, self._counts
        # Filtering p0 - p0(0) keeps the cumulative sums small (less round-off).
        offset = p0[0].copy()
        p0 = p0 - offset
        p1, v1 = _moving_average(p0, n1, h), _difference(p0, n1, h)
        p2, v2, a2 = _moving_average(p1, n2, h), _moving_average(v1, n2, h), _difference(v1, n2, h)
        p3, v3 = _moving_average(p2, n3, h), _moving_average(v2, n3, h)
        a3, j3 = _difference(v2, n3, h), _difference(a2, n3, h)
        return p3 + offset, v3, a3, j3

    # ------------------------------------------------------------------ Trajectory interface

    @property
    def duration(self) -> float:
        return self._duration

    @property
    def delay(self) -> float:
        """Mean lag (s) of the output behind the base: (T1 + T2 + T3) / 2."""
        return 0.5 * self.grid_step * self._pad

    def sample_many(self, times: Sequence[float] | np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = as_times(times)
        P = np.empty((t.size, 2))
        V = np.zeros((t.size, 2))
        A = np.zeros((t.size, 2))
        before, after = t < 0.0, t >= self._duration
        inside = ~(before | after)
        P[before], P[after] = self._start, self._end
        if np.any(inside):
            P[inside], V[inside], A[inside] = self._interpolate(t[inside])
        return P, V, A

    def _locate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = t / self.grid_step
        k = np.minimum(np.floor(x).astype(int), self._t.size - 2 - self._pad)
        return k + self._pad, x - k

    def _interpolate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k, u = self._locate(t)
        h, p, v, a, j = self.grid_step, self._p, self._v, self._a, self._j
        return (_hermite(p[k], p[k + 1], v[k], v[k + 1], u, h),
                _hermite(v[k], v[k + 1], a[k], a[k + 1], u, h),
                _hermite(a[k], a[k + 1], j[k], j[k + 1], u, h))

    def velocity_jumps(self) -> list[tuple[float, np.ndarray]]:
        return []  # three filters on a continuous p0: v, a and j are continuous

    @property
    def max_speed(self) -> float:
        return float(np.max(np.linalg.norm(self._v, axis=1)))

    @property
    def max_acceleration(self) -> float:
        return float(np.max(np.linalg.norm(self._a, axis=1)))

    # ------------------------------------------------------------------ bounds and measures

    def _jump_sum(self, window: float) -> float:
        jumps = self.base.velocity_jumps()
        if not jumps:
            return 0.0
        times = np.array([t for t, _ in jumps])
        sizes = np.array([float(np.linalg.norm(dv)) for _, dv in jumps])
        return _max_window_sum(times, sizes, window)

    @property
    def jerk_bound(self) -> float:
        """Analytic bound (m/s^3) on |jerk|: max windowed jump sum / (T1 T2) + 2 A / T1."""
        t1, t2, _ = self.windows
        return self._jump_sum(t1 + t2) / (t1 * t2) + 2.0 * self.base.max_acceleration / t1

    @property
    def acceleration_bound(self) -> float:
        """Analytic bound (m/s^2) on |a|: max jump sum within T1 / T1 + A."""
        t1 = self.windows[0]
        return self._jump_sum(t1) / t1 + self.base.max_acceleration

    @property
    def deviation_bound(self) -> float:
        """Analytic bound (m) on the distance to the base path: V_max E|X - E X|."""
        return self.base.max_speed * mean_abs_deviation(self.windows)

    @property
    def max_jerk(self) -> float:
        """Largest |jerk| (m/s^3) on the grid (exact at the nodes; j is continuous between)."""
        return float(np.max(np.linalg.norm(self._j, axis=1)))

    @property
    def max_deviation(self) -> float:
        """Largest distance (m) of the grid's positions from the base path (corner cutting)."""
        return float(np.max(self.base.distance_to_path(self._p)))
