"""Residuals between a declared model and a recorded run (CONVENTIONS.md, ``tdcr-run/1``).

A recorded run gives, per control cycle k at time t_k, the encoder reading q_k, the measured
tendon tensions T_k (f1..f4) and, where the tracker gave a sample, the tip p_k. The *declared*
model is a :class:`~control_core.robot.Robot` (geometry, masses, E I, gravity) with its declared
friction ``robot.friction`` (``dahl_capstan`` or None) and the effects a corrected model declares
in ``robot.effects`` (robot file ``[model_effects]``, sidecar ``model_effects``): a tip payload and
a backbone damping enter the dynamics, a tendon compliance and a backlash the encoder reading
(:func:`declared_q`), a tracker latency the tip reading, an actuation delay the moment within a
cycle at which a new tension starts to act (a measured tension shows only the end of its cycle).
Whatever the data shows beyond that model is an undeclared effect; this module measures it three
ways:

* **kinematic** (Eq. 2): ``e_p,k = p_k - p(q_k)``, the measured tip minus the tip the encoders
  predict (:func:`kinematic_residual`);
* **force** (Eq. 9): ``r = Q - (M ddq + C dq + N + f)``, the generalized force the tensions give
  minus the one the declared model needs along the measured motion (:func:`force_residual`);
* **free run**: the declared model simulated open loop under the recorded tensions, its tip
  against the measured one (:func:`free_run`).

:func:`residual_set` does all three for a :class:`~app.records.runlog.RecordedRun`-like object.

Pure numerics (numpy / scipy and the compiled kernels of :mod:`control_core.physics`); no file
I/O: arrays and a Robot in, arrays out. SI units throughout.

Timing (CONVENTIONS.md, "Run log"): ``q, dq, f, x, y`` of row k are what the sensors gave at t_k,
*before* the command ``u_k`` of row k acts; ``u_k`` is held from t_k to t_{k+1}. The tensions
measured at t_{k+1} are therefore those that acted over (t_k, t_{k+1}] (exactly so for the
simulator, whose tension sensors report the tension of the cycle's last integration step, and
for a force-mode drive that settles within a cycle). The tension measured in row 0 acted
*before* the run; it is used only under a declared actuation delay, until t_0 + delay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.signal import savgol_coeffs, savgol_filter

from control_core import physics
from control_core.dynamics import model_terms
from control_core.effects import ArmTerms, arm_terms, having, tracker_delay
from control_core.effects.play import pulled_sides
from control_core.kinematics import tip_positions
from control_core.robot import ModelEffects, Robot

from .friction_path import SUBSTEPS, friction_path, row_slopes, substep_count

__all__ = [
    "DEFAULT_WINDOW_S", "FREE_WINDOW_S", "ForceResidual", "FreeRun", "ResidualSet",
    "differentiator_bandwidth", "windowed_free_run",
    "declared_friction", "declared_q", "force_residual", "free_run", "kernel_average",
    "kinematic_residual", "residual_set", "smooth_derivatives",
]

Array = NDArray[np.float64]

DEFAULT_WINDOW_S = 0.1  # s: 7 samples at 60 Hz; ddq (and the force residual) -3 dB at 6.2 Hz
UNIFORM_TOLERANCE = 0.01  # sampling is uniform when max |dt - median dt| < 1 % of the median
V_LIMIT = 10.0  # m/s, a free run faster than this has run away (the simulator's own limit)
SWITCH_TIE_S = 1e-10  # s: a delayed switch this close to a sample is at the sample (rounding)


# ---------------------------------------------------------------------------------- checks


def _times(t: ArrayLike, name: str = "t") -> Array:
    """``t`` as a finite, strictly increasing (n,) float array, n >= 2."""
    a = np.asarray(t, dtype=float)
    if a.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array of times, got shape {a.shape}")
    if a.size < 2:
        raise ValueError(f"{name} needs at least 2 samples, got {a.size}")
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise ValueError(f"{name} is not finite at row {bad[0]} ({a[bad[0]]!r})")
    steps = np.diff(a)
    bad = np.flatnonzero(~(steps > 0.0))
    if bad.size:
        k = int(bad[0]) + 1
        raise ValueError(f"{name} is not strictly increasing: {name}[{k}] = {a[k]!r} s is not "
                         f"after {name}[{k - 1}] = {a[k - 1]!r} s")
    return a


def _rows(x: ArrayLike, name: str, n: int, width: int, *, finite: bool = True,
          nonnegative: bool = False) -> Array:
    """``x`` as an (n, width) float array; NaN / inf (if ``finite``) and negative values (if
    ``nonnegative``) rejected with the first offending row and column."""
    a = np.asarray(x, dtype=float)
    if a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"{name} must have shape (n, {width}), got {a.shape}")
    if a.shape[0] != n:
        raise ValueError(f"{name} has {a.shape[0]} rows but t has {n} (lengths must match)")
    if finite:
        bad = np.argwhere(~np.isfinite(a))
        if bad.size:
            i, j = (int(v) for v in bad[0])
            raise ValueError(f"{name} contains NaN or inf: row {i}, column {j + 1} "
                             f"({a[i, j]!r})")
    if nonnegative:
        bad = np.argwhere(a < 0.0)
        if bad.size:
            i, j = (int(v) for v in bad[0])
            raise ValueError(f"{name} has a negative tension at row {i}: T{j + 1} = {a[i, j]!r} N "
                             "(a tension is >= 0)")
    return a


def _encoders(q: ArrayLike) -> Array:
    """``q`` as a finite (n, 2) array, n from ``q`` itself."""
    a = np.asarray(q, dtype=float)
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"q must have shape (n, 2), got {a.shape}")
    return _rows(a, "q", a.shape[0], 2)


# ------------------------------------------------------------------ smoothing differentiator


def _window_samples(window_s: float, dt: float, polyorder: int, n: int, span: float) -> int:
    """The odd number of samples N whose span (N - 1) dt is nearest ``window_s``."""
    if not (isinstance(polyorder, (int, np.integer)) and polyorder >= 2):
        raise ValueError(f"polyorder must be an integer >= 2 (a second derivative is needed), "
                         f"got {polyorder!r}")
    if not (math.isfinite(window_s) and window_s > 0.0):
        raise ValueError(f"window_s must be a positive number of seconds, got {window_s!r}")
    if window_s > span:
        raise ValueError(f"window_s = {window_s:g} s is longer than the run ({span:g} s)")
    samples = 2 * int(math.floor(window_s / (2.0 * dt) + 0.5)) + 1
    if samples < polyorder + 2:
        raise ValueError(f"window_s = {window_s:g} s is {samples} samples at dt = {dt:g} s; a "
                         f"polynomial of order {polyorder} needs at least {polyorder + 2} "
                         f"(window_s >= {(polyorder + 1) * dt:g} s)")
    if samples > n:
        raise ValueError(f"window_s = {window_s:g} s is {samples} samples, more than the run's "
                         f"{n}")
    return samples


def _window_starts(n: int, samples: int) -> NDArray[np.intp]:
    """First index of row k's window: centred, shifted inward at the ends (mode='interp')."""
    return np.clip(np.arange(n) - samples // 2, 0, n - samples)


def _local_weights(t: Array, samples: int, polyorder: int,
                   derivs: tuple[int, ...]) -> tuple[NDArray[np.intp], dict[int, Array]]:
    """Least-squares polynomial weights on the actual times.

    For row k with window rows ``lo_k .. lo_k + samples - 1``, ``w[d][k] @ x[window]`` is the
    d-th derivative at t_k of the order-``polyorder`` least-squares fit to x over the window.
    """
    n = t.size
    lo = _window_starts(n, samples)
    index = lo[:, None] + np.arange(samples)
    tau = t[index] - t[:, None]  # (n, N), times relative to the evaluation time
    scale = np.max(np.abs(tau), axis=1)  # > 0: a window has >= polyorder + 2 distinct times
    vander = (tau / scale[:, None])[:, :, None] ** np.arange(polyorder + 1)
    pseudo = np.linalg.pinv(vander)  # (n, p + 1, N): coefficients of the scaled fit
    return lo, {d: math.factorial(d) * pseudo[:, d, :] / scale[:, None] ** d for d in derivs}


def _apply(weights: Array, lo: NDArray[np.intp], x: Array) -> Array:
    index = lo[:, None] + np.arange(weights.shape[1])
    return np.einsum("kj,kj...->k...", weights, x[index])


def smooth_derivatives(t: ArrayLike, x: ArrayLike, window_s: float, polyorder: int = 3, *,
                       method: Literal["auto", "savgol", "local"] = "auto"
                       ) -> tuple[Array, Array, Array]:
    """Smoothed samples and first and second time derivatives of sampled data (encoders).

    Each row k is the value and the derivatives at t_k of the least-squares polynomial of order
    ``polyorder`` fitted to the N samples of a window around it,

        x_s(t_k) = a_0,  dx(t_k) = a_1,  ddx(t_k) = 2 a_2,
        a = argmin sum_j (x_j - sum_d a_d (t_j - t_k)^d)^2,

    with N the odd number of samples whose span (N - 1) dt is nearest ``window_s``. Within
    ``window_s / 2`` of either end the window stops at the run's edge and the fit is evaluated off
    centre (scipy's ``mode='interp'``): no padding, and a polynomial of order <= ``polyorder`` is
    differentiated exactly everywhere, ends included.

    * Uniform sampling (max |dt - median dt| < 1 % of the median; ``method='auto'`` or
      ``'savgol'``): Savitzky-Golay, ``scipy.signal.savgol_filter(deriv=0, 1, 2, delta=dt)``
      with dt the median step.
    * Otherwise (``'auto'``, or ``'local'`` to force it): the same least-squares fit on the actual
      sample times, over the N samples nearest in index (so a dropped row widens that window's
      span by one step). On a uniform grid both paths agree to rounding.

    Bandwidth (use it to choose ``window_s``): the -3 dB frequency of the filter's gain relative
    to the ideal operator (1, i w, -w^2), for ``polyorder`` 3 (2 gives the same x_s and ddx) and
    W = (N - 1) dt the window span, nearly independent of the rate:

        x_s: f_3dB ~ 0.97 / W,    dx: f_3dB ~ 1.17 / W,    ddx: f_3dB ~ 0.63 / W.

    At 60 Hz: W = 0.1 s (N = 7) gives 9.6, 11.6 and 6.2 Hz; W = 0.2 s (N = 13) 5.0, 5.9 and
    3.2 Hz. :func:`differentiator_bandwidth` computes it exactly for any N, order and rate.
    Noise: white noise of s.d. sigma gives ddx a s.d. of sigma ||c_2|| / dt^2 (c_2 the centre
    weights; ||c_2|| = 0.218 for N = 7, 0.045 for N = 13), so the window trades bandwidth for
    noise as ~W^-2.5.

    Parameters: ``t`` (n,) s, strictly increasing; ``x`` (n,) or (n, k), finite; ``window_s``
    at least (polyorder + 1) samples' span (polyorder + 2 samples) and at most the run's
    duration. Returns ``(x_smooth, dx, ddx)``, each shaped like ``x``.
    """
    t = _times(t)
    values = np.asarray(x, dtype=float)
    if values.ndim not in (1, 2):
        raise ValueError(f"x must have shape (n,) or (n, k), got {values.shape}")
    flat = values.ndim == 1
    values = _rows(values[:, None] if flat else values, "x", t.size,
                   1 if flat else values.shape[1])
    n = t.size
    steps = np.diff(t)
    dt = float(np.median(steps))
    samples = _window_samples(float(window_s), dt, int(polyorder), n, float(t[-1] - t[0]))
    uniform = float(np.max(np.abs(steps - dt))) < UNIFORM_TOLERANCE * dt
    if method not in ("auto", "savgol", "local"):
        raise ValueError(f"method must be 'auto', 'savgol' or 'local', got {method!r}")
    if method == "savgol" and not uniform:
        raise ValueError("method='savgol' needs uniform sampling (max |dt - median| < 1 % of "
                         f"the median {dt:g} s); use 'auto' or 'local'")
    if method == "local" or not uniform:
        lo, weights = _local_weights(t, samples, int(polyorder), (0, 1, 2))
        out = tuple(_apply(weights[d], lo, values) for d in (0, 1, 2))
    else:
        out = tuple(savgol_filter(values, samples, int(polyorder), deriv=d, delta=dt, axis=0,
                                  mode="interp") for d in (0, 1, 2))
    if flat:
        out = tuple(o[:, 0] for o in out)
    return out[0], out[1], out[2]


def differentiator_bandwidth(window_s: float, dt: float, polyorder: int = 3,
                             deriv: int = 2) -> float:
    """The -3 dB frequency (Hz) of the centre Savitzky-Golay filter that
    :func:`smooth_derivatives` uses for ``window_s`` at sampling step ``dt``: the lowest f with
    |H_d(2 pi f)| / (2 pi f)^d = 1/sqrt(2), H_d the filter's frequency response. For
    ``deriv=2`` it is also the bandwidth through which :func:`force_residual` sees an
    undeclared force."""
    samples = _window_samples(float(window_s), float(dt), int(polyorder), 2 ** 31,
                              float(window_s))
    if deriv not in (0, 1, 2):
        raise ValueError(f"deriv must be 0, 1 or 2, got {deriv!r}")
    c = savgol_coeffs(samples, int(polyorder), deriv=deriv, delta=dt, use="dot")
    offsets = (np.arange(samples) - samples // 2) * dt
    nyquist = 0.5 / dt
    f = np.linspace(nyquist * 1e-4, nyquist, 20001)
    w = 2.0 * np.pi * f
    gain = np.abs(np.exp(1j * np.outer(w, offsets)) @ c) / w ** deriv
    below = np.flatnonzero(gain < 1.0 / math.sqrt(2.0))
    if not below.size:
        return nyquist
    i = int(below[0])
    g0, g1 = gain[i - 1], gain[i]  # linear interpolation between the bracketing frequencies
    return float(f[i - 1] + (g0 - 1.0 / math.sqrt(2.0)) / (g0 - g1) * (f[i] - f[i - 1]))


# -------------------------------------------------------------------------- kinematic residual


def _tips(robot: Robot, q: Array) -> Array:
    """Eq. (2) row by row: p = -(q / R) a(w), a = L Cq(w) + H S(w), w = |q|^2 / R^2; plus the
    shifts of the declared effects that displace the tip (the arm's shape beyond the arc,
    ``Effect.tip_shift``), if any."""
    out = tip_positions(robot, q)
    effects = _effects(robot)
    for effect in having("tip_shift", effects):
        if effect.declared:
            out += effect.tip_shift(effects, q, robot)
    return out


def _effects(robot: Robot) -> ModelEffects:
    """The effects the model declares beyond the two-mass arm (robot file [model_effects])."""
    return getattr(robot, "effects", None) or ModelEffects()


def _terms(robot: Robot) -> ArmTerms:
    """Their parts of the compiled arm and drive (``ArmTerms``; a Robot's, cached)."""
    return getattr(robot, "terms", None) or arm_terms(_effects(robot))


def declared_q(robot: Robot, q: ArrayLike, tensions: ArrayLike | None = None) -> Array:
    """The tendon-length changes (m, (n, 2)) behind encoder readings ``q`` under the drive the
    model declares (``robot.effects``, the simulator's effects of the same names):

        q = q_enc - Q / (2 k) - (b / 2) s_k,    Q_i = T_{i+2} - T_i of the same row,

    with k the declared series stiffness of each tendon (``ArmTerms.stiffness``, a
    ``tendon_compliance``: each tendon stretches T / k; the motor-side encoder reads the pair's
    stretch difference) and b the declared force-sided play of pair ``play_pair``
    (``ArmTerms.play``, a ``backlash``), s_k = sgn(Q_pair) of the latest row with Q_pair != 0
    (+1 before any).
    A declared registered effect on the reading (``Effect.declared_q``, e.g. ``encoder_play``:
    a play set by the direction of motion) is undone first. ``q`` itself when none is declared;
    ``tensions`` (n, 4) are needed for the compliance and the backlash.
    """
    q = _encoders(q)
    effects = _effects(robot)
    for effect in having("declared_q", effects):
        if effect.declared:
            q = effect.declared_q(effects, q)
    drive = _terms(robot)
    if not (drive.stiffness or drive.play):
        return q
    if tensions is None:
        raise ValueError("the declared model has a tendon compliance or backlash: pass the "
                         "measured tensions to correct the encoders")
    tensions = _rows(tensions, "tensions", q.shape[0], 4, nonnegative=True)
    generalized = tensions[:, 2:] - tensions[:, :2]
    out = q.copy()
    if drive.stiffness:
        out -= generalized / (2.0 * drive.stiffness)
    if drive.play:
        pair = int(drive.play_pair) - 1
        out[:, pair] -= 0.5 * drive.play * pulled_sides(generalized[:, pair])
    return out


def _delayed(t: Array, values: Array, delay: float) -> Array:
    """``values`` (sampled at t) at t - delay: linear between rows, the first row before t_0."""
    if delay <= 0.0:
        return values
    return np.column_stack([np.interp(t - delay, t, values[:, j])
                            for j in range(values.shape[1])])


def kinematic_residual(robot: Robot, q: ArrayLike, tip: ArrayLike, *,
                       tensions: ArrayLike | None = None, t: ArrayLike | None = None) -> Array:
    """``e_k = p_k - p(q_k)`` (m, (n, 2)): the measured tip minus Eq. (2) at the encoders.

    ``q`` (n, 2) must be finite; ``tip`` (n, 2) is NaN where the tracker gave no sample, and the
    residual is NaN there. An undeclared encoder offset dq gives e ~ -J(q) dq, an undeclared
    tracker latency tau e ~ -tau dp/dt. What the model declares (``robot.effects``) is part of
    the prediction: a tendon compliance or backlash through :func:`declared_q` (``tensions``
    needed), a tracker latency tau as p(q) at t_k - tau, linear between the rows (``t``
    needed; a 1 ms-resolved latency then leaves ~v x 1 ms).
    """
    q = _encoders(q)
    measured = _rows(tip, "tip", q.shape[0], 2, finite=False)
    if np.any(np.isinf(measured)):
        i, j = (int(v) for v in np.argwhere(np.isinf(measured))[0])
        raise ValueError(f"tip is infinite at row {i}, column {j + 1} (NaN marks a missing "
                         "sample, inf is not a position)")
    predicted = _tips(robot, declared_q(robot, q, tensions))
    latency = tracker_delay(_effects(robot))
    if latency > 0.0:
        if t is None:
            raise ValueError("the declared model has a tracker latency: pass the times t")
        times = _times(t)
        _rows(q, "q", times.size, 2)  # lengths must match
        predicted = _delayed(times, predicted, latency)
    return measured - predicted


# ------------------------------------------------------------------------ declared friction


def declared_friction(robot: Robot, q: ArrayLike, tensions: ArrayLike,
                      f0: ArrayLike | None = None, *, t: ArrayLike | None = None,
                      dq: ArrayLike | None = None, substeps: int = SUBSTEPS,
                      delay: float = 0.0) -> Array:
    """The declared ``dahl_capstan`` friction (N, (n, 2), actuator space) along a recorded path.

    With the row times ``t``, integrated *between* the rows (:mod:`.friction_path`): ``substeps``
    per row along the cubic Hermite path of the encoders (slopes: the logged velocities ``dq``,
    lag-corrected, or a spline's without them) under the tension acting over each sub-step (the
    held tension of the next row, or its timeline under a declared actuation ``delay``). That is
    what :func:`force_residual` uses. Without ``t``, the row-rate update below (kept as the
    reference it improves on):

    Appendix B, Eqs. (B.1)-(B.2), integrated over the displacement between rows (the Dahl law is
    rate-independent, so this is a function of the path alone):

        f_{k+1,i} = dahl_update(f_{k,i}, q_{k+1,i} - q_{k,i}, f_c, sigma, alpha),
        f_c = max(T_{k+1,i}, T_{k+1,i+2}) (1 - exp(-mu theta_{k+1})),  theta = |q| / R,

    ``dahl_update`` being the physics kernel's exact solution of df/dx = sigma |1 - u|^alpha
    sgn(1 - u), u = f sgn(dx) / f_c at fixed f_c (|f| <= f_c kept). The tensions are those of
    row k+1: measured at t_{k+1}, they acted over (t_k, t_{k+1}] (module docstring), and theta
    is taken at the end of the step, as the simulator does. ``f0`` is the state at row 0
    (default 0, exact for a run that starts straight: theta = 0 makes f_c = 0). Zeros if
    ``robot.friction`` is None.

    Resolution: the simulator integrates the same law every 1 ms, this one once per row (16.7 ms
    at 60 Hz). What that costs: (i) a direction reversal inside a row is lost (only the net
    displacement of the row is seen), an error of about sigma x (travel back within the row),
    e.g. ~0.03 N at 5000 N/m for a reversal at ~0.2 m/s^2, which decays over the presliding
    travel f_c / sigma (~0.1 mm); (ii) f_c is held at its end-of-row value over the row, so its
    change with theta within a row (a per-mille effect at these speeds) is missed. Measured
    against the simulator's own 1 ms friction state (experiment robot, sigma 5000 N/m): 1.3 mN
    RMS on the closed-loop circle (friction 0.36-0.56 N RMS), 4-5 mN RMS with peaks of 50-90 mN
    at the reversals of a 0.5-1.7 Hz open-loop excitation (friction 0.085 N RMS). With encoder
    noise or quantisation each spurious step moves f by ~sigma x step (2.5 mN per 0.5 um count).
    """
    q = _encoders(q)
    n = q.shape[0]
    tensions = _rows(tensions, "tensions", n, 4, nonnegative=True)
    f = np.zeros((n, 2))
    friction = robot.friction
    if friction is None:
        return f
    if f0 is not None:
        f[0] = np.asarray(f0, dtype=float).reshape(2)
    if t is not None:
        times = _times(t)
        _rows(q, "q", times.size, 2)
        slopes = row_slopes(times, q, None if dq is None else _rows(dq, "dq", n, 2))
        m = substep_count(substeps)
        fine_t, fine_f = friction_path(robot, times, q, _substep_tensions(
            times, tensions, m, delay, "hold"), slopes, m, f[0])
        return fine_f[::m]
    mu, sigma, alpha = float(friction.mu), float(friction.sigma), float(friction.alpha)
    theta = np.hypot(q[:, 0], q[:, 1]) / robot.R
    pull = np.maximum(tensions[:, :2], tensions[:, 2:]) * (1.0 - np.exp(-mu * theta))[:, None]
    steps = np.diff(q, axis=0)
    f1, f2 = float(f[0, 0]), float(f[0, 1])
    update = physics.dahl_update
    for k in range(n - 1):
        f1 = update(f1, float(steps[k, 0]), float(pull[k + 1, 0]), sigma, alpha)
        f2 = update(f2, float(steps[k, 1]), float(pull[k + 1, 1]), sigma, alpha)
        f[k + 1, 0], f[k + 1, 1] = f1, f2
    return f


def _substep_tensions(t: Array, tensions: Array, substeps: int, delay: float,
                      timing: str) -> Array:
    """The tensions acting over each of the ``substeps`` equal sub-steps of every row
    ((n-1) m, 4): under the hold, the timeline of :func:`_tension_timeline` (row j+1's tension
    over (t_j, t_{j+1}], shifted by a declared delay) at each sub-step's middle; with
    ``timing='linear'`` the tension linear between its samples there."""
    h = np.diff(t)
    middle = (t[:-1, None] + h[:, None] * (np.arange(substeps) + 0.5)[None, :] / substeps
              ).reshape(-1)
    if timing == "linear":
        return np.column_stack([np.interp(middle, t, tensions[:, j]) for j in range(4)])
    starts, values = _tension_timeline(t, tensions, delay)
    return values[np.searchsorted(starts, middle, side="right") - 1]


# ---------------------------------------------------------------------------- force residual


@dataclass(frozen=True, eq=False)
class ForceResidual:
    """The force residual of a run, every force (n, 2) in N, row k at t_k.

    ``measured`` is the generalized force of the measured tensions, ``predicted`` what the
    declared model needs along the recorded motion, ``residual = measured - predicted``; ``terms``
    holds the parts of ``predicted``: ``"inertial"`` M ddq, ``"coriolis"`` C dq, ``"static"`` N
    (gravity and backbone elasticity), ``"friction"`` the declared f, ``"damping"`` a declared
    backbone damping D dq (zero unless ``robot.effects`` declares one). Each is seen through the
    kernel K_k of the ddq differentiator (:func:`force_residual`). ``q_smooth``, ``dq``, ``ddq``
    are the smoothed encoders (m, m/s, m/s^2), after :func:`declared_q`.
    """

    t: Array
    q_smooth: Array  # m
    dq: Array  # m/s
    ddq: Array  # m/s^2
    measured: Array
    predicted: Array
    residual: Array
    terms: dict[str, Array] = field(default_factory=dict)
    window_s: float = DEFAULT_WINDOW_S
    # (n,) bool: rows whose differentiator window is centred on them; at the run's ends it is
    # shifted inward, and the one-sided ddq weights there have 4.5, 15 and 32 times the noise
    # gain (sum c^2) of a centred row's (7 samples, cubic)
    centred: Array | None = None


def _peano_nodes(t: Array, lo: NDArray[np.intp], c: Array) -> Array:
    """K at the window's sample times, for the second-derivative weights ``c`` of each row.

    With q(t_j) = q(t_k) + (t_j - t_k) dq(t_k) + int_{t_k}^{t_j} (t_j - u) ddq(u) du and weights
    that annihilate 1 and t and give 1 on t^2 / 2, sum_j c_j q(t_j) = int K(u) ddq(u) du with

        K(u) = sum_{t_j > u} c_j (t_j - u)  (u >= t_k),
        K(u) = sum_{t_j < u} c_j (u - t_j)  (u < t_k),

    continuous, piecewise linear between the sample times, zero at the window's ends, and
    int K = 1.
    """
    n, samples = c.shape
    index = lo[:, None] + np.arange(samples)
    tau = t[index] - t[:, None]  # (n, N), relative to t_k (no cancellation on long runs)
    # sums over j > i (reverse cumulative, exclusive) and over j < i (forward, exclusive)
    c0_after = np.cumsum(c[:, ::-1], axis=1)[:, ::-1] - c
    c1_after = np.cumsum((c * tau)[:, ::-1], axis=1)[:, ::-1] - c * tau
    c0_before = np.cumsum(c, axis=1) - c
    c1_before = np.cumsum(c * tau, axis=1) - c * tau
    return np.where(tau >= 0.0, c1_after - tau * c0_after, tau * c0_before - c1_before)


def _kernel_weights(t: Array, lo: NDArray[np.intp], nodes: Array) -> tuple[Array, Array]:
    """Weights of int K(u) g(u) du on the window's samples, for two readings of g:

    * ``hold[k, i]`` multiplies g_{lo+i+1}: g held over (t_{lo+i}, t_{lo+i+1}] at the value
      sampled at the interval's end (a tension under the zero-order hold), int over the
      interval = (K_i + K_{i+1}) / 2 dt_i;
    * ``linear[k, i]`` multiplies g_{lo+i}: g linear between samples (a smooth signal),
      int = dt_i / 6 (2 K_i g_i + K_i g_{i+1} + K_{i+1} g_i + 2 K_{i+1} g_{i+1}).
    """
    samples = nodes.shape[1]
    index = lo[:, None] + np.arange(samples)
    gaps = np.diff(t[index], axis=1)  # (n, N - 1)
    left, right = nodes[:, :-1], nodes[:, 1:]
    hold = 0.5 * (left + right) * gaps
    linear = np.zeros_like(nodes)
    linear[:, :-1] += gaps * (2.0 * left + right) / 6.0
    linear[:, 1:] += gaps * (left + 2.0 * right) / 6.0
    return hold, linear


def switch_times(t: Array, delay: float) -> Array:
    """The instants t_j + delay at which the commands of the rows reach the tendons, each within
    ``SWITCH_TIE_S`` of a row time set to that row time: a delay of a whole number of log periods
    switches exactly at a sample, whichever way the sum t_j + delay rounds (rounding, not
    physics, would otherwise decide per row which command that sample shows)."""
    starts = t + delay
    if delay <= 0.0:
        return starts
    k = np.clip(np.searchsorted(t, starts), 1, t.size - 1)
    nearest = np.where(np.abs(t[k] - starts) <= np.abs(t[k - 1] - starts), t[k], t[k - 1])
    return np.where(np.abs(nearest - starts) <= SWITCH_TIE_S, nearest, starts)


def _tension_timeline(t: Array, tensions: Array, delay: float) -> tuple[Array, Array]:
    """The tensions acting over the run, from the measured ones, as pieces (starts, values).

    The command u_j acts from t_j + delay to t_{j+1} + delay (CONVENTIONS.md's hold, shifted by a
    declared actuation delay); the tension measured at t_k is the one acting just before t_k,
    so u_j is read from the first row with t_k > t_j + delay (a switch at a sample's own time,
    :func:`switch_times`, is after it). Before t_0 + delay the tension measured at t_0 acts.
    With no delay this is "row j+1's tension over (t_j, t_{j+1}]".
    """
    starts = switch_times(t, delay)
    source = np.minimum(np.searchsorted(t, starts, side="right"), t.size - 1)
    return (np.concatenate(([-np.inf], starts)),
            np.concatenate([tensions[:1], tensions[source]]))


@dataclass(frozen=True, eq=False)
class _Kernel:
    """The Peano kernel K_k of the ddq differentiator of every row, as sample weights."""

    t: Array  # (n,) row times
    lo: NDArray[np.intp]  # first row of each window
    nodes: Array  # (n, N) K at the window's rows
    second: Array  # (n, N) ddq weights c
    hold: Array  # (n, N - 1) int K g for g held at the interval's end value (on rows lo+1..)
    linear: Array  # (n, N) int K g for g linear between the rows (on rows lo..)
    spacing: Array  # (n,) h^2 / 12, h the local sample step

    @classmethod
    def build(cls, t: Array, window_s: float, polyorder: int) -> "_Kernel":
        n = t.size
        gaps = np.diff(t)
        samples = _window_samples(float(window_s), float(np.median(gaps)), int(polyorder), n,
                                  float(t[-1] - t[0]))
        lo, weights = _local_weights(t, samples, int(polyorder), (2,))
        nodes = _peano_nodes(t, lo, weights[2])
        hold, linear = _kernel_weights(t, lo, nodes)
        spacing = np.concatenate(([gaps[0] ** 2], 0.5 * (gaps[:-1] ** 2 + gaps[1:] ** 2),
                                  [gaps[-1] ** 2])) / 12.0
        return cls(t=t, lo=lo, nodes=nodes, second=weights[2], hold=hold, linear=linear,
                   spacing=spacing)

    def _primitive(self, x: Array) -> Array:
        """A_k(x) = int_{t_lo}^x K_k, for x (n, P) within each row's window (K is linear between
        the rows, so A is quadratic there)."""
        t, lo, nodes = self.t, self.lo, self.nodes
        samples = nodes.shape[1]
        rows = np.arange(t.size)[:, None]
        local = np.clip(np.searchsorted(t, x, side="right") - 1 - lo[:, None], 0, samples - 2)
        index = lo[:, None] + np.arange(samples)
        gaps = np.diff(t[index], axis=1)
        area = np.concatenate([np.zeros((t.size, 1)), np.cumsum(
            0.5 * (nodes[:, :-1] + nodes[:, 1:]) * gaps, axis=1)], axis=1)
        left, right, gap = nodes[rows, local], nodes[rows, local + 1], gaps[rows, local]
        u = x - t[lo[:, None] + local]
        return area[rows, local] + left * u + 0.5 * (right - left) / gap * u * u

    def pieces(self, starts: Array, values: Array) -> Array:
        """int K g for a piecewise-constant g: ``values[j]`` from ``starts[j]`` to
        ``starts[j + 1]`` (``starts`` increasing, -inf first)."""
        t, lo, samples = self.t, self.lo, self.nodes.shape[1]
        first, last = t[lo], t[lo + samples - 1]
        bounds = np.append(starts, np.inf)
        begin = np.searchsorted(starts, first, side="right") - 1  # the piece holding t_lo
        count = int(np.max(np.searchsorted(starts, last, side="left") - begin))  # pieces per row
        j = begin[:, None] + np.arange(max(count, 1))
        j = np.minimum(j, starts.size - 1)
        a = np.clip(bounds[j], first[:, None], last[:, None])
        b = np.clip(bounds[j + 1], first[:, None], last[:, None])
        weight = self._primitive(b) - self._primitive(a)
        weight[np.diff(np.concatenate([j[:, :1] - 1, j], axis=1), axis=1) == 0] = 0.0  # repeats
        return np.einsum("kp,kp...->k...", weight, values[j])

    def held(self, g: Array) -> Array:
        """int K g, g(u) = g_{j+1} on (t_j, t_{j+1}] (a zero-order-held, end-sampled signal)."""
        return _apply(self.hold, self.lo + 1, g)

    def piecewise_linear(self, g: Array) -> Array:
        """int K g, g linear between the rows."""
        return _apply(self.linear, self.lo, g)

    def fine(self, g: Array, substeps: int) -> Array:
        """int K g, g linear between the fine points of ``substeps`` equal sub-steps per row
        (g ((n-1) m + 1, k), row j at fine index j m): K is linear between the rows, so the
        product on each sub-step is integrated exactly."""
        m, samples = int(substeps), self.nodes.shape[1]
        span = (samples - 1) * m  # fine intervals per window
        frac = (np.arange(span + 1) % m) / m
        row = np.minimum(np.arange(span + 1) // m, samples - 2)
        frac[-1] = 1.0
        k_fine = self.nodes[:, row] * (1.0 - frac) + self.nodes[:, row + 1] * frac  # (n, span+1)
        index = self.lo[:, None] * m + np.arange(span + 1)
        times = self.t[self.lo[:, None] + row] + frac * np.diff(self.t)[np.minimum(
            self.lo[:, None] + row, self.t.size - 2)]
        gaps = np.diff(times, axis=1)
        left, right = k_fine[:, :-1], k_fine[:, 1:]
        weights = np.zeros_like(k_fine)
        weights[:, :-1] += gaps * (2.0 * left + right) / 6.0
        weights[:, 1:] += gaps * (left + 2.0 * right) / 6.0
        return np.einsum("kj,kj...->k...", weights, g[index])

    def smooth(self, g: Array) -> Array:
        """int K g for a smooth g: linear between the rows, corrected by the interpolation's
        leading error, int K (g - g_lin) = -(h^2 / 12) int K g'' (Euler-Maclaurin)."""
        return self.piecewise_linear(g - self.spacing[:, None] * _apply(self.second, self.lo, g))


def kernel_average(t: ArrayLike, g: ArrayLike, window_s: float, polyorder: int = 3, *,
                   held: bool = False) -> Array:
    """``int K_k(u) g(u) du`` at every row: ``g`` seen the way :func:`force_residual` sees a
    force, through the Peano kernel K_k of the ddq differentiator of ``window_s``.

    Filter a regressor with this before regressing a force residual on it (an undeclared force
    d appears in the residual as this average of d). ``g`` (n,) or (n, k) is smooth and sampled
    at the rows (``held=False``), or held over (t_j, t_{j+1}] at the value of row j+1
    (``held=True``, as the tensions are).
    """
    t = _times(t)
    values = np.asarray(g, dtype=float)
    if values.ndim not in (1, 2):
        raise ValueError(f"g must have shape (n,) or (n, k), got {values.shape}")
    flat = values.ndim == 1
    values = _rows(values[:, None] if flat else values, "g", t.size, values.shape[-1] if not flat
                   else 1)
    kernel = _Kernel.build(t, window_s, polyorder)
    out = kernel.held(values) if held else kernel.smooth(values)
    return out[:, 0] if flat else out


def force_residual(robot: Robot, t: ArrayLike, q: ArrayLike, tensions: ArrayLike, *,
                   window_s: float, polyorder: int = 3,
                   tension_timing: Literal["hold", "linear"] = "hold",
                   dq: ArrayLike | None = None, substeps: int = SUBSTEPS,
                   memo: dict | None = None) -> ForceResidual:
    """The generalized force the declared model cannot explain (Eq. 9), along a recorded run.

        r = Q - (M(q) ddq + C(q, dq) dq + N(q) + f),    Q_i = T_{i+2} - T_i,

    dq and ddq from :func:`smooth_derivatives` of the encoders (``window_s``, ``polyorder``),
    f the declared friction (:func:`declared_friction`), M, C, N from
    :func:`control_core.dynamics.model_terms` (a declared tip payload included), plus D dq for a
    declared backbone damping; q is the encoder reading corrected for a declared compliance or
    backlash (:func:`declared_q`).

    One filter on both sides. The smoothed ddq of row k is not the acceleration at the instant
    t_k but an average of it over the window, ddq_k = sum_j c_j q_j = int K_k(u) q''(u) du, with
    K_k the differentiator's Peano kernel (piecewise linear between the rows, zero at the
    window's ends, int K = 1; its frequency response is the ddq filter's over -w^2, -3 dB at
    ~0.63 / W, see :func:`smooth_derivatives`). Every other term of Eq. (9) is put through the
    same average, so that both sides stay comparable:

        measured_k = int K_k Q du,  inertial_k = M(q_k) ddq_k,  coriolis_k = int K_k C dq du,
        static_k = int K_k N(q) du,  friction_k = int K_k f du,  damping_k = int K_k D dq du.

    For a declared model that holds, the residual is then zero up to the change of M(q) within a
    window, the quadrature of the smooth terms and the friction integration between the rows -
    however the tensions jump from cycle to cycle (a controller's chattering, the step at t = 0); an
    undeclared force d(t) appears as int K_k d (d low-passed at the ddq bandwidth; filter a
    regressor the same way with :func:`kernel_average`). N, M and f are evaluated at the encoder
    samples q_k themselves, not at the smoothed q: K is already the smoothing, and a smoothed q
    would filter the elastic force E I q / (L R^2) (~2 kN/m) twice (at W = 0.2 s that alone left
    0.15 N of residual on a clean, frictionless open-loop run; at the samples, 7 mN).
    ``q_smooth`` is returned for plotting.

    Which tension row k uses, and why. CONVENTIONS.md: the tensions of row j are measured at
    t_j, before the command u_j acts; under the zero-order hold of the command, the tension
    measured at t_{j+1} is the one that acted over (t_j, t_{j+1}] (the simulator's sensors
    report exactly that; a force-mode drive settles well within a 60 Hz cycle). Row 0's tension
    acted before the run. So Q(u) = Q(T_{j+1}) on (t_j, t_{j+1}], and row k uses the tensions of
    rows lo+1 .. lo+N-1 of its window (lo its first row), each weighted by the kernel's area over
    the cycle it acted in:

        measured_k = sum_j Q(T_{j+1}) (K_k(t_j) + K_k(t_{j+1})) / 2 (t_{j+1} - t_j),

    exact for held tensions. With a declared actuation delay d the command u_j acts from
    t_j + d to t_{j+1} + d; each measured tension then stands for the command acting just
    before its row, and the pieces of that timeline are integrated against K exactly. The
    pointwise shortcuts are much worse (clean 60 Hz simulator runs, W = 0.1 s, RMS of |r| over
    the interior rows; closed-loop AFSMC circle / open-loop 0.5-1.7 Hz tension program): this
    kernel form 1.4 mN / 4.2 mN; Q(T_k) at row k (the tension of the cycle
    *before* t_k: half a cycle late) 37 mN / 200 mN; Q(T_{k+1}) (half a cycle early) 36 / 200 mN;
    the centred (T_k + T_{k+1}) / 2, which still passes the cycle-to-cycle tension changes the
    smoothed ddq has filtered out straight into the residual, 7 mN / 131 mN.
    ``tension_timing='linear'`` takes the tension linear between its samples instead (a rig
    whose load cells see a slow actuator rather than a held one).

    ``memo``: a dict owned by one run (fixed ``t``, tensions and ``dq``; ``RunData.memo``) that
    keeps the parts a model change often leaves as they were - the kernel, the derivatives of
    the same corrected encoders, the rigid-body terms of the same arm, the friction of the same
    declared friction - so that an attribution's hundreds of evaluations do not recompute them.
    The results are the same with or without it.

    The smooth terms (C dq, N) are integrated against K as linear between the rows plus the
    interpolation's leading error -(h^2 / 12) g'' (without it the elastic term leaves
    ~k_e h^2 / 12 ddq, an apparent 1 % extra mass); f, which has kinks at reversals, as linear.
    Near the ends the window is one-sided and so is K (larger noise gain). ``q`` and the tensions
    (>= 0) must be finite, ``t`` strictly increasing, all of one length.
    """
    t = _times(t)
    n = t.size
    q = _rows(q, "q", n, 2)
    tensions = _rows(tensions, "tensions", n, 4, nonnegative=True)
    if tension_timing not in ("hold", "linear"):
        raise ValueError(f"tension_timing must be 'hold' or 'linear', got {tension_timing!r}")
    q = declared_q(robot, q, tensions)
    memo = {} if memo is None else memo
    encoders = q.tobytes()

    def remembered(key: tuple, compute: Callable[[], object]) -> object:
        if key not in memo:
            value = compute()
            for array in value if isinstance(value, tuple) else (value,):
                if isinstance(array, np.ndarray):
                    array.setflags(write=False)  # shared by later calls: nobody may edit it
            memo[key] = value
        return memo[key]

    q_s, dq_s, ddq_s = remembered(("derivatives", encoders, window_s, polyorder),
                                  lambda: smooth_derivatives(t, q, window_s, polyorder))
    kernel = remembered(("kernel", window_s, polyorder),
                        lambda: _Kernel.build(t, window_s, polyorder))
    arm = (robot.L, robot.H, robot.R, robot.m1, robot.m2, _terms(robot).tip_mass,
           robot.E * robot.I, tuple(robot.gravity_xyz))
    inertial, coriolis, static = remembered(
        ("rigid", encoders, window_s, polyorder, arm),
        lambda: _rigid_terms(robot, q, dq_s, ddq_s))
    generalized = tensions[:, 2:] - tensions[:, :2]
    delay = _terms(robot).tension_delay
    if tension_timing == "linear":
        measured = kernel.piecewise_linear(generalized)
    elif delay > 0.0:
        starts, values = _tension_timeline(t, generalized, delay)
        measured = kernel.pieces(starts, values)
    else:
        measured = kernel.held(generalized)
    terms = {"inertial": inertial, "coriolis": kernel.smooth(coriolis),
             "static": kernel.smooth(static),
             "friction": remembered(
                 ("friction", encoders, robot.friction, substeps, delay, tension_timing),
                 lambda: _friction_term(robot, kernel, t, q, dq, tensions, substeps, delay,
                                        tension_timing)),
             "damping": kernel.smooth(_terms(robot).damping * dq_s)}
    predicted = sum(terms.values())
    samples = kernel.nodes.shape[1]
    return ForceResidual(t=t, q_smooth=q_s, dq=dq_s, ddq=ddq_s, measured=measured,
                         predicted=predicted, residual=measured - predicted, terms=terms,
                         window_s=float(window_s),
                         centred=kernel.lo == np.arange(n) - samples // 2)


def _rigid_terms(robot: Robot, q: Array, dq_s: Array, ddq_s: Array) -> tuple[Array, Array,
                                                                               Array]:
    """M ddq, C dq and N (n, 2) at every row (Eq. 9's rigid-body terms)."""
    n = q.shape[0]
    inertial, coriolis, static = (np.empty((n, 2)) for _ in range(3))
    for k in range(n):
        M, C, N = model_terms(robot, q[k], dq_s[k])
        inertial[k], coriolis[k], static[k] = M @ ddq_s[k], C @ dq_s[k], N
    return inertial, coriolis, static


def _friction_term(robot: Robot, kernel: "_Kernel", t: Array, q: Array, dq: ArrayLike | None,
                   tensions: Array, substeps: int, delay: float, timing: str) -> Array:
    """int K f for the declared friction integrated between the rows (:mod:`.friction_path`)."""
    n = t.size
    if robot.friction is None:
        return np.zeros((n, 2))
    m = substep_count(substeps)
    slopes = row_slopes(t, q, None if dq is None else _rows(dq, "dq", n, 2))
    _, values = friction_path(robot, t, q, _substep_tensions(t, tensions, m, delay, timing),
                              slopes, m)
    return kernel.fine(values, m)


# -------------------------------------------------------------------------------- free run


@dataclass(frozen=True, eq=False)
class FreeRun:
    """The declared model's own motion under recorded tensions, at the rows' times."""

    t: Array  # (n,) s
    q: Array  # (n, 2) m
    tip: Array  # (n, 2) m, Eq. (2)
    dq: Array  # (n, 2) m/s
    friction: Array  # (n, 2) N, the declared Dahl state


def free_run(robot: Robot, t: ArrayLike, command_tensions: ArrayLike, q0: ArrayLike,
             dq0: ArrayLike | None = None, *, step: float = 1e-3,
             friction0: ArrayLike | None = None, q_limit: float | None = None,
             delay: float = 0.0, initial: ArrayLike | None = None) -> FreeRun:
    """Simulate the declared model open loop: M ddq + C dq + N + f = Q(T(t)), from (q0, dq0).

    ``robot`` with ``robot.friction`` (Dahl/capstan, or none) and the dynamic effects it
    declares (``robot.effects``: tip payload, backbone damping) is the whole model: no sensors,
    no loads, no undeclared effects. Row k of ``command_tensions`` (n, 4) acts from t_k to
    t_{k+1} (zero-order hold; rows may be of uneven length; the last row acts on nothing). Each
    row is integrated by :func:`control_core.physics.integrate` (RK4 with the Dahl state updated
    exactly per step) in ceil((t_{k+1} - t_k) / step) equal steps of at most ``step``, as the
    simulator does. To replay *measured* tensions, pass them shifted by one row (the tension
    measured at t_{k+1} is the one that acted over (t_k, t_{k+1}]): ``measured[1:]`` followed by
    any last row; :func:`residual_set` does this.

    ``delay`` shifts the hold: row k then acts from t_k + delay to t_{k+1} + delay, and
    ``initial`` (default zero tension) before t_0 + delay. A switch acts at its own instant: an
    integration step it falls within is driven by the step's mean tension (the impulse over the
    step exact), so the free run is continuous in the delay. (It used to switch at the first
    step starting at or after the switch, the simulator's drive's rule: that moved a fitted
    delay 0.2 ms past one 60 Hz period a whole 0.98 ms step, and the correction failed the
    pay-off rule's free-run check; a rig's drive has an update period of its own, which the
    delay's value then includes.)

    ``friction0`` is the Dahl state at t_0 (default zero). Raises ValueError naming the row and
    time if the state becomes non-finite or leaves |q_i| <= ``q_limit`` (default 5x the robot's
    stroke limit) or |dq_i| <= 10 m/s.

    What the tip error of a free run measures (experiment robot, 60 Hz AFSMC circle on the
    "ideal" plant, measured tensions replayed): 1e-13 mm RMS with the tensions shifted as above
    and ``step`` 1 ms (the plant's own grid: the same arithmetic); 7 um with ``step`` 0.2 ms (the
    plant's own discretisation error); 1.6 mm with the tensions *not* shifted (a cycle late);
    2.6 mm with one step per 16.7 ms cycle (the Dahl state, a 5000 N/m presliding spring, is
    coupled explicitly per step). Open loop, nothing corrects a deviation, and the friction dead
    band |Q - N| < f_c lets the arm rest anywhere within ~f_c / (E I / L R^2) ~ 0.25 mm of q
    (~3 mm of tip): on the "rig" plant, whose tension sensors add 0.05 N of noise, the same run
    gives 1.4 mm although the model is right. Read it as "does the declared model reproduce the
    motion", the kinematic and force residuals as "where does it not".
    """
    t = _times(t)
    n = t.size
    table = _rows(command_tensions, "command_tensions", n, 4, nonnegative=True)
    if not (math.isfinite(step) and step > 0.0):
        raise ValueError(f"step must be a positive number of seconds, got {step!r}")
    state = np.zeros(6)
    for name, value, slot in (("q0", q0, 0), ("dq0", dq0, 2), ("friction0", friction0, 4)):
        if value is None:
            continue
        v = np.asarray(value, dtype=float).reshape(-1)
        if v.shape != (2,) or not np.all(np.isfinite(v)):
            raise ValueError(f"{name} must be 2 finite numbers, got {value!r}")
        state[slot:slot + 2] = v
    if not (math.isfinite(delay) and delay >= 0.0):
        raise ValueError(f"delay must be a non-negative number of seconds, got {delay!r}")
    before = np.zeros(4) if initial is None else _rows(
        np.reshape(np.asarray(initial, dtype=float), (1, -1)), "initial", 1, 4,
        nonnegative=True)[0]
    starts = np.concatenate(([-np.inf], switch_times(t, delay)))
    acting = np.vstack([before, table])
    limit = 5.0 * robot.limits.stroke if q_limit is None else float(q_limit)
    terms = _terms(robot)
    points = np.array([  # the simulator's table (drivers/simulator/plant.py)
        [0.25, robot.L / 4.0, 0.0, robot.L / 2.0, 0.0, robot.m1],  # arc midpoint
        [1.0, robot.L, robot.H / 2.0, robot.L, robot.H / 2.0, robot.m2],  # end effector
        [1.0, robot.L, robot.H, robot.L, robot.H, terms.tip_mass],  # a declared tip mass
    ])
    elastic = robot.E * robot.I / (robot.L * robot.R * robot.R)
    gx, gy, gz = robot.gravity_xyz
    friction = robot.friction
    mu, sigma, alpha = ((friction.mu, friction.sigma, friction.alpha) if friction is not None
                        else (0.0, 1.0, 1.0))
    gaps = np.diff(t)
    substeps = np.maximum(1, np.ceil(gaps / step - 1e-9).astype(int))
    trace_q, trace_tip = np.zeros((int(substeps.max()), 2)), np.zeros((int(substeps.max()), 2))
    q_out, dq_out, f_out = np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 2))
    q_out[0], dq_out[0], f_out[0] = state[0:2], state[2:4], state[4:6]
    for k in range(n - 1):
        m = int(substeps[k])
        h = float(gaps[k]) / m
        if delay > 0.0:
            edges = t[k] + np.arange(m + 1) * h
            edges[-1] = t[k + 1]
            held = _step_means(starts, acting, edges)
        else:
            held = np.repeat(table[k:k + 1], m, axis=0)
        failed = physics.integrate(state, held, h, robot.R, robot.L, robot.H, elastic, gx, gy,
                                   gz, points, terms.damping, 0.0, 0.0, 0.0, 0.0, mu,
                                   sigma, alpha,
                                   friction is not None, trace_q[:m], trace_tip[:m], limit,
                                   V_LIMIT)
        if failed >= 0:
            when = t[k] + (failed + 1) * h
            raise ValueError(
                f"free run of the declared model ran away in row {k} (t = {t[k]:.4f} s, at "
                f"t = {when:.4f} s): from q = {state[:2]} m, dq = {state[2:4]} m/s the state "
                f"left |q| <= {limit * 1e3:g} mm, |dq| <= {V_LIMIT:g} m/s or became non-finite "
                f"(tensions {table[k]} N)")
        q_out[k + 1], dq_out[k + 1], f_out[k + 1] = state[0:2], state[2:4], state[4:6]
    return FreeRun(t=t, q=q_out, tip=_tips(robot, q_out), dq=dq_out, friction=f_out)


def _step_means(starts: Array, values: Array, edges: Array) -> Array:
    """The mean over each integration step [edges[i], edges[i + 1]] of the piecewise-constant
    tension ``values[p]`` from ``starts[p]`` to ``starts[p + 1]`` (``starts`` increasing, -inf
    first): a delayed switch acts at its own instant, wherever it falls within a step (its
    impulse over the step exact), not at the integrator's next step."""
    first = np.searchsorted(starts, edges[:-1], side="right") - 1  # the piece at a step's start
    last = np.searchsorted(starts, edges[1:], side="left") - 1  # ... just before its end
    out = values[first].astype(float, copy=True)
    for i in np.flatnonzero(last > first):
        a, b = edges[i], edges[i + 1]
        cuts = np.concatenate(([a], starts[first[i] + 1:last[i] + 1], [b]))
        out[i] = np.diff(cuts) @ values[first[i]:last[i] + 1] / (b - a)
    return out


# ---------------------------------------------------------------------------- residual set


class RunLike(Protocol):
    """What :func:`residual_set` reads (``app.records.runlog.RecordedRun`` has it all)."""

    t: Any
    q: Any
    tensions: Any
    tip: Any

    @property
    def robot(self) -> Robot: ...


@dataclass(frozen=True, eq=False)
class ResidualSet:
    """All three residuals of a run and their RMS (``summary``)."""

    kinematic: Array  # (n, 2) m, measured tip - Eq. (2) at the encoders; NaN without a sample
    force: ForceResidual
    free: FreeRun
    sim_tip_error: Array  # (n, 2) m, measured tip - free-run tip; NaN without a sample
    summary: dict[str, float]


def _rms_norm(values: Array) -> float:
    """sqrt(mean |e_k|^2) over the rows with a finite e_k (NaN if there are none)."""
    rows = np.all(np.isfinite(values), axis=1)
    if not np.any(rows):
        return math.nan
    return float(np.sqrt(np.mean(np.sum(values[rows] ** 2, axis=1))))


def residual_set(run: RunLike, *, window_s: float = DEFAULT_WINDOW_S,
                 step: float = 1e-3) -> ResidualSet:
    """Kinematic, force and free-run residuals of a recorded run against its declared model.

    ``run`` has ``t`` (n,), ``q`` (n, 2), ``tensions`` (n, 4) measured, ``tip`` (n, 2) with NaN
    where missing, ``robot`` (the declared model incl. friction and ``robot.effects``) and
    optionally ``dq``. The free run starts from the first row's q (through :func:`declared_q`),
    and its measured dq if the run has one, else the smoothed one; it replays the *measured*
    tensions, row k+1's over (t_k, t_{k+1}]; with a declared tracker latency its tip is compared
    at t_k - latency.

    ``summary``: ``tip_rmse_mm`` (kinematic), ``force_rmse_N``, ``sim_rmse_mm`` (free run): the
    RMS of the Euclidean norm of each residual over the rows where it is defined.
    """
    robot = run.robot
    t = _times(run.t, "run.t")
    n = t.size
    q = _rows(run.q, "run.q", n, 2)
    tensions = _rows(run.tensions, "run.tensions", n, 4, nonnegative=True)
    tip = _rows(run.tip, "run.tip", n, 2, finite=False)
    kinematic = kinematic_residual(robot, q, tip, tensions=tensions, t=t)
    dq = getattr(run, "dq", None)
    force = force_residual(robot, t, q, tensions, window_s=window_s, dq=dq)
    dq0 = force.dq[0] if dq is None else _rows(dq, "run.dq", n, 2)[0]
    delay = _terms(robot).tension_delay
    _, acting = _tension_timeline(t, tensions, delay)  # row j+1's tension over (t_j, t_j+1]
    free = free_run(robot, t, acting[1:], declared_q(robot, q, tensions)[0], dq0, step=step,
                    delay=delay, initial=acting[0])
    sim_error = tip - _delayed(t, free.tip, tracker_delay(_effects(robot)))
    summary = {"tip_rmse_mm": _rms_norm(kinematic) * 1e3,
               "force_rmse_N": _rms_norm(force.residual),
               "sim_rmse_mm": _rms_norm(sim_error) * 1e3}
    return ResidualSet(kinematic=kinematic, force=force, free=free, sim_tip_error=sim_error,
                       summary=summary)


# -------------------------------------------------------------------- windowed free run

FREE_WINDOW_S = 0.5  # s: a horizon over which a lightly damped model's free run means something


def window_persistence(t: ArrayLike, tip: ArrayLike, window_s: float = FREE_WINDOW_S) -> Array:
    """The tip's motion since the start of its window (m, (n, 2)), on the windows of
    :func:`windowed_free_run`: the error of predicting that the tip stays where it was. A free
    run has skill over the windows only if its error is below this."""
    t = _times(t)
    tip = _rows(tip, "tip", t.size, 2, finite=False)
    rows = max(2, int(round(window_s / float(np.median(np.diff(t))))))
    out = np.full_like(tip, np.nan)
    for start in range(0, t.size - 1, rows):
        end = min(start + rows, t.size - 1)
        out[start + 1:end + 1] = tip[start + 1:end + 1] - tip[start]
    return out


def windowed_free_run(robot: Robot, t: ArrayLike, q: ArrayLike, tensions: ArrayLike,
                      tip: ArrayLike, *, dq: ArrayLike | None = None,
                      window_s: float = FREE_WINDOW_S, step: float = 1e-3) -> Array:
    """Measured tip minus the declared model's free run (m, (n, 2)), restarted from the measured
    state at the start of every window of ``window_s``.

    The free run of the whole run (:func:`free_run`) drifts: open loop, a lightly damped model
    wanders within the friction dead band, so its error over a long run says little. Here each
    window starts from the state the sensors give: q through :func:`declared_q`, dq the logged
    velocity (lag-corrected, :func:`.friction_path.row_slopes`), the Dahl state of the declared
    friction integrated between the rows; the measured tensions are replayed as in
    :func:`residual_set`. NaN at each window's first row (the kinematic residual's, not the
    dynamics'), where the tracker gave no sample, and over a window whose free run ran away.
    """
    t = _times(t)
    n = t.size
    q = _rows(q, "q", n, 2)
    tensions = _rows(tensions, "tensions", n, 4, nonnegative=True)
    tip = _rows(tip, "tip", n, 2, finite=False)
    velocity = None if dq is None else _rows(dq, "dq", n, 2)
    if not (math.isfinite(window_s) and window_s > 0.0):
        raise ValueError(f"window_s must be a positive number of seconds, got {window_s!r}")
    delay = _terms(robot).tension_delay
    corrected = declared_q(robot, q, tensions)
    slopes = row_slopes(t, corrected, velocity)
    friction = declared_friction(robot, corrected, tensions, t=t, dq=velocity, delay=delay)
    _, acting = _tension_timeline(t, tensions, delay)  # acting[j + 1]: command j's tension
    rows = max(2, int(round(window_s / float(np.median(np.diff(t))))))
    error = np.full((n, 2), np.nan)
    for start in range(0, n - 1, rows):
        end = min(start + rows, n - 1)
        span = slice(start, end + 1)
        try:
            free = free_run(robot, t[span], acting[start + 1:end + 2], corrected[start],
                            slopes[start], step=step, friction0=friction[start], delay=delay,
                            initial=acting[start])
        except ValueError:
            continue  # ran away: the window stays NaN (a caller counts it)
        error[start + 1:end + 1] = (tip[span] - _delayed(t[span], free.tip,
                                                         tracker_delay(_effects(robot))))[1:]
    return error
