"""The headless closed loop of ``app.loop.headless``, compiled, for simulator runs.

A simulated experiment spends most of its time in Python's per-cycle overhead: the arithmetic of
one cycle (the sliding-mode law, 17 RK4 steps of the plant) takes about 30 us, the objects
around it three times as much. This loop runs the cycles of a whole run in one compiled call.
It calls the same compiled functions as the objects do (``_joint_reference`` of the outer loop,
``sliding_mode_law``, ``antagonistic_tensions``, the simulator's ``kernels``) in the step order
of ``app.loop.headless`` and takes the simulator's noise from its own generator in the same order,
so its log equals the step-by-step loop's (``tests/test_compiled_loop.py``); afterwards the
controller and the simulator are in the state the step-by-step loop leaves them in.

It covers the sliding-mode controllers (SMC, AFSMC and the ablations) with the antagonistic or
the single-tendon allocation on the ``Simulator`` without actuation delay or tracker latency;
``supported`` says why anything else runs step by step.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from numba import njit

from app.loop.allocators import Antagonistic, single_tendon
from control_core.allocation import antagonistic_tensions
from control_core.controllers import SlidingModeController
from control_core.inverse_kinematics import bend_limit
from control_core.laws import DYNAMIC, F_HAT, FORCE, SURFACE, SWITCHING, sliding_mode_law
from control_core.reference import OuterLoop, _joint_reference
from drivers.simulator import Simulator
from drivers.simulator.kernels import (integrate_cycle, load_start_step, read_encoders,
                                       read_tensions, remember_steps, tracker_due)

# status of ``_run``
FINISHED, DIVERGED, FORCE_NOT_FINITE = 0, 1, 2


def supported(controller: object, driver: object, allocator: object) -> str | None:
    """None if the compiled loop can run this combination, else the reason it cannot."""
    # exact types, and no method replaced on the instance: the loop models these, nothing else
    if type(controller) is not SlidingModeController:
        return f"controller {type(controller).__name__} is not a SlidingModeController"
    if type(controller.outer_loop) is not OuterLoop or _patched(controller, "step",
                                                                 "control_law"):
        return "the controller's step or outer loop is replaced"
    if type(driver) is not Simulator:
        return f"driver {type(driver).__name__} is not the Simulator"
    if _patched(driver, "step", "reset"):
        return "the driver's step is replaced"
    if driver.effects.actuation_delay > 0.0 or driver.effects.tracker_latency > 0.0:
        return "the plant has an actuation delay or a tracker latency"
    if driver.effects.encoder_play > 0.0:  # its play operator runs in Simulator.step only
        return "the plant has an encoder play"
    if not (type(allocator) is Antagonistic or allocator is single_tendon):
        return "the allocator is neither Antagonistic nor single_tendon"
    return None


def _patched(instance: object, *methods: str) -> bool:
    return any(name in vars(instance) for name in methods)


def run_compiled(controller: SlidingModeController, driver: Simulator, allocator: object,
                 positions: np.ndarray, velocities: np.ndarray, accelerations: np.ndarray,
                 first_frame: object, log: dict[str, np.ndarray]) -> None:
    """Run ``len(positions)`` cycles from ``first_frame`` (the frame ``driver.reset`` gave),
    filling the arrays of ``log`` (the ``RunLog`` fields, preallocated)."""
    robot, sensors, effects = controller.robot, driver.spec.sensors, driver.effects
    steps = len(positions)
    draws_per_cycle = (4 if sensors.tension_noise > 0.0 else 0) + (
        2 if sensors.tracker_noise > 0.0 else 0)
    generator_state = driver.rng.bit_generator.state
    draws = driver.rng.standard_normal(steps * draws_per_cycle)
    outer = controller.outer_loop
    outer_state = np.array([*outer.correction.tolist(),
                            -1.0 if outer._theta is None else outer._theta])
    clock = np.array([driver.t, driver.next_tracker_sample])
    counters = np.array([driver.slack_count, 0])
    last_tip = driver.tip_history[-1][1].copy()
    single = not isinstance(allocator, Antagonistic)
    allocation = (single, 0.0 if single else allocator.pretension,
                  0.0 if single else allocator.tension_max)
    tip0 = np.full(2, np.nan) if first_frame.tip is None else np.asarray(first_frame.tip, float)
    status, failed_at, command = _run(
        positions, velocities, accelerations, driver.dt,
        (outer.kp, robot.L, robot.H, robot.R, bend_limit(robot), robot.limits.stroke),
        outer_state, controller.law_arguments, allocation, driver.state, driver.applied,
        driver.backlash_sign, last_tip, clock, counters,
        driver.physics, driver.substeps, driver.spec.load.start, driver.spec.load.mass > 0.0,
        (effects.tendon_compliance, effects.backlash, effects.backlash_pair - 1,
         sensors.encoder_resolution, driver.window_steps, sensors.tension_noise,
         sensors.tracker_noise, sensors.tracker_rate),
        driver.q_trace, driver.q_history, driver.tip_trace, driver._table, draws,
        np.asarray(first_frame.q, float), np.asarray(first_frame.dq, float),
        np.asarray(first_frame.tensions, float), tip0, *(log[name] for name in _LOG_FIELDS))
    # leave the objects as the step-by-step loop leaves them
    driver.rng.bit_generator.state = generator_state
    driver.rng.standard_normal(int(counters[1]))
    driver.t, driver.next_tracker_sample = float(clock[0]), float(clock[1])
    driver.slack_count = int(counters[0])
    driver.tip_history = deque([(driver.t, last_tip.copy())])
    outer.correction = outer_state[:2].copy()
    outer._theta = None if outer_state[2] < 0.0 else float(outer_state[2])
    if status == DIVERGED:
        driver.raise_diverged(failed_at, command)
    if status == FORCE_NOT_FINITE:
        raise ValueError(f"generalized force is not finite: {command[:2].tolist()}")


_LOG_FIELDS = ("t", "q", "dq", "tensions", "tip", "tip_desired", "command", "f_hat",
               "switching", "s", "dynamic", "force", "true_tip", "true_friction")


@njit(cache=True)
def _run(positions, velocities, accelerations, dt, outer, outer_state, law_arguments,
         allocation, state, applied, backlash_sign, last_tip, clock, counters,
         physics, substeps, load_start, has_load, sensors, q_trace, q_history, tip_trace, table,
         draws,
         q, dq, tensions, tip, log_t, log_q, log_dq, log_tensions, log_tip, log_tip_desired,
         log_command, log_f_hat, log_switching, log_s, log_dynamic, log_force, log_true_tip,
         log_true_friction):
    """The cycles of ``app.loop.headless.run_closed_loop``; returns (status, time, command)."""
    kp, L, H, R, bend_max, stroke = outer
    gains, model, friction, switching = law_arguments
    single, pretension, tension_max = allocation
    (compliance, backlash, pair, resolution, window_steps, tension_noise, tracker_noise,
     tracker_rate) = sensors
    h = physics[0]
    out = np.empty((7, 2))
    q_d, dq_d, ddq_d = np.empty(2), np.empty(2), np.empty(2)
    command = np.empty(4)
    readings = np.empty((2, 2))
    rows = np.empty((2, 2))
    draw = 0
    for k in range(positions.shape[0]):
        # 1. the frame of this cycle
        log_t[k] = clock[0]
        log_q[k], log_dq[k], log_tensions[k], log_tip[k] = q, dq, tensions, tip
        # 2-3. the controller: outer loop (Eq. 10), then the law (Eq. 21)
        px, py = positions[k, 0], positions[k, 1]
        if math.isfinite(tip[0]) and math.isfinite(tip[1]):
            outer_state[0], outer_state[1] = kp * (px - tip[0]), kp * (py - tip[1])
        (q_d[0], q_d[1], dq_d[0], dq_d[1], ddq_d[0], ddq_d[1], _, _, _, _) = _joint_reference(
            px + outer_state[0], py + outer_state[1], velocities[k, 0], velocities[k, 1],
            accelerations[k, 0], accelerations[k, 1], L, H, R, bend_max, stroke, outer_state[2])
        outer_state[2] = math.hypot(q_d[0], q_d[1]) / R
        sliding_mode_law(q, dq, q_d, dq_d, ddq_d, dt, gains, model, friction, switching, out)
        # 4. the allocation (Eq. 12, or tendon i alone)
        f1, f2 = out[FORCE, 0], out[FORCE, 1]
        if not (math.isfinite(f1) and math.isfinite(f2)):
            command[0], command[1] = f1, f2
            counters[1] = draw
            return FORCE_NOT_FINITE, clock[0], command
        if single:
            command[0], command[1], command[2], command[3] = -f1, -f2, 0.0, 0.0
        else:
            antagonistic_tensions(f1, f2, pretension, tension_max, command)
        log_tip_desired[k] = positions[k]
        log_command[k] = command
        log_f_hat[k], log_switching[k] = out[F_HAT], out[SWITCHING]
        log_s[k], log_dynamic[k], log_force[k] = out[SURFACE], out[DYNAMIC], out[FORCE]
        log_true_tip[k], log_true_friction[k] = last_tip, state[4:6]
        # 5. the plant: one cycle of Simulator.step
        for i in range(4):
            if command[i] < 0.0:  # a tendon cannot push: a push is slack
                counters[0] += 1
            table[:, i] = max(command[i], 0.0)
        t = clock[0]
        start_step = load_start_step(t, load_start, h, substeps, has_load)
        for first, last in ((0, start_step), (start_step, substeps)):
            if last > first:
                failed = integrate_cycle(state, table, first, last, first >= start_step,
                                         physics, q_trace, tip_trace)
                if failed >= 0:
                    counters[1] = draw
                    return DIVERGED, t + (first + failed + 1) * h, table[first + failed].copy()
        applied[:] = table[substeps - 1]
        clock[0] = t + dt
        last_tip[:] = tip_trace[substeps - 1]
        if window_steps:  # the reading window_steps integration steps ago
            remember_steps(q_history, q_trace)
            rows[0], rows[1] = state[:2], q_history[0]
            read_encoders(rows, applied, compliance, backlash, pair, backlash_sign, resolution,
                          readings)
            earlier = readings[1].copy()
        else:
            rows[0] = state[:2]
            read_encoders(rows[:1], applied, compliance, backlash, pair, backlash_sign,
                          resolution, readings[:1])
            earlier = readings[0].copy()
        q = readings[0].copy()
        dq = (q - earlier) / (window_steps * h) if window_steps else state[2:4].copy()
        tensions = np.empty(4)
        read_tensions(applied, tension_noise, draws[draw:draw + 4], tensions)
        if tension_noise > 0.0:
            draw += 4
        due, clock[1] = tracker_due(clock[0], clock[1], tracker_rate)
        tip = np.full(2, np.nan)
        if due:
            tip[:] = last_tip
            if tracker_noise > 0.0:
                tip[0] += tracker_noise * draws[draw]
                tip[1] += tracker_noise * draws[draw + 1]
                draw += 2
    counters[1] = draw
    return FINISHED, clock[0], command
