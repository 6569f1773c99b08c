"""Compiled physics of the arm: rigid two-mass model, Dahl/capstan tendon friction, loads.

Pure numerics shared by the simulator (drivers/simulator) and the residual analysis, which
integrates the *declared* model along a recorded run.

Equation of motion (CONVENTIONS.md, Eq. 9 with the plant's own extras):

    M(q) ddq + C(q, dq) dq + N(q) + f + D dq = Q - Q_load(q),     Q_i = T_{i+2} - T_i,

with M, C, N summed over point masses (m1, m2 and any tip payload), f the Dahl friction state of
each tendon pair, D an optional backbone viscous damping, Q_load the generalized force of a
string pulling the tip toward a fixed pulley.

Integration: fixed step h (<= 1 ms). Each step is split: (1) classic RK4 of (q, dq) with the
friction state held, (2) an exact update of the Dahl state over the step's displacement. The
Dahl law is rate-independent, df/dx = sigma |1 - u|^alpha sgn(1 - u), u = f sgn(dx) / f_c
(Eq. B.1), and f_c = T_pull (1 - exp(-mu theta)) (Eq. B.2) can pass through zero where a pair
switches tendons. An explicit step diverges there; this one integrates Eq. (B.1) over the step's
displacement in closed form (f_c held over the step), so |f| <= f_c holds after every step by
construction, for any alpha.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .kinematics import jacobian_rate_terms, jacobian_terms, point_profiles

# columns of the point-mass table
LAM, A_C, A_S, B_S, B_CO, MASS = range(6)


@njit(cache=True)
def accelerations(q1: float, q2: float, v1: float, v2: float, Q1: float, Q2: float, R: float,
                  L: float, H: float, elastic: float, gx: float, gy: float, gz: float,
                  points: np.ndarray, damping: float, string_force: float, px: float, py: float,
                  pz: float) -> tuple[float, float]:
    """ddq of the arm under generalized force Q (friction already folded into Q)."""
    w = (q1 * q1 + q2 * q2) / (R * R)
    m11 = m12 = m22 = 0.0
    h1 = elastic * q1 + damping * v1  # N + D dq + C dq, accumulated below
    h2 = elastic * q2 + damping * v2
    for k in range(points.shape[0]):
        mass = points[k, MASS]
        if mass == 0.0:
            continue
        profiles = point_profiles(points[k, LAM], points[k, A_C], points[k, A_S],
                                  points[k, B_S], points[k, B_CO], w)
        j11, j12, j21, j22, j31, j32 = jacobian_terms(profiles, R, q1, q2)
        d11, d12, d21, d22, d31, d32 = jacobian_rate_terms(profiles, R, q1, q2, v1, v2)
        m11 += mass * (j11 * j11 + j21 * j21 + j31 * j31)
        m12 += mass * (j11 * j12 + j21 * j22 + j31 * j32)
        m22 += mass * (j12 * j12 + j22 * j22 + j32 * j32)
        # C dq with C = sum m J^T Jdot, and -sum m J^T g
        jd1 = d11 * v1 + d12 * v2
        jd2 = d21 * v1 + d22 * v2
        jd3 = d31 * v1 + d32 * v2
        h1 += mass * (j11 * jd1 + j21 * jd2 + j31 * jd3 - (j11 * gx + j21 * gy + j31 * gz))
        h2 += mass * (j12 * jd1 + j22 * jd2 + j32 * jd3 - (j12 * gx + j22 * gy + j32 * gz))
    if string_force != 0.0:
        # a string from the tip to a fixed pulley: F = |F| (pulley - tip) / |pulley - tip|
        profiles = point_profiles(1.0, L, H, L, H, w)
        a, b = profiles[0], profiles[3]
        tx, ty, tz = -q1 / R * a, -q2 / R * a, b
        dx, dy, dz = px - tx, py - ty, pz - tz
        norm = math.sqrt(dx * dx + dy * dy + dz * dz)
        fx, fy, fz = string_force * dx / norm, string_force * dy / norm, string_force * dz / norm
        j11, j12, j21, j22, j31, j32 = jacobian_terms(profiles, R, q1, q2)
        h1 -= j11 * fx + j21 * fy + j31 * fz  # generalized force J^T F of the string
        h2 -= j12 * fx + j22 * fy + j32 * fz
    r1, r2 = Q1 - h1, Q2 - h2
    det = m11 * m22 - m12 * m12
    if not det > 0.0:  # only far outside any physical state: let the caller see NaN
        return math.nan, math.nan
    return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det


@njit(cache=True)
def dahl_update(f: float, displacement: float, f_c: float, sigma: float, alpha: float) -> float:
    """Dahl state after a displacement at fixed f_c (Eq. B.1), implicit, |f| <= f_c kept."""
    if f_c <= 0.0:
        return 0.0
    if f > f_c:
        f = f_c  # f_c fell below the state (tension dropped): the bound binds first
    elif f < -f_c:
        f = -f_c
    if displacement == 0.0:
        return f
    direction = 1.0 if displacement > 0.0 else -1.0
    u0 = f * direction / f_c  # in [-1, 1]; it moves toward 1 in the direction of travel
    kappa = sigma * abs(displacement) / f_c
    # du/dkappa = (1 - u)^alpha for z = 1 - u in [0, 2], solved in closed form over the step
    z0 = 1.0 - u0
    if alpha == 1.0:
        z = z0 * math.exp(-kappa)
    elif alpha < 1.0:  # z^(1 - alpha) falls linearly and reaches 0 in finite travel
        base = z0 ** (1.0 - alpha) - (1.0 - alpha) * kappa
        z = base ** (1.0 / (1.0 - alpha)) if base > 0.0 else 0.0
    else:  # z^(1 - alpha) grows linearly; z = 0 (full sliding) is a fixed point
        z = 0.0 if z0 == 0.0 else (z0 ** (1.0 - alpha) + (alpha - 1.0) * kappa) ** (
            -1.0 / (alpha - 1.0))
    u = 1.0 - z
    return u * direction * f_c


@njit(cache=True)
def integrate(state: np.ndarray, tensions: np.ndarray, h: float, R: float, L: float, H: float,
              elastic: float, gx: float, gy: float, gz: float, points: np.ndarray,
              damping: float, string_force: float, px: float, py: float, pz: float,
              mu: float, sigma: float, alpha: float, friction_on: bool,
              q_trace: np.ndarray, tip_trace: np.ndarray, q_limit: float,
              v_limit: float) -> int:
    """Advance state = [q1, q2, dq1, dq2, f1, f2] over len(tensions) steps of h, in place.

    ``tensions[j]`` (T_1..T_4, already >= 0) acts during step j; ``q_trace[j]`` and
    ``tip_trace[j]`` receive q and the tip [x, y] at the end of step j (for the encoder's velocity
    estimate and the tracker's latency).

    Returns -1, or the index of the first step after which the state is not finite or beyond
    ``q_limit`` / ``v_limit`` (the state is then left as it was before that step).
    """
    q1, q2, v1, v2, f1, f2 = state[0], state[1], state[2], state[3], state[4], state[5]
    for j in range(tensions.shape[0]):
        t1, t2, t3, t4 = tensions[j, 0], tensions[j, 1], tensions[j, 2], tensions[j, 3]
        Q1, Q2 = t3 - t1 - f1, t4 - t2 - f2  # Q_i = T_{i+2} - T_i, minus the friction held
        args = (R, L, H, elastic, gx, gy, gz, points, damping, string_force, px, py, pz)
        a1, b1 = accelerations(q1, q2, v1, v2, Q1, Q2, *args)
        a2, b2 = accelerations(q1 + 0.5 * h * v1, q2 + 0.5 * h * v2, v1 + 0.5 * h * a1,
                               v2 + 0.5 * h * b1, Q1, Q2, *args)
        a3, b3 = accelerations(q1 + 0.5 * h * (v1 + 0.5 * h * a1),
                               q2 + 0.5 * h * (v2 + 0.5 * h * b1), v1 + 0.5 * h * a2,
                               v2 + 0.5 * h * b2, Q1, Q2, *args)
        a4, b4 = accelerations(q1 + h * (v1 + 0.5 * h * a2), q2 + h * (v2 + 0.5 * h * b2),
                               v1 + h * a3, v2 + h * b3, Q1, Q2, *args)
        n1 = q1 + h * (v1 + h * (a1 + a2 + a3) / 6.0)
        n2 = q2 + h * (v2 + h * (b1 + b2 + b3) / 6.0)
        v1 = v1 + h * (a1 + 2.0 * a2 + 2.0 * a3 + a4) / 6.0
        v2 = v2 + h * (b1 + 2.0 * b2 + 2.0 * b3 + b4) / 6.0
        if friction_on:
            theta = math.sqrt(n1 * n1 + n2 * n2) / R
            capstan = 1.0 - math.exp(-mu * theta)
            f1 = dahl_update(f1, n1 - q1, max(t1, t3) * capstan, sigma, alpha)  # Eq. (B.2)
            f2 = dahl_update(f2, n2 - q2, max(t2, t4) * capstan, sigma, alpha)
        if not (abs(n1) <= q_limit and abs(n2) <= q_limit and abs(v1) <= v_limit
                and abs(v2) <= v_limit):  # also catches NaN: comparisons with NaN are False
            return j
        q1, q2 = n1, n2
        q_trace[j, 0], q_trace[j, 1] = q1, q2
        a_tip = point_profiles(1.0, L, H, L, H, (q1 * q1 + q2 * q2) / (R * R))[0]
        tip_trace[j, 0], tip_trace[j, 1] = -q1 / R * a_tip, -q2 / R * a_tip
        state[0], state[1], state[2], state[3], state[4], state[5] = q1, q2, v1, v2, f1, f2
    return -1
