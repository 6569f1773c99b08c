"""AFSMC-RA: the paper's AFSMC with the slope of its switching term bounded by the control rate.

Beyond the paper. Eq. (21) is designed in continuous time; the controller runs at a fixed rate
(60 Hz on the paper's rig) and holds F_d over each cycle. Inside the band where W_hat is not yet
saturated, W_hat acts on s as a gain dW_hat/ds beside K. With the model terms cancelled, the
sliding dynamics are M ds/dt = -(K + dW_hat/ds) s + ..., and one held cycle of length dt moves
s by

    s_{k+1} = (1 - dt (K + dW_hat/ds) / m) s_k      (m: an eigenvalue of M, Eq. 9)

so the loop reverses the sign of s within one cycle - the sampled chattering that Eq. (19) then
feeds on (docs/reproduction.md, item 8) - as soon as dt (K + dW_hat/ds) > m in the lightest
direction. Eq. (19) raises the rules beside s = 0 whenever s visits them and never lowers that
slope, so in a long run it crosses this limit, and the chattering it starts raises it further
until W_hat sits at its value bound ("bursts"). The rule:

    |dW_hat_k/ds_k| <= S = margin * m_min / dt - K_k,      m_min = min over the stroke of
                                                             the smallest eigenvalue of M(q)

enforced as a projection of theta_W onto |theta_j+1 - theta_j| <= S spacing / kappa
(``fuzzy.step_for_slope``): a convex set, so Eq. (19) with it keeps Appendix A's argument for
every theta* inside it; the ideal term W* sgn(s) becomes W* sat(s S / W*), a boundary layer
whose width the control rate sets. ``margin`` 1 is the limit itself (no sign reversal from the
feedback alone); the rule is the same for every robot, computed from its file, the gains and
the rate. Its second part: W_hat starts as the term it replaces, W sgn(s) (projected onto the
same bound), with the random draw on top, instead of the random draw alone (the paper leaves
the start open: "can be set randomly").
"""

from __future__ import annotations

import numpy as np

from .dynamics import mass_matrix
from .gains import ControllerParams
from .robot import Robot

_GRID = 9  # points per tendon over the stroke for the smallest tendon-space mass


def lightest_mass(robot: Robot) -> float:
    """m_min: the smallest eigenvalue of M(q) (kg, in tendon space) over the stroke box."""
    stroke = robot.limits.stroke
    grid = np.linspace(-stroke, stroke, _GRID)
    return float(min(np.linalg.eigvalsh(mass_matrix(robot, np.array([q1, q2]))).min()
                     for q1 in grid for q2 in grid))


def switching_slope_bound(robot: Robot, params: ControllerParams) -> float:
    """S (N s/m): the largest slope of W_hat in s that keeps one held cycle from reversing s."""
    margin = params.rate_aware.slope_margin
    slope = margin * lightest_mass(robot) * params.rate - float(np.max(params.K))
    if not slope > 0.0:
        raise ValueError(
            f"AFSMC-RA needs margin * m_min * rate > K: {margin:g} * {lightest_mass(robot):.4g} kg "
            f"* {params.rate:g} Hz <= {float(np.max(params.K)):g} N s/m; raise the rate or "
            "lower K")
    return slope
