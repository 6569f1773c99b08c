"""One control cycle of each controller on plain arrays, compiled: what the compiled closed loop
(``app.compiled_loop``) and the live core's compiled path (``app.live_kernel``) run per cycle.

``sliding_cycle`` is ``SlidingModeController.step``: the outer loop (Eq. 10, holding the last
correction without a tracker sample, the IK warm-started at the last bend) in front of
``laws.sliding_mode_law``, the very kernels the objects call, in their order. ``allocate_into``
is the allocation of ``app.headless`` (Eq. 12's ``antagonistic_tensions``, or tendon i alone).
RMRC's cycle is ``laws.rmrc_law`` itself.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .allocation import antagonistic_tensions
from .laws import sliding_mode_law
from .reference import _joint_reference


@njit(cache=True)
def sliding_cycle(q: np.ndarray, dq: np.ndarray, tip: np.ndarray, p: np.ndarray,
                  v: np.ndarray, a: np.ndarray, dt: float, outer: tuple,
                  outer_state: np.ndarray, law_arguments: tuple, joint: np.ndarray,
                  out: np.ndarray) -> None:
    """Steps 1-6 of ``SlidingModeController.step`` into ``out`` (7, 2) (``laws`` rows).

    outer = (k_p, L, H, R, bend limit, stroke); outer_state = [correction x, y, last bend
    (-1: none yet)], advanced; ``tip`` NaN where the tracker gave no sample; ``joint`` (3, 2)
    receives q_d, dq_d, ddq_d.
    """
    kp, L, H, R, bend_max, stroke = outer
    px, py = p[0], p[1]
    if math.isfinite(tip[0]) and math.isfinite(tip[1]):  # else: hold the last correction
        outer_state[0], outer_state[1] = kp * (px - tip[0]), kp * (py - tip[1])
    (joint[0, 0], joint[0, 1], joint[1, 0], joint[1, 1], joint[2, 0], joint[2, 1], _, _, _,
     _) = _joint_reference(px + outer_state[0], py + outer_state[1], v[0], v[1], a[0], a[1],
                           L, H, R, bend_max, stroke, outer_state[2])  # Eq. (10), q_d = IK(p_r)
    outer_state[2] = math.hypot(joint[0, 0], joint[0, 1]) / R
    gains, model, friction, switching = law_arguments
    sliding_mode_law(q, dq, joint[0], joint[1], joint[2], dt, gains, model, friction, switching,
                     out)


@njit(cache=True)
def allocate_into(f1: float, f2: float, allocation: tuple, command: np.ndarray) -> bool:
    """The tensions of F_d = (f1, f2) into ``command`` (4,); False (nothing written but F_d in
    its first two cells) where F_d is not finite. allocation = (single tendon, pretension,
    tension cap): Eq. (12), or T_i = -F_di on tendon i alone."""
    single, pretension, tension_max = allocation
    if not (math.isfinite(f1) and math.isfinite(f2)):
        command[0], command[1] = f1, f2
        return False
    if single:
        command[0], command[1], command[2], command[3] = -f1, -f2, 0.0, 0.0
    else:
        antagonistic_tensions(f1, f2, pretension, tension_max, command)
    return True
