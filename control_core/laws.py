"""The sliding-mode law of one control cycle (Eqs. 11, 16-21), compiled.

One function evaluates steps 2-6 of ``SlidingModeController.step`` for all four variants (SMC,
AFSMC, SMC+Fuzzy_f, SMC+Fuzzy_s): the sliding variables, M, C, N at the measured state, the fuzzy
outputs with the current parameters, F_d, and one projected Euler step of the adaptive laws.
Compiled as a whole because at 60 Hz to 1 kHz a handful of 2-vectors costs more in Python call
overhead than in arithmetic. ``rmrc_law`` does the same for the RMRC baseline (Eq. 24).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .dynamics import _model_terms
from .fuzzy import _adapt_rows, _adapt_shared, _friction_basis, _normalized
from .kinematics import jacobian_terms, point_profiles

# rows of the output table
FORCE, ERROR, SURFACE, F_HAT, SWITCHING, DYNAMIC, STATIC = range(7)


@njit(cache=True)
def sliding_mode_law(q: np.ndarray, dq: np.ndarray, q_d: np.ndarray, dq_d: np.ndarray,
                     ddq_d: np.ndarray, dt: float, gains: tuple, model: tuple, friction: tuple,
                     switching: tuple, out: np.ndarray) -> None:
    """Fill ``out`` (7, 2) with F_d, e, s, f_hat, the switching term, M ddq_r + C dq_r and N;
    adapt ``theta_f`` (Eq. 16) and ``theta_w`` (Eq. 19) in place.

    gains = (gamma, K, W); model = (L, H, R, m1, m2, m_tip, EI, gx, gy, gz, damping);
    friction = (use, theta_f, length centres, length scales, velocity centres, velocity scales,
    Gamma, bound); switching = (use, theta_w, surface centres, surface scales, phi, bound,
    leakage, initial theta_w, step bound of neighbouring centres).
    """
    gamma, K, W = gains
    (use_friction, theta_f, length_centers, length_scales, velocity_centers, velocity_scales,
     Gamma, bound_f) = friction
    (use_switching, theta_w, surface_centers, surface_scales, phi, bound_w, leakage,
     initial_w, step_w) = switching
    e = q - q_d  # e = q - q_d
    de = dq - dq_d
    s = gamma * e + de  # s = gamma e + de
    dq_r = dq_d - gamma * e  # dq_r = dq_d - gamma e
    ddq_r = ddq_d - gamma * de
    L, H, R, m1, m2, m_tip, EI, gx, gy, gz, damping = model
    m11, m12, m22, c11, c12, c21, c22, n1, n2 = _model_terms(
        q[0], q[1], dq[0], dq[1], L, H, R, m1, m2, m_tip, EI, gx, gy, gz)  # Eq. (9)
    # M ddq_r + C dq_r (+ D dq_r for a declared backbone damping, Slotine-Li form)
    out[DYNAMIC, 0] = (m11 * ddq_r[0] + m12 * ddq_r[1] + c11 * dq_r[0] + c12 * dq_r[1]
                       + damping * dq_r[0])
    out[DYNAMIC, 1] = (m12 * ddq_r[0] + m22 * ddq_r[1] + c21 * dq_r[0] + c22 * dq_r[1]
                       + damping * dq_r[1])
    out[STATIC, 0], out[STATIC, 1] = n1, n2
    out[F_HAT, 0] = out[F_HAT, 1] = 0.0
    if use_friction:
        xi_f = _friction_basis(q[0], q[1], dq[0], dq[1], length_centers, length_scales,
                               velocity_centers, velocity_scales)  # Eq. (15)
        for k in range(2):
            out[F_HAT, k] = np.dot(theta_f[k], xi_f)  # Eq. (17)
    xi_s = np.empty((2, surface_centers.size))
    for k in range(2):
        if use_switching:
            xi_s[k] = _normalized(s[k], surface_centers, surface_scales)
            out[SWITCHING, k] = np.dot(theta_w[k], xi_s[k])  # Eq. (20)
        else:
            out[SWITCHING, k] = W[k] * np.sign(s[k])  # Eq. (11)
        out[FORCE, k] = (out[DYNAMIC, k] + out[STATIC, k] + out[F_HAT, k] - out[SWITCHING, k]
                         - K[k] * s[k])  # Eq. (21); Eq. (11) without f_hat
        out[ERROR, k], out[SURFACE, k] = e[k], s[k]
    if use_friction:
        _adapt_shared(theta_f, -dt / Gamma * s, xi_f, bound_f)  # Eq. (16), projected
    if use_switching:
        # Eq. (19), with the leakage and the projections (value, and slope for AFSMC-RA)
        _adapt_rows(theta_w, dt / phi * s, xi_s, bound_w, np.exp(-leakage * dt), initial_w,
                    step_w)


@njit(cache=True)
def rmrc_law(q: np.ndarray, dq: np.ndarray, tip: np.ndarray, p_d: np.ndarray, v_d: np.ndarray,
             dt: float, Kp: np.ndarray, servo: tuple, geometry: tuple, command: np.ndarray,
             out: np.ndarray) -> None:
    """One cycle of RMRC (Eq. 24 and its tendon servo, ``controllers.RMRC``), compiled so that
    the object and the compiled loops run the same arithmetic.

    Fills ``out`` (7, 2) like ``sliding_mode_law`` (F_d, e = q - q_c; the sliding-mode rows are
    zero) and advances ``command`` (2, 2): row 0 the commanded length q_c (NaN before the first
    cycle, which starts it at the measured q), row 1 this cycle's dq_c. ``tip`` is NaN where the
    tracker gave no sample: p is then the encoders' forward kinematics (Eq. 2).
    servo = (k_s, d_s); geometry = (L, H, R, stroke).
    """
    servo_kp, servo_kd = servo
    L, H, R, stroke = geometry
    q1, q2 = q[0], q[1]
    if not (math.isfinite(command[0, 0]) and math.isfinite(command[0, 1])):
        command[0, 0], command[0, 1] = q1, q2
    profiles = point_profiles(1.0, L, H, L, H, (q1 * q1 + q2 * q2) / (R * R))  # the tip
    tx, ty = tip[0], tip[1]
    if not (math.isfinite(tx) and math.isfinite(ty)):  # Eq. (2) from the encoders
        tx, ty = -q1 / R * profiles[0], -q2 / R * profiles[0]
    # Eq. (24): dq_c = J(q)^-1 (v_d + K_p (p_d - p)), by Cramer's rule
    w1, w2 = v_d[0] + Kp[0] * (p_d[0] - tx), v_d[1] + Kp[1] * (p_d[1] - ty)
    j11, j12, j21, j22, _, _ = jacobian_terms(profiles, R, q1, q2)
    det = j11 * j22 - j12 * j21
    dqc1, dqc2 = (j22 * w1 - j12 * w2) / det, (j11 * w2 - j21 * w1) / det
    command[1, 0], command[1, 1] = dqc1, dqc2
    for k in range(2):
        rate = command[1, k]
        command[0, k] = min(max(command[0, k] + dt * rate, -stroke), stroke)  # the stroke
        e = q[k] - command[0, k]
        out[FORCE, k] = -servo_kp * e + servo_kd * (rate - dq[k])  # the PD tendon servo
        out[ERROR, k] = e
        out[SURFACE, k] = out[F_HAT, k] = out[SWITCHING, k] = 0.0
        out[DYNAMIC, k] = out[STATIC, k] = 0.0
