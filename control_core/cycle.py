"""One control cycle of each controller on plain arrays, compiled: what the compiled closed loop
(``app.loop.compiled_loop``) and the live core's compiled path (``app.live.live_cycle``) run
per cycle.

``sliding_cycle`` is ``SlidingModeController.step``: the outer loop (Eq. 10, holding the last
correction without a tracker sample, the IK warm-started at the last bend) in front of
``laws.sliding_mode_law``, the very kernels the objects call, in their order. ``allocate_into``
is the allocation of ``app.loop.allocators`` (Eq. 12's ``antagonistic_tensions``, or tendon i
alone).
RMRC's cycle is ``laws.rmrc_law`` itself.

``live_sliding`` and ``live_rmrc`` are a live core's cycle (``app.live.core.ControlCore.cycle``)
in one call each: the check that the sensors are finite, the jog (``jog.jog_step``) on top of
the mode's reference - a hold point, the smoothstep approach or a row of the trajectory sampled
ahead - then the controller and the allocation, all into arrays the caller keeps from cycle to
cycle (nothing allocated). Every argument is an object the caller keeps (this cycle's numbers
are written into its arrays), so that it can bind the arguments and the compiled overload once
and pass no new object per cycle.

``live_reference`` (the jog on top of ``base_reference``: the hold point, the ``Approach`` or
a trajectory row) is the live core's one reference path: its objects' cycle calls it too, on
arrays of its own (``app.live.core.ControlCore._reference``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .allocation import antagonistic_tensions
from .jog import jog_step
from .laws import FORCE, rmrc_law, sliding_mode_law
from .inverse_kinematics import CLAMPED
from .reference import _joint_reference, integrate_offset

# the base of a live cycle's reference (``live_reference``)
HOLD_BASE, APPROACH_BASE, TABLE_BASE = 0, 1, 2


@njit(cache=True)
def sliding_cycle(q: np.ndarray, dq: np.ndarray, tip: np.ndarray, p: np.ndarray,
                  v: np.ndarray, a: np.ndarray, dt: float, outer: tuple,
                  outer_state: np.ndarray, law_arguments: tuple, joint: np.ndarray,
                  out: np.ndarray) -> None:
    """Steps 1-6 of ``SlidingModeController.step`` into ``out`` (7, 2) (``laws`` rows).

    outer = (k_p, L, H, R, bend limit, stroke, k_i, bound of z); outer_state = [correction x,
    y, last bend (-1: none yet), z x, y], advanced (``reference.OuterLoop``); ``tip`` NaN where
    the tracker gave no sample; ``joint`` (3, 2) receives q_d, dq_d, ddq_d.
    """
    kp, L, H, R, bend_max, stroke, ki, bound = outer
    px, py = p[0], p[1]
    sample = math.isfinite(tip[0]) and math.isfinite(tip[1])
    if sample:  # else: hold the last correction
        outer_state[0], outer_state[1] = kp * (px - tip[0]), kp * (py - tip[1])
    tx, ty = px + outer_state[0], py + outer_state[1]
    if ki > 0.0:  # AFSMC-RA's integral (control_core.outer_integral)
        tx, ty = tx + outer_state[3], ty + outer_state[4]
    (joint[0, 0], joint[0, 1], joint[1, 0], joint[1, 1], joint[2, 0], joint[2, 1], _, _, status,
     _) = _joint_reference(tx, ty, v[0], v[1], a[0], a[1], L, H, R, bend_max, stroke,
                           outer_state[2])  # Eq. (10), q_d = IK(p_r)
    outer_state[2] = math.hypot(joint[0, 0], joint[0, 1]) / R
    if ki > 0.0 and sample and status != CLAMPED:  # anti-windup: frozen otherwise
        integrate_offset(outer_state, px - tip[0], py - tip[1], ki * dt, bound)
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


# -- the live core's reference: one path, the compiled cycle's and the objects' -----------

class Approach:
    """A straight move of the tip from ``start`` to ``end`` with a smoothstep profile: zero
    velocity at both ends and a peak tip speed of ``speed`` (at least 0.5 s). ``state`` is what
    ``approach_reference`` reads: [start x, y, delta x, y, duration, elapsed]."""

    def __init__(self, start: np.ndarray, end: np.ndarray, speed: float) -> None:
        start = np.asarray(start, float)
        delta = np.asarray(end, float) - start
        duration = max(1.5 * float(np.linalg.norm(delta)) / speed, 0.5)
        self.state = np.array([*start, *delta, duration, 0.0])

    @property
    def duration(self) -> float:
        return float(self.state[4])

    @property
    def elapsed(self) -> float:
        """s since the move began (the live core advances it a cycle at a time)."""
        return float(self.state[5])

    @elapsed.setter
    def elapsed(self, value: float) -> None:
        self.state[5] = value


@njit(cache=True)
def approach_reference(approach: np.ndarray, t: float, reference: np.ndarray) -> None:
    """[p, v, a] of the smoothstep move ``approach`` (``Approach.state``) at ``t`` s into
    ``reference`` (3, 2): p = start + delta (3 tau^2 - 2 tau^3), tau = t / duration in [0, 1]."""
    T = approach[4]
    tau = min(max(t / T, 0.0), 1.0)
    for k in range(2):
        delta = approach[2 + k]
        reference[0, k] = approach[k] + delta * (3 * tau ** 2 - 2 * tau ** 3)
        reference[1, k] = delta * (6 * tau - 6 * tau ** 2) / T
        reference[2, k] = delta * (6 - 12 * tau) / T ** 2


@njit(cache=True)
def base_reference(base: int, hold: np.ndarray, approach: np.ndarray, table: np.ndarray,
                   row: int, reference: np.ndarray) -> None:
    """The mode's reference [p, v, a] before the jog into ``reference`` (3, 2): ``hold`` (2,) at
    rest, the approach at its ``elapsed`` (``approach_reference``) or ``table[row]`` (3, 2),
    the trajectory sampled at this cycle."""
    if base == APPROACH_BASE:
        approach_reference(approach, approach[5], reference)
        return
    for k in range(2):
        if base == HOLD_BASE:
            reference[0, k], reference[1, k], reference[2, k] = hold[k], 0.0, 0.0
        else:
            reference[0, k], reference[1, k], reference[2, k] = (table[row, 0, k],
                                                                 table[row, 1, k],
                                                                 table[row, 2, k])


@njit(cache=True)
def live_reference(base: int, hold: np.ndarray, approach: np.ndarray, table: np.ndarray,
                   row: int, jog: np.ndarray, jog_rate: float, dt: float,
                   jog_velocity: np.ndarray, reference: np.ndarray) -> None:
    """This cycle's reference [p, v, a] into ``reference`` (3, 2): the jog moved by one cycle
    (``jog`` its [offset, target], in place; ``jog.jog_step``) on top of ``base_reference``: the
    offset added to p, its mean velocity over the cycle to v. The jog's own acceleration is
    left out on purpose: it is impulses where the jog starts, stops or turns, which would only
    kick the controller's feed-forward term."""
    jog_step(jog, jog_rate, dt, jog_velocity)
    base_reference(base, hold, approach, table, row, reference)
    for k in range(2):
        reference[0, k] += jog[0, k]
        reference[1, k] += jog_velocity[k]


# what ``live_sliding`` and ``live_rmrc`` return
LIVE_OK, SENSORS_NOT_FINITE, FORCE_NOT_FINITE = 0, 1, 2
# ``sensors`` of a live cycle: q (2), dq (2), the measured tensions (4), the tip (2, NaN: no sample)
SENSORS = 10


@njit(cache=True)
def sensors_finite(sensors: np.ndarray) -> bool:
    """Whether q, dq and the measured tensions of ``sensors`` are finite (the tip may be NaN:
    no sample)."""
    for i in range(8):
        if not math.isfinite(sensors[i]):
            return False
    return True


@njit(cache=True)
def live_sliding(sensors: np.ndarray, where: np.ndarray, hold: np.ndarray,
                 approach: np.ndarray, table: np.ndarray, jog: np.ndarray, jog_rate: float,
                 dt: float, outer: tuple, outer_state: np.ndarray, law_arguments: tuple,
                 allocation: tuple, scratch: np.ndarray, reference: np.ndarray,
                 joint: np.ndarray, out: np.ndarray, command: np.ndarray) -> int:
    """A live cycle with a sliding-mode controller: the sensors' check, ``live_reference``,
    ``sliding_cycle``, ``allocate_into``. ``sensors`` as ``SENSORS``, ``where`` = [base, row];
    ``scratch`` (2,): the jog's velocity. Returns ``LIVE_OK``, ``SENSORS_NOT_FINITE`` (nothing
    stepped, nothing written) or ``FORCE_NOT_FINITE`` (F_d in ``command[:2]``)."""
    if not sensors_finite(sensors):
        return SENSORS_NOT_FINITE
    live_reference(where[0], hold, approach, table, where[1], jog, jog_rate, dt, scratch,
                   reference)
    sliding_cycle(sensors[0:2], sensors[2:4], sensors[8:10], reference[0], reference[1],
                  reference[2], dt, outer, outer_state, law_arguments, joint, out)
    if allocate_into(out[FORCE, 0], out[FORCE, 1], allocation, command):
        return LIVE_OK
    return FORCE_NOT_FINITE


@njit(cache=True)
def live_rmrc(sensors: np.ndarray, where: np.ndarray, hold: np.ndarray, approach: np.ndarray,
              table: np.ndarray, jog: np.ndarray, jog_rate: float, dt: float,
              law_arguments: tuple, rmrc_command: np.ndarray, allocation: tuple,
              scratch: np.ndarray, reference: np.ndarray, out: np.ndarray,
              command: np.ndarray) -> int:
    """A live cycle with RMRC: the sensors' check, ``live_reference``, ``laws.rmrc_law``,
    ``allocate_into``; returns as ``live_sliding``."""
    if not sensors_finite(sensors):
        return SENSORS_NOT_FINITE
    live_reference(where[0], hold, approach, table, where[1], jog, jog_rate, dt, scratch,
                   reference)
    Kp, servo, geometry = law_arguments
    rmrc_law(sensors[0:2], sensors[2:4], sensors[8:10], reference[0], reference[1], dt, Kp,
             servo, geometry, rmrc_command, out)
    if allocate_into(out[FORCE, 0], out[FORCE, 1], allocation, command):
        return LIVE_OK
    return FORCE_NOT_FINITE
