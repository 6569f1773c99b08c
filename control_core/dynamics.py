"""Two-mass Lagrangian dynamics in tendon space (Eqs. 4-9):

    M(q) ddq + C(q, dq) dq + N(q) + f = Q.

With point masses, T = 1/2 sum_i m_i |J_i dq|^2 gives M = sum_i m_i J_i^T J_i, and the
Christoffel symbols of M reduce exactly to C = sum_i m_i J_i^T dJ_i/dt (so Mdot - 2C =
sum_i m_i (Jdot_i^T J_i - J_i^T Jdot_i) is skew-symmetric, Lemma 1). N = dU/dq with
U = -sum_i m_i g^T p_i + E I theta^2 / (2 L) and theta^2 = |q|^2 / R^2, so the elastic part is
exactly E I q / (L R^2). All Jacobians are analytic (``kinematics``), finite at theta = 0.
"""

from __future__ import annotations

import numpy as np

from numba import njit

from .kinematics import (bending_parameter, jacobian_rate_terms, jacobian_terms, mass_points,
                         point_position, point_profiles, tip_point)
from .robot import Robot


def model_terms(robot: Robot, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                         np.ndarray]:
    """M (2, 2), C (2, 2), N (2,) of Eq. (9) at (q, dq), SI units (kg, kg/s, N)."""
    gx, gy, gz = robot.gravity_xyz
    m11, m12, m22, c11, c12, c21, c22, n1, n2 = _model_terms(
        float(q[0]), float(q[1]), float(dq[0]), float(dq[1]), robot.L, robot.H, robot.R,
        robot.m1, robot.m2, robot.terms.tip_mass, robot.E * robot.I, gx, gy, gz)
    return (np.array([[m11, m12], [m12, m22]]), np.array([[c11, c12], [c21, c22]]),
            np.array([n1, n2]))


@njit(cache=True)
def _model_terms(q1: float, q2: float, dq1: float, dq2: float, L: float, H: float, R: float,
                 m1: float, m2: float, m_tip: float, EI: float, gx: float, gy: float,
                 gz: float) -> tuple[float, ...]:
    """The entries of M, C, N in plain floats, compiled (the per-cycle hot path)."""
    w = (q1 * q1 + q2 * q2) / (R * R)
    elastic = EI / (L * R * R)  # d/dq of E I theta^2 / (2 L) = E I q / (L R^2), Eq. (8)
    m11 = m12 = m22 = c11 = c12 = c21 = c22 = 0.0
    n1, n2 = elastic * q1, elastic * q2
    # m1 at the arc midpoint, m2 at H/2 along the end tangent (kinematics.mass_points), and a
    # declared point mass at the tip (robot.terms.tip_mass)
    for mass, lam, aC, aS, bS, bCo in ((m1, 0.25, L / 4.0, 0.0, L / 2.0, 0.0),
                                       (m2, 1.0, L, H / 2.0, L, H / 2.0),
                                       (m_tip, 1.0, L, H, L, H)):
        if mass == 0.0:
            continue
        profiles = point_profiles(lam, aC, aS, bS, bCo, w)
        j11, j12, j21, j22, j31, j32 = jacobian_terms(profiles, R, q1, q2)
        d11, d12, d21, d22, d31, d32 = jacobian_rate_terms(profiles, R, q1, q2, dq1, dq2)
        m11 += mass * (j11 * j11 + j21 * j21 + j31 * j31)  # M = sum m J^T J, Eq. (5)
        m12 += mass * (j11 * j12 + j21 * j22 + j31 * j32)
        m22 += mass * (j12 * j12 + j22 * j22 + j32 * j32)
        c11 += mass * (j11 * d11 + j21 * d21 + j31 * d31)  # C = sum m J^T Jdot (Christoffel)
        c12 += mass * (j11 * d12 + j21 * d22 + j31 * d32)
        c21 += mass * (j12 * d11 + j22 * d21 + j32 * d31)
        c22 += mass * (j12 * d12 + j22 * d22 + j32 * d32)
        n1 -= mass * (j11 * gx + j21 * gy + j31 * gz)  # N_g = -sum m J^T g, Eq. (7)
        n2 -= mass * (j12 * gx + j22 * gy + j32 * gz)
    return m11, m12, m22, c11, c12, c21, c22, n1, n2


def mass_matrix(robot: Robot, q: np.ndarray) -> np.ndarray:
    """M(q) alone."""
    return model_terms(robot, q, np.zeros(2))[0]


def kinetic_energy(robot: Robot, q: np.ndarray, dq: np.ndarray) -> float:
    """T = 1/2 dq^T M dq (Eq. 5)."""
    dq = np.asarray(dq, dtype=float)
    return 0.5 * float(dq @ mass_matrix(robot, q) @ dq)


def potential_energy(robot: Robot, q: np.ndarray) -> float:
    """U = -sum m_i g^T p_i + E I theta^2 / (2 L) (Eqs. 7-8)."""
    q = np.asarray(q, dtype=float)
    elastic = robot.bending_stiffness * bending_parameter(robot, q) / 2.0
    masses = (robot.m1, robot.m2, robot.terms.tip_mass)
    gravity = sum(mass * float(robot.gravity @ point_position(robot, point, q))
                  for mass, point in zip(masses, (*mass_points(robot), tip_point(robot))))
    return elastic - gravity


def forward_dynamics(robot: Robot, q: np.ndarray, dq: np.ndarray,
                     generalized_force: np.ndarray) -> np.ndarray:
    """ddq = M^-1 (Q - C dq - D dq - N), friction and other forces already folded into Q; D is the
    declared effects' damping (``robot.terms``)."""
    M, C, N = model_terms(robot, q, dq)
    N = N + robot.terms.damping * np.asarray(dq, dtype=float)
    return np.linalg.solve(M, np.asarray(generalized_force, dtype=float) - C @ dq - N)
