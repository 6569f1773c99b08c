"""Inverse kinematics: differential (Eq. 3 inverted) and full (p -> q), with the workspace check.

Under constant curvature the tip moves in the bending plane, so its direction in x-y is exactly
-q/|q| and its distance from the axis is r(theta) (``radial_reach``). The full IK is therefore a
1-D problem, r(theta) = |p|, solved by Newton's method from the small-angle start
theta0 = |p| / (L/2 + H), safeguarded by bisection on the bracket where r is increasing.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numba import njit

from .kinematics import jacobian, radial_reach_of, solve_bend
from .robot import Robot

# status of ``_solve_ik``
INSIDE, CLAMPED, OUTSIDE = 0, 1, -1


class WorkspaceError(ValueError):
    """A task-space target the robot cannot reach within its limits."""


@lru_cache(maxsize=64)
def _monotone_bend_limit(L: float, H: float, bend: float) -> float:
    """Largest theta <= bend over which r(theta) is strictly increasing (IK is unique there)."""
    thetas = np.linspace(0.0, bend, 2001)
    slopes = np.array([radial_reach_of(L, H, t)[1] for t in thetas])
    falling = np.nonzero(slopes <= 0.0)[0]
    return float(bend if falling.size == 0 else thetas[max(falling[0] - 1, 0)])


def bend_limit(robot: Robot) -> float:
    """The bending angle up to which the IK is unique: min(bend limit, first maximum of r)."""
    return _monotone_bend_limit(robot.L, robot.H, robot.limits.bend)


def workspace_radius(robot: Robot, phi: float) -> float:
    """Largest reachable |p| in the direction phi of the tip."""
    return _direction_limits(robot.L, robot.H, robot.R, bend_limit(robot), robot.limits.stroke,
                             phi)[1]


@njit(cache=True)
def _direction_limits(L: float, H: float, R: float, bend_max: float, stroke: float,
                      phi: float) -> tuple[float, float]:
    """Largest bend and reach (theta_max, r_max) in the bending direction phi: the bend limit,
    or the stroke, which tendon i meets first at R theta max(|cos phi|, |sin phi|)."""
    share = max(abs(math.cos(phi)), abs(math.sin(phi)))
    theta_max = min(bend_max, stroke / (R * share))
    return theta_max, radial_reach_of(L, H, theta_max)[0]


def outside_workspace(robot: Robot, points: np.ndarray) -> np.ndarray:
    """For each target [x, y] of ``points`` (n, 2): True where the IK would raise
    :class:`WorkspaceError` (the same test as ``inverse_kinematics``, without solving)."""
    points = np.ascontiguousarray(points, dtype=float).reshape(-1, 2)
    return _outside(points, robot.L, robot.H, robot.R, bend_limit(robot), robot.limits.stroke)


@njit(cache=True)
def _outside(points: np.ndarray, L: float, H: float, R: float, bend_max: float,
             stroke: float) -> np.ndarray:
    result = np.zeros(points.shape[0], dtype=np.bool_)
    for k in range(points.shape[0]):
        x, y = points[k, 0], points[k, 1]
        distance = math.hypot(x, y)
        if distance > 0.0:  # the test of _solve_ik
            r_max = _direction_limits(L, H, R, bend_max, stroke, math.atan2(y, x))[1]
            result[k] = distance > r_max * (1.0 + 1e-12)
    return result


def inverse_kinematics(robot: Robot, p: np.ndarray, *, theta_start: float | None = None,
                       tol: float = 1e-13, max_iter: int = 60) -> np.ndarray:
    """Full IK: the q with tip(q) = p. Raises :class:`WorkspaceError` outside the workspace.

    ``theta_start`` (e.g. the previous cycle's bend) replaces the small-angle start.
    """
    if np.shape(p) != (2,):
        raise ValueError(f"IK target must be a finite [x, y] in metres, got {p!r}")
    x, y = float(p[0]), float(p[1])
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"IK target must be a finite [x, y] in metres, got {p!r}")
    q1, q2, _, status, _, _ = _solve_ik(
        x, y, robot.L, robot.H, robot.R, bend_limit(robot), robot.limits.stroke,
        -1.0 if theta_start is None else theta_start, False, tol, max_iter)
    if status == OUTSIDE:
        r_max = workspace_radius(robot, math.atan2(y, x))
        raise WorkspaceError(
            f"target ({x * 1e3:.2f}, {y * 1e3:.2f}) mm is outside the workspace of robot "
            f"{robot.name!r}: |p| = {math.hypot(x, y) * 1e3:.2f} mm > {r_max * 1e3:.2f} mm "
            f"reachable in that direction (bend limit {math.degrees(bend_limit(robot)):.1f} deg, "
            f"stroke {robot.limits.stroke * 1e3:.2f} mm)")
    return np.array([q1, q2])


@njit(cache=True)
def _solve_ik(x: float, y: float, L: float, H: float, R: float, bend_max: float, stroke: float,
              theta_start: float, clamp: bool, tol: float,
              max_iter: int) -> tuple[float, float, float, int, float, float]:
    """IK of the target (x, y): (q1, q2, theta, status, x, y) with the target solved for.

    Outside the workspace the status is OUTSIDE (q = 0), or, with ``clamp``, CLAMPED: the target
    is pulled onto the workspace boundary along its direction and q is its IK.
    """
    distance = math.hypot(x, y)
    if distance == 0.0:
        return 0.0, 0.0, 0.0, INSIDE, x, y
    phi = math.atan2(y, x)
    theta_max, r_max = _direction_limits(L, H, R, bend_max, stroke, phi)
    status = INSIDE
    if distance > r_max * (1.0 + 1e-12):
        if not clamp:
            return 0.0, 0.0, 0.0, OUTSIDE, x, y
        edge = r_max * (1.0 - 1e-9)
        x, y, distance, status = math.cos(phi) * edge, math.sin(phi) * edge, edge, CLAMPED
    theta = solve_bend(L, H, distance, theta_max, theta_start, tol, max_iter)
    scale = -R * theta / distance  # the tip moves along -q / |q|
    return scale * x, scale * y, theta, status, x, y


def differential_ik(robot: Robot, q: np.ndarray, dp: np.ndarray) -> np.ndarray:
    """dq = J(q)^-1 dp (Eq. 3 inverted)."""
    return np.linalg.solve(jacobian(robot, q), np.asarray(dp, dtype=float))
