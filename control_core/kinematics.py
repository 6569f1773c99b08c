"""Constant-curvature kinematics in actuator space (Eqs. 1-3), finite at theta = 0.

Every point of the arm is written as

    p(q) = [-(q1 / R) a(w), -(q2 / R) a(w), b(w)],    w = theta^2 = (q1^2 + q2^2) / R^2,

because the bending direction is -q / |q| (CONVENTIONS.md: phi = atan2(-q2, -q1)) and the
in-plane offsets divided by theta are *even* functions of theta. ``a`` and ``b`` are combinations
of three entire functions of w,

    S(w) = sin(theta) / theta,   Cq(w) = (1 - cos theta) / theta^2,   Co(w) = cos(theta),

evaluated with their first two derivatives in w by Taylor series for theta <= 1 rad and closed
forms above. Positions, Jacobians, their derivatives, M, C and N therefore have no 0/0 anywhere,
theta = 0 included, and no precision loss near it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit

from .robot import Robot

SERIES_BELOW = 0.25  # w = theta^2 at or below which the Taylor series is used (theta <= 0.5)


def _series_table(terms: int = 8) -> tuple[tuple[float, ...], ...]:
    """Horner rows, highest power first, of S, S', S'', Cq, Cq', Cq'' in powers of w, where
    S = sum_k (-w)^k / (2k+1)! and Cq = sum_k (-w)^k / (2k+2)!."""
    columns = []
    for shift in (1, 2):
        coef = [(-1.0) ** k / math.factorial(2 * k + shift) for k in range(terms + 2)]
        d1 = [(k + 1) * coef[k + 1] for k in range(terms + 1)]
        d2 = [(k + 1) * d1[k + 1] for k in range(terms)]
        columns += [coef[:terms], d1[:terms], d2[:terms]]
    return tuple(zip(*(reversed(column) for column in columns)))


_SERIES_ROWS = np.array(_series_table())  # (8, 6), a constant baked into the compiled code


@njit(cache=True)
def even_functions(w: float) -> tuple[float, float, float, float, float, float, float, float,
                                      float]:
    """(S, S', S'', Cq, Cq', Cq'', Co, Co', Co'') at w = theta^2 >= 0, derivatives in w.

    Taylor series (8 terms, truncation below 1e-19 relative) for w <= 1/4, where the closed
    forms cancel; closed forms above, where their rounding error stays below about 1e-12
    relative (checked against exact rational series in tests/test_kinematics.py).
    Co, Co', Co'' follow exactly from Co = 1 - w Cq, Co' = -S/2.
    """
    if w <= SERIES_BELOW:
        S = S1 = S2 = C = C1 = C2 = 0.0
        for row in _SERIES_ROWS:  # six Horner schemes in one pass
            S, S1, S2 = S * w + row[0], S1 * w + row[1], S2 * w + row[2]
            C, C1, C2 = C * w + row[3], C1 * w + row[4], C2 * w + row[5]
        cos_theta = 1.0 - w * C
    else:
        theta = math.sqrt(w)
        cos_theta = math.cos(theta)
        S = math.sin(theta) / theta
        C = (1.0 - cos_theta) / w
        S1 = (cos_theta - S) / (2.0 * w)
        S2 = (-w * S - 3.0 * (cos_theta - S)) / (4.0 * w * w)
        C1 = (0.5 * S - C) / w
        C2 = (0.5 * S1 - 2.0 * C1) / w
    return S, S1, S2, C, C1, C2, cos_theta, -0.5 * S, -0.5 * S1


@dataclass(frozen=True)
class ArmPoint:
    """A material point as a(w) = aC Cq(lam w) + aS S(lam w), b(w) = bS S(lam w) + bCo Co(lam w)."""

    lam: float
    aC: float
    aS: float
    bS: float
    bCo: float

    def profiles(self, w: float) -> tuple[float, float, float, float, float, float]:
        """(a, a', a'', b, b', b'') at w, derivatives with respect to w."""
        return point_profiles(self.lam, self.aC, self.aS, self.bS, self.bCo, w)


@njit(cache=True)
def point_profiles(lam: float, aC: float, aS: float, bS: float, bCo: float,
                   w: float) -> tuple[float, float, float, float, float, float]:
    """``ArmPoint.profiles`` on plain numbers (compiled: the hot path of ``model_terms``)."""
    S, S1, S2, C, C1, C2, O, O1, O2 = even_functions(lam * w)
    lam2 = lam * lam
    return (aC * C + aS * S, lam * (aC * C1 + aS * S1), lam2 * (aC * C2 + aS * S2),
            bS * S + bCo * O, lam * (bS * S1 + bCo * O1), lam2 * (bS * S2 + bCo * O2))


def tip_point(robot: Robot) -> ArmPoint:
    """Eq. (2): end of the arc plus H along the end tangent."""
    return _tip_point(robot.L, robot.H)


@lru_cache(maxsize=64)
def _tip_point(L: float, H: float) -> ArmPoint:
    return ArmPoint(lam=1.0, aC=L, aS=H, bS=L, bCo=H)


def mass_points(robot: Robot) -> tuple[ArmPoint, ArmPoint]:
    """m1 at the arc midpoint (arc length L/2); m2 at H/2 along the end tangent."""
    return _mass_points(robot.L, robot.H)


@lru_cache(maxsize=64)
def _mass_points(L: float, H: float) -> tuple[ArmPoint, ArmPoint]:
    mid = ArmPoint(lam=0.25, aC=L / 4.0, aS=0.0, bS=L / 2.0, bCo=0.0)
    end = ArmPoint(lam=1.0, aC=L, aS=H / 2.0, bS=L, bCo=H / 2.0)
    return mid, end


def arc_point(robot: Robot, u: float) -> ArmPoint:
    """The backbone point at arc length u L (0 <= u <= 1)."""
    return ArmPoint(lam=u * u, aC=robot.L * u * u, aS=0.0, bS=robot.L * u, bCo=0.0)


@njit(cache=True)
def jacobian_terms(profiles: tuple[float, ...], R: float, q1: float,
                   q2: float) -> tuple[float, float, float, float, float, float]:
    """d p / d q of a point, row-major (J11, J12, J21, J22, J31, J32), from its profiles:

        J_xy = -(a I + a' c q q^T) / R,   J_z = b' c q^T,   c = 2 / R^2.

    Scalar arithmetic, compiled with numba: it is the hot path of every control cycle, and
    2 x 2 numpy operations cost microseconds each in call overhead.
    """
    a, a1, _, _, b1, _ = profiles
    c = 2.0 / (R * R)
    k = a1 * c
    j12 = -k * q1 * q2 / R
    return (-(a + k * q1 * q1) / R, j12, j12, -(a + k * q2 * q2) / R, b1 * c * q1, b1 * c * q2)


@njit(cache=True)
def jacobian_rate_terms(profiles: tuple[float, ...], R: float, q1: float, q2: float, dq1: float,
                        dq2: float) -> tuple[float, float, float, float, float, float]:
    """d/dt (d p / d q) along (q, dq), row-major like ``jacobian_terms``:

        Jdot_xy = -(a' c ((q.dq) I + dq q^T + q dq^T) + a'' c^2 (q.dq) q q^T) / R,
        Jdot_z = b' c dq^T + b'' c^2 (q.dq) q^T.
    """
    _, a1, a2, _, b1, b2 = profiles
    c = 2.0 / (R * R)
    k = a1 * c
    q_dq = q1 * dq1 + q2 * dq2
    k2 = a2 * c * c * q_dq
    d12 = -(k * (dq1 * q2 + q1 * dq2) + k2 * q1 * q2) / R
    kz = b2 * c * c * q_dq
    return (-(k * (q_dq + 2.0 * q1 * dq1) + k2 * q1 * q1) / R, d12, d12,
            -(k * (q_dq + 2.0 * q2 * dq2) + k2 * q2 * q2) / R,
            b1 * c * dq1 + kz * q1, b1 * c * dq2 + kz * q2)


def point_kinematics(point: ArmPoint, R: float, q1: float, q2: float, dq1: float = 0.0,
                     dq2: float = 0.0) -> tuple[tuple[float, ...], tuple[float, ...],
                                                tuple[float, ...]]:
    """Position (x, y, z), Jacobian and Jacobian rate of one arm point, as plain floats."""
    profiles = point.profiles((q1 * q1 + q2 * q2) / (R * R))
    a, b = profiles[0], profiles[3]
    return ((-q1 / R * a, -q2 / R * a, b), jacobian_terms(profiles, R, q1, q2),
            jacobian_rate_terms(profiles, R, q1, q2, dq1, dq2))


def bending_parameter(robot: Robot, q: np.ndarray) -> float:
    """w = theta^2."""
    return float(q[0] * q[0] + q[1] * q[1]) / (robot.R * robot.R)


def configuration(robot: Robot, q: np.ndarray) -> tuple[float, float]:
    """Eq. (1) under CONVENTIONS.md: (phi, theta); phi = 0 by convention at theta = 0."""
    q = np.asarray(q, dtype=float)
    theta = float(np.hypot(q[0], q[1])) / robot.R
    phi = float(np.arctan2(-q[1], -q[0])) if theta > 0.0 else 0.0
    return phi, theta


def point_position(robot: Robot, point: ArmPoint, q: np.ndarray) -> np.ndarray:
    """3-D position of an arm point in the base frame (m)."""
    return np.array(point_kinematics(point, robot.R, float(q[0]), float(q[1]))[0])


def point_jacobian(robot: Robot, point: ArmPoint, q: np.ndarray) -> np.ndarray:
    """d p / d q of an arm point, shape (3, 2)."""
    return np.array(point_kinematics(point, robot.R, float(q[0]), float(q[1]))[1]).reshape(3, 2)


def point_jacobian_dot(robot: Robot, point: ArmPoint, q: np.ndarray,
                       dq: np.ndarray) -> np.ndarray:
    """d/dt (d p / d q) along (q, dq), shape (3, 2)."""
    jac_dot = point_kinematics(point, robot.R, float(q[0]), float(q[1]), float(dq[0]),
                               float(dq[1]))[2]
    return np.array(jac_dot).reshape(3, 2)


def tip_position(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Eq. (2): the task-space tip p = [x, y] (m)."""
    return point_position(robot, tip_point(robot), q)[:2]


def tip_positions(robot: Robot, q: np.ndarray) -> np.ndarray:
    """``tip_position`` of every row of ``q`` (n, 2) at once: (n, 2), compiled."""
    point = tip_point(robot)
    table = np.array([[point.lam, point.aC, point.aS, point.bS, point.bCo]])
    return _positions(table, robot.R, np.ascontiguousarray(q, dtype=float).reshape(-1, 2))[:, 0, :2]


def tip_position_3d(robot: Robot, q: np.ndarray) -> np.ndarray:
    """The tip [x, y, z] (m); z follows from x, y and is given where a 3-D point is needed."""
    return point_position(robot, tip_point(robot), q)


def jacobian(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Eq. (3): dp/dt = J(q) dq/dt, the (2, 2) task Jacobian. At theta = 0, J = -(L/2 + H)/R I."""
    return point_jacobian(robot, tip_point(robot), q)[:2]


def jacobian_dot(robot: Robot, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """dJ/dt along (q, dq): the task acceleration is J ddq + Jdot dq."""
    return point_jacobian_dot(robot, tip_point(robot), q, dq)[:2]


def backbone(robot: Robot, q: np.ndarray, n_points: int = 20,
             include_tip: bool = True) -> np.ndarray:
    """Backbone centre line sampled at ``n_points`` equal arc-length steps from the base
    (first row, the origin) to the arc end, then the tip if ``include_tip``: shape (n, 3)."""
    return backbones(robot, np.asarray(q, dtype=float).reshape(1, 2), n_points, include_tip)[0]


def backbones(robot: Robot, q: np.ndarray, n_points: int = 20,
              include_tip: bool = True) -> np.ndarray:
    """``backbone`` of every row of ``q`` (k, 2) at once: shape (k, n, 3)."""
    if n_points < 2:
        raise ValueError(f"backbone needs n_points >= 2, got {n_points}")
    points = [arc_point(robot, u) for u in np.linspace(0.0, 1.0, n_points)]
    if include_tip:
        points.append(tip_point(robot))
    table = np.array([[p.lam, p.aC, p.aS, p.bS, p.bCo] for p in points])
    return _positions(table, robot.R, np.ascontiguousarray(q, dtype=float).reshape(-1, 2))


@njit(cache=True)
def _positions(table: np.ndarray, R: float, q: np.ndarray) -> np.ndarray:
    """Positions [-(q/R) a(w), b(w)] (Eq. 2) of the arm points in ``table`` for each row of q."""
    out = np.empty((q.shape[0], table.shape[0], 3))
    for i in range(q.shape[0]):
        q1, q2 = q[i, 0], q[i, 1]
        w = (q1 * q1 + q2 * q2) / (R * R)
        for j in range(table.shape[0]):
            profiles = point_profiles(table[j, 0], table[j, 1], table[j, 2], table[j, 3],
                                      table[j, 4], w)
            a, b = profiles[0], profiles[3]
            out[i, j, 0], out[i, j, 1], out[i, j, 2] = -q1 / R * a, -q2 / R * a, b
    return out


def disk_frames(robot: Robot, q: np.ndarray, n_disks: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames of ``n_disks`` spacer disks at equal arc-length steps from the base (first) to the
    arc end (last): centres (n, 3) on the backbone and rotations (n, 3, 3) whose third column is
    the backbone's tangent. Constant curvature: the disk at arc fraction u is the base frame
    turned by theta u about z x (cos phi, sin phi, 0), the axis normal to the bending plane."""
    if n_disks < 2:
        raise ValueError(f"need at least 2 disks, got {n_disks}")
    centres = backbone(robot, q, n_disks, include_tip=False)
    phi, theta = configuration(robot, q)
    axis = np.array([-math.sin(phi), math.cos(phi), 0.0])
    cross = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]],
                      [-axis[1], axis[0], 0.0]])
    rotations = np.empty((n_disks, 3, 3))
    for k, u in enumerate(np.linspace(0.0, 1.0, n_disks)):  # Rodrigues
        angle = theta * u
        rotations[k] = (np.eye(3) + math.sin(angle) * cross
                        + (1.0 - math.cos(angle)) * cross @ cross)
    return centres, rotations


def tendon_paths(robot: Robot, q: np.ndarray, n_disks: int) -> np.ndarray:
    """Where tendons 1..4 pass the disks of ``disk_frames``: (4, n, 3); tendon i sits at radius
    R on the disk's own x / y axes (CONVENTIONS.md: tendon 1 on +x, 2 on +y, 3 on -x, 4 on -y),
    so its polyline's length is L + q_i (L - q_i for tendons 3, 4) as n grows."""
    centres, rotations = disk_frames(robot, q, n_disks)
    offsets = robot.R * np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0],
                                  [0.0, -1.0, 0.0]])
    return centres[None, :, :] + np.einsum("nij,tj->tni", rotations, offsets)


def radial_reach(robot: Robot, theta: float) -> tuple[float, float]:
    """Tip distance from the base axis, r(theta) = L (1 - cos theta)/theta + H sin theta, and
    dr/dtheta. Written through the even functions, so it is exact near theta = 0."""
    return radial_reach_of(robot.L, robot.H, theta)


@njit(cache=True)
def radial_reach_of(L: float, H: float, theta: float) -> tuple[float, float]:
    """``radial_reach`` for a bare geometry (L, H)."""
    S, S1, _, C, C1, _, _, _, _ = even_functions(theta * theta)
    f, f1 = L * C + H * S, L * C1 + H * S1
    # r = theta f(theta^2)  ->  dr/dtheta = f + 2 theta^2 f'
    return theta * f, f + 2.0 * theta * theta * f1


@njit(cache=True)
def solve_bend(L: float, H: float, distance: float, theta_max: float, theta_start: float,
               tol: float, max_iter: int) -> float:
    """The theta in [0, theta_max] with r(theta) = distance, r increasing there: Newton from
    ``theta_start`` (a negative start means the small-angle one), bisection-safeguarded."""
    lo, hi = 0.0, theta_max
    theta = distance / (L / 2.0 + H) if theta_start < 0.0 else theta_start
    theta = min(max(theta, 0.0), theta_max)
    for _ in range(max_iter):
        r, dr = radial_reach_of(L, H, theta)
        residual = r - distance
        if residual > 0.0:
            hi = theta
        else:
            lo = theta
        if abs(residual) <= tol * distance:
            break
        step = theta - residual / dr if dr > 0.0 else -1.0
        theta = step if lo < step < hi else 0.5 * (lo + hi)
    return theta
