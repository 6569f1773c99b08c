"""AFSMC-RA: the paper's AFSMC with the slope of its switching term bounded by the control rate.

Beyond the paper. Eq. (21) is designed in continuous time; the controller runs at a fixed rate
(60 Hz on the paper's rig) and holds F_d over each cycle. Inside the band where W_hat is not yet
saturated, W_hat acts on s as a gain dW_hat/ds beside K: G = K + dW_hat/ds. Eq. (19) raises the
rules beside s = 0 whenever s visits them and never lowers that slope, so in a long run G
grows until the sampled loop reverses the sign of s every cycle - chattering, which Eq. (19)
feeds on, until W_hat sits at its value bound ("bursts", docs/reproduction.md, item 8).

The rule bounds G by the sampled loop itself. Linearised about a point of the path, one
direction of the tendon space (mass m, Eq. 9; stiffness k = dN/dq) under F_d held from the
cycle's start (the model terms cancel M, N at the sampled state; the M (ddq_d - gamma de) part of
M ddq_r is held too) follows, over one cycle of length dt, with c the held acceleration,

    e'' = -(k / m) (e - e_k) + c,     c = -gamma de_k - (G / m) (gamma e_k + de_k)

whose exact solution gives a linear map (e_k, de_k) -> (e_k+1, de_k+1) (``held_cycle_map``).
Its eigenvalues leave the right half-plane - s changes sign from one cycle to the next - at a
gain G*, and the map turns unstable at a larger one. For k = 0 the map has trace
2 - x - y - x y / 2 and determinant 1 - x - y + x y / 2 with x = G dt / m, y = gamma dt, so
G* = (m / dt) (1 - y) / (1 - y / 2): the gamma e part of s already takes a share of the cycle.
The rule, the same for every robot, from its file, the gains and the rate:

    |dW_hat_k / ds_k| <= S = margin * G* - K_k

with G* for the lightest and stiffest direction over the stroke (m_min the smallest eigenvalue
of M(q), k_max the largest of the symmetric part of dN/dq), and margin <= 1 (1: the limit
itself). It is enforced as a projection of theta_W onto |theta_j+1 - theta_j| <= S spacing /
kappa (``fuzzy.step_for_slope``): a convex set, so the projected Eq. (19) keeps Appendix A's
argument for every theta* inside it, i.e. for the ideal term read as W* sat(s S / W*), a
boundary layer whose width the control rate sets (under a large load W* and so delta_W grow,
and Assumption 1 asks more of K). Not counted: the slope of Fuzzy_f's estimate in dq, which
feeds back de too. The rule's second part: W_hat starts as the term it replaces, W sgn(s)
(projected onto the same bound), with the random draw on top, instead of the random draw alone
(the paper leaves the start open: "can be set randomly").
"""

from __future__ import annotations

import math

import numpy as np

from .dynamics import mass_matrix, model_terms
from .gains import ControllerParams
from .robot import Robot

_GRID = 9  # points per tendon over the stroke for the lightest mass and the stiffest N


def _stroke_grid(robot: Robot) -> list[np.ndarray]:
    stroke = robot.limits.stroke
    axis = np.linspace(-stroke, stroke, _GRID)
    return [np.array([q1, q2]) for q1 in axis for q2 in axis]


def lightest_mass(robot: Robot) -> float:
    """m_min: the smallest eigenvalue of M(q) (kg, in tendon space) over the stroke box."""
    return float(min(np.linalg.eigvalsh(mass_matrix(robot, q)).min()
                     for q in _stroke_grid(robot)))


def heaviest_mass(robot: Robot) -> float:
    """m_max: the largest eigenvalue of M(q) (kg, in tendon space) over the stroke box."""
    return float(max(np.linalg.eigvalsh(mass_matrix(robot, q)).max()
                     for q in _stroke_grid(robot)))


def stiffest_static(robot: Robot, step: float = 1e-6) -> float:
    """k_max: the largest eigenvalue of the symmetric part of dN/dq (N/m; the backbone's
    stiffness and gravity's) over the stroke box, by central differences."""
    def static(q: np.ndarray) -> np.ndarray:
        return model_terms(robot, q, np.zeros(2))[2]

    largest = 0.0
    for q in _stroke_grid(robot):
        jacobian = np.column_stack([(static(q + step * e) - static(q - step * e)) / (2 * step)
                                    for e in np.eye(2)])
        largest = max(largest, float(np.linalg.eigvalsh(0.5 * (jacobian + jacobian.T)).max()))
    return largest


def held_cycle_map(gain: float, mass: float, stiffness: float, gamma: float,
                   dt: float) -> np.ndarray:
    """The 2x2 map (e, de) -> (e, de) one cycle later of the linearised sampled loop above."""
    w = math.sqrt(max(stiffness, 0.0) / mass)
    if w * dt < 1e-6:  # the k -> 0 limit, without dividing by w
        sine, one_minus_cosine, cosine = dt, dt * dt / 2.0, 1.0
    else:
        sine, one_minus_cosine = math.sin(w * dt) / w, (1.0 - math.cos(w * dt)) / (w * w)
        cosine = math.cos(w * dt)
    a = gain / mass
    held = np.array([-a * gamma, -gamma - a])  # c = held . (e_k, de_k)
    return np.array([[1.0, sine], [0.0, cosine]]) + np.outer([one_minus_cosine, sine], held)


def reversal_gain(mass: float, stiffness: float, gamma: float, dt: float) -> float:
    """G*: the smallest gain at which an eigenvalue of ``held_cycle_map`` has a negative real
    part (s reverses within a cycle), by bisection; 0 if it has one already without feedback."""
    def reverses(gain: float) -> bool:
        return bool(np.any(np.linalg.eigvals(held_cycle_map(gain, mass, stiffness, gamma,
                                                            dt)).real < 0.0))

    if reverses(0.0):
        return 0.0
    high = mass / dt
    while not reverses(high):
        high *= 2.0
    low = 0.0
    for _ in range(60):
        middle = 0.5 * (low + high)
        low, high = (low, middle) if reverses(middle) else (middle, high)
    return low


def switching_slope_bound(robot: Robot, params: ControllerParams) -> float:
    """S (N s/m): the largest slope of W_hat in s that keeps one held cycle from reversing s."""
    margin = params.rate_aware.slope_margin
    dt = 1.0 / params.rate
    limit = reversal_gain(lightest_mass(robot), stiffest_static(robot),
                          float(np.max(params.gamma)), dt)
    slope = margin * limit - float(np.max(params.K))
    if not slope > 0.0:
        raise ValueError(
            f"AFSMC-RA needs margin * G* > K: {margin:g} * {limit:.4g} N s/m <= "
            f"{float(np.max(params.K)):g} N s/m at {params.rate:g} Hz (gamma "
            f"{float(np.max(params.gamma)):g} 1/s); raise the rate or lower K or gamma")
    return slope
