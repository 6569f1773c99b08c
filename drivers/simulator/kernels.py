"""The simulator's per-cycle code, compiled: the integration over part of a cycle and the
encoders behind the drive, defined once for ``Simulator.step`` and for the compiled closed loop
(``app.loop.compiled_loop``), so the two cannot drift apart; the other sensors are
:mod:`drivers.sensing`'s, which the MuJoCo plant shares.

Noise enters as standard normal draws ``z`` taken from the simulator's generator in a fixed
order per frame (the four tension cells, then the tracker's x and y when it samples), so a run
is the same whichever of the two loops drives the plant.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from control_core.physics import integrate

from control_core.effects.play import pulled_side

from ..sensing import quantised, read_tensions, tracker_due


@njit(cache=True)
def integrate_cycle(state: np.ndarray, table: np.ndarray, first: int, last: int, loaded: bool,
                    physics: tuple, q_trace: np.ndarray, tip_trace: np.ndarray) -> int:
    """``physics.integrate`` over the integration steps first..last-1 of a cycle, with or
    without the load; ``physics`` as ``Simulator.physics``. Returns -1 or the failed step
    (counted from ``first``)."""
    (h, R, L, H, elastic, gx, gy, gz, unloaded, loaded_points, damping, string_force, px, py,
     pz, mu, sigma, alpha, friction_on, q_limit, v_limit) = physics
    return integrate(state, table[first:last], h, R, L, H, elastic, gx, gy, gz,
                     loaded_points if loaded else unloaded, damping,
                     string_force if loaded else 0.0, px, py, pz, mu, sigma, alpha, friction_on,
                     q_trace[first:last], tip_trace[first:last], q_limit, v_limit)


@njit(cache=True)
def remember_steps(history: np.ndarray, q_trace: np.ndarray) -> None:
    """Shift this cycle's integration steps ``q_trace`` into ``history`` (oldest first, the
    newest last; its length is the velocity window + 1, which may exceed a cycle's steps)."""
    n, steps = history.shape[0], q_trace.shape[0]
    keep = max(n - steps, 0)
    for i in range(keep):  # forward: each row reads one further on, never one already moved
        history[i] = history[i + steps]
    for i in range(keep, n):
        history[i] = q_trace[steps - (n - i)]


@njit(cache=True)
def load_start_step(t: float, start: float, h: float, substeps: int, has_load: bool) -> int:
    """Index of the first integration step of the cycle starting at t with the load on (0 if
    it already is, ``substeps`` if it is not yet)."""
    if not has_load:
        return substeps
    return min(max(int(np.ceil((start - t) / h - 1e-9)), 0), substeps)


@njit(cache=True)
def read_encoders(q: np.ndarray, applied: np.ndarray, stiffness: float, play: float,
                  pair: int, play_side: np.ndarray, resolution: float,
                  out: np.ndarray) -> None:
    """Encoder readings of the tendon lengths in the rows of ``q`` (k, 2), into ``out`` (k, 2).

    The encoder sits on the motor side of the drive (``ArmTerms``): a series stiffness k (N/m
    per tendon, so 2k per pair; 0 rigid) reads Q_i / 2k more, a play b reads b/2 toward the side
    that last pulled (``play_side`` keeps that side, updated here; ``pair`` is 0-based), then
    the reading is quantised to ``resolution`` (0: exact). ``applied`` are the tensions acting
    now.
    """
    g0, g1 = applied[2] - applied[0], applied[3] - applied[1]  # Q_i = T_{i+2} - T_i
    if play > 0.0:  # the play is taken up on the pulling side
        play_side[pair] = pulled_side(play_side[pair], g0 if pair == 0 else g1)
    for row in range(q.shape[0]):
        for i in range(2):
            value = q[row, i]
            if stiffness > 0.0:
                value += (g0 if i == 0 else g1) / (2.0 * stiffness)
            if play > 0.0 and i == pair:
                value += 0.5 * play * play_side[pair]
            out[row, i] = quantised(value, resolution)


# the next frame as ``plant_cycle`` fills it: one (14,) array, sliced
FRAME_Q, FRAME_DQ, FRAME_TENSIONS = slice(0, 2), slice(2, 4), slice(4, 8)
FRAME_TIP, FRAME_FRICTION, FRAME_TRUE_TIP = slice(8, 10), slice(10, 12), slice(12, 14)
FRAME_SIZE = 14


@njit(cache=True)
def plant_cycle(command: np.ndarray, dt: float, clock: np.ndarray, counters: np.ndarray,
                physics: tuple, substeps: int, load_start: float, has_load: bool, sensors: tuple,
                state: np.ndarray, applied: np.ndarray, play_side: np.ndarray,
                q_trace: np.ndarray, q_history: np.ndarray, tip_trace: np.ndarray,
                table: np.ndarray, rows: np.ndarray, readings: np.ndarray, z: np.ndarray,
                frame: np.ndarray) -> tuple[int, bool]:
    """One ``Simulator.step`` without actuation delay, tracker latency or encoder play, for
    the compiled loop and the simulator's own step alike: the command (pushes made slack) held
    over the cycle, the load switched on where it starts, then the sensors.

    clock = [t, next tracker sample] and counters = [slack count, draws taken] are advanced;
    sensors = (the drive's stiffness, its play, the play's pair (0-based), encoder resolution,
    velocity window in steps, tension noise, tracker noise, tracker rate); ``z`` holds this frame's
    standard normal draws in the simulator's order (the four cells if the tensions are noisy,
    then the tracker's x and y if it samples with noise). ``frame`` (14,) is filled with the
    next frame (``FRAME_*`` slices): q, dq, the four tensions, the tip (NaN without a sample),
    the true friction and the true tip. ``rows``, ``readings`` (2, 2) are scratch.
    Returns (the integration step that failed, counted from the cycle's start, or -1; whether
    the tracker sampled).
    """
    (stiffness, play, pair, resolution, window_steps, tension_noise, tracker_noise,
     tracker_rate) = sensors
    h = physics[0]
    for i in range(4):
        if command[i] < 0.0:  # a tendon cannot push: a push is slack
            counters[0] += 1
        table[:, i] = max(command[i], 0.0)
    t = clock[0]
    start_step = load_start_step(t, load_start, h, substeps, has_load)
    if start_step > 0:
        failed = integrate_cycle(state, table, 0, start_step, False, physics, q_trace, tip_trace)
        if failed >= 0:
            return failed, False
    if substeps > start_step:
        failed = integrate_cycle(state, table, start_step, substeps, True, physics, q_trace,
                                 tip_trace)
        if failed >= 0:
            return start_step + failed, False
    applied[:] = table[substeps - 1]
    clock[0] = t + dt
    if window_steps:  # the reading window_steps integration steps ago
        remember_steps(q_history, q_trace)
        rows[0], rows[1] = state[:2], q_history[0]
        read_encoders(rows, applied, stiffness, play, pair, play_side, resolution,
                      readings)
        for i in range(2):
            frame[i] = readings[0, i]
            frame[2 + i] = (readings[0, i] - readings[1, i]) / (window_steps * h)
    else:
        rows[0] = state[:2]
        read_encoders(rows[:1], applied, stiffness, play, pair, play_side, resolution,
                      readings[:1])
        for i in range(2):
            frame[i], frame[2 + i] = readings[0, i], state[2 + i]
    used = 4 if tension_noise > 0.0 else 0
    read_tensions(applied, tension_noise, z, frame[4:8])
    due, clock[1] = tracker_due(clock[0], clock[1], tracker_rate)
    for i in range(2):
        frame[8 + i] = tip_trace[substeps - 1, i] if due else np.nan
        frame[10 + i], frame[12 + i] = state[4 + i], tip_trace[substeps - 1, i]
    if due and tracker_noise > 0.0:
        frame[8] += tracker_noise * z[used]
        frame[9] += tracker_noise * z[used + 1]
        used += 2
    counters[1] += used
    return -1, due
