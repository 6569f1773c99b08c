"""Outer task-space loop (Eq. 10) and the task -> actuator reference conversion (Fig. 4a).

p_r = p_d + k_p (p_d - p) corrects the kinematic model with the tracker. Only the *position*
goes through the feedback: q_d = IK(p_r), while the derivatives come from the smooth
feedforward reference alone,

    dq_d  = J(q_d)^-1 v_d,
    ddq_d = J(q_d)^-1 (a_d - Jdot(q_d, dq_d) dq_d),

so tracker noise is never differentiated (it would be amplified by 1/dt and 1/dt^2), and the
three are exactly consistent when k_p = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from numba import njit

from .inverse_kinematics import CLAMPED, _solve_ik, bend_limit
from .kinematics import jacobian_rate_terms, jacobian_terms, point_profiles
from .robot import Robot


class TaskReference(Protocol):
    """A desired tip state: p (m), v (m/s), a (m/s^2), each shape (2,)."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray


@dataclass(frozen=True)
class JointReference:
    """q_d, dq_d, ddq_d in actuator space, and the corrected task target p_r they came from."""

    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    p_r: np.ndarray
    clamped: bool = False  # p_r lay outside the workspace and was pulled onto its boundary


def joint_reference(robot: Robot, p_r: np.ndarray, v_d: np.ndarray, a_d: np.ndarray, *,
                    theta_start: float | None = None) -> JointReference:
    """IK of the position, Jacobian mapping of velocity and acceleration (arrays of shape (2,)).

    A p_r outside the workspace is pulled onto its boundary along its direction (``clamped``).
    """
    (x, y), (v1, v2), (a1, a2) = (np.asarray(value, dtype=float).tolist()
                                  for value in (p_r, v_d, a_d))
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"reference target must be a finite [x, y] in metres, got {p_r!r}")
    q1, q2, dq1, dq2, ddq1, ddq2, x, y, status, _ = _joint_reference(
        x, y, v1, v2, a1, a2, robot.L, robot.H, robot.R, bend_limit(robot),
        robot.limits.stroke, -1.0 if theta_start is None else theta_start)
    return JointReference(q=np.array([q1, q2]), dq=np.array([dq1, dq2]),
                          ddq=np.array([ddq1, ddq2]), p_r=np.array([x, y]),
                          clamped=status == CLAMPED)


@njit(cache=True)
def _joint_reference(x: float, y: float, v1: float, v2: float, a1: float, a2: float, L: float,
                     H: float, R: float, bend_max: float, stroke: float, theta_start: float
                     ) -> tuple[float, float, float, float, float, float, float, float, int,
                                float]:
    """(q_d, dq_d, ddq_d, p_r as clamped, IK status, bend of q_d), one compiled call per cycle."""
    q1, q2, theta, status, x, y = _solve_ik(x, y, L, H, R, bend_max, stroke, theta_start, True,
                                            1e-13, 60)
    dq1, dq2, ddq1, ddq2 = _rates(q1, q2, v1, v2, a1, a2, R, L, H)
    return q1, q2, dq1, dq2, ddq1, ddq2, x, y, status, theta


@njit(cache=True)
def _rates(q1: float, q2: float, v1: float, v2: float, a1: float, a2: float, R: float, L: float,
           H: float) -> tuple[float, float, float, float]:
    """dq_d = J^-1 v_d and ddq_d = J^-1 (a_d - Jdot dq_d) at q_d, by Cramer's rule."""
    profiles = point_profiles(1.0, L, H, L, H, (q1 * q1 + q2 * q2) / (R * R))  # the tip
    j11, j12, j21, j22, _, _ = jacobian_terms(profiles, R, q1, q2)
    det = j11 * j22 - j12 * j21
    dq1, dq2 = (j22 * v1 - j12 * v2) / det, (j11 * v2 - j21 * v1) / det
    d11, d12, d21, d22, _, _ = jacobian_rate_terms(profiles, R, q1, q2, dq1, dq2)
    b1, b2 = a1 - d11 * dq1 - d12 * dq2, a2 - d21 * dq1 - d22 * dq2
    return dq1, dq2, (j22 * b1 - j12 * b2) / det, (j11 * b2 - j21 * b1) / det


@njit(cache=True)
def integrate_offset(state: np.ndarray, ex: float, ey: float, ki_dt: float,
                     bound: float) -> None:
    """z += k_i dt (p_d - p), projected onto |z| <= bound (``outer_integral``); z is
    ``state[3:5]`` of an outer loop's state."""
    zx, zy = state[3] + ki_dt * ex, state[4] + ki_dt * ey
    norm = math.hypot(zx, zy)
    if norm > bound:
        zx, zy = zx * (bound / norm), zy * (bound / norm)
    state[3], state[4] = zx, zy


class OuterLoop:
    """Eq. (10) with a hold of the last correction while the tracker gives no sample; with
    ``ki`` > 0, AFSMC-RA's integral z beside it (``control_core.outer_integral``), frozen while
    no sample arrives or the IK clamps p_r, and bounded by ``bound``."""

    def __init__(self, robot: Robot, kp: float, ki: float = 0.0, bound: float = 0.0) -> None:
        if not 0.0 <= kp < 1.0:
            raise ValueError(f"outer-loop gain k_p must be in [0, 1), got {kp}")
        if not (math.isfinite(ki) and ki >= 0.0 and math.isfinite(bound) and bound >= 0.0):
            raise ValueError(f"outer-loop integral gain and bound must be finite and >= 0, got "
                             f"{ki}, {bound}")
        self.robot, self.kp, self.ki, self.bound = robot, kp, float(ki), float(bound)
        # [correction x, y, last bend angle (-1: none yet; the IK's warm start), integral z x,
        # y]: one array, so that a compiled cycle (``cycle.sliding_cycle``) advances the same
        # state in place
        self.state = np.array([0.0, 0.0, -1.0, 0.0, 0.0])

    @property
    def correction(self) -> np.ndarray:
        """k_p (p_d - p) of the last tracker sample (m)."""
        return self.state[:2].copy()

    @correction.setter
    def correction(self, value: np.ndarray) -> None:
        self.state[:2] = value

    @property
    def integral(self) -> np.ndarray:
        """z (m), the integral's estimate of minus the model's steady tip error; 0 when off."""
        return self.state[3:5].copy()

    @property
    def _theta(self) -> float | None:
        return None if self.state[2] < 0.0 else float(self.state[2])

    @_theta.setter
    def _theta(self, value: float | None) -> None:
        self.state[2] = -1.0 if value is None else value

    def reset(self) -> None:
        self.state[:] = (0.0, 0.0, -1.0, 0.0, 0.0)

    def __call__(self, reference: TaskReference, tip: np.ndarray | None,
                 dt: float = 0.0) -> JointReference:
        """q_d, dq_d, ddq_d of this cycle; ``dt`` (s) advances the integral (0: it stays)."""
        px, py = reference.p.tolist()
        state = self.state
        sample = False
        if tip is not None:
            tx, ty = tip.tolist()
            if math.isfinite(tx) and math.isfinite(ty):  # else: hold the last correction
                state[0], state[1] = self.kp * (px - tx), self.kp * (py - ty)
                sample = True
        cx, cy = state[:2].tolist()
        target = (px + cx, py + cy)
        if self.ki > 0.0:
            zx, zy = state[3:5].tolist()
            target = (px + cx + zx, py + cy + zy)
        ref = joint_reference(self.robot, target, reference.v, reference.a,
                              theta_start=self._theta)
        q1, q2 = ref.q.tolist()
        state[2] = math.hypot(q1, q2) / self.robot.R
        if self.ki > 0.0 and sample and not ref.clamped:  # anti-windup: frozen otherwise
            integrate_offset(state, px - tx, py - ty, self.ki * dt, self.bound)
        return ref
