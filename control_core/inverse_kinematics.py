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

from .kinematics import jacobian, radial_reach, radial_reach_of, solve_bend
from .robot import Robot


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


def stroke_bend_limit(robot: Robot, phi: float) -> float:
    """Largest theta allowed by the tendon stroke in bending direction phi: R theta max(|cos|,|sin|)."""
    share = max(abs(math.cos(phi)), abs(math.sin(phi)))
    return robot.limits.stroke / (robot.R * share)


def workspace_radius(robot: Robot, phi: float) -> float:
    """Largest reachable |p| in the direction phi of the tip."""
    theta = min(bend_limit(robot), stroke_bend_limit(robot, phi))
    return radial_reach(robot, theta)[0]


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
    distance = math.hypot(x, y)
    if distance == 0.0:
        return np.zeros(2)
    phi = math.atan2(y, x)
    L, H = robot.L, robot.H
    theta_max = min(bend_limit(robot), stroke_bend_limit(robot, phi))
    r_max = radial_reach_of(L, H, theta_max)[0]
    if distance > r_max * (1.0 + 1e-12):
        raise WorkspaceError(
            f"target ({x * 1e3:.2f}, {y * 1e3:.2f}) mm is outside the workspace of robot "
            f"{robot.name!r}: |p| = {distance * 1e3:.2f} mm > {r_max * 1e3:.2f} mm reachable in "
            f"that direction (bend limit {math.degrees(bend_limit(robot)):.1f} deg, stroke "
            f"{robot.limits.stroke * 1e3:.2f} mm)")
    theta = solve_bend(L, H, distance, theta_max, -1.0 if theta_start is None else theta_start,
                       tol, max_iter)
    scale = -robot.R * theta / distance
    return np.array([scale * x, scale * y])


def differential_ik(robot: Robot, q: np.ndarray, dp: np.ndarray) -> np.ndarray:
    """dq = J(q)^-1 dp (Eq. 3 inverted)."""
    return np.linalg.solve(jacobian(robot, q), np.asarray(dp, dtype=float))
