"""The headless closed loop of ``app.loop.headless``, compiled, for simulator runs.

A simulated experiment spends most of its time in Python's per-cycle overhead: the arithmetic of
one cycle (the sliding-mode law, 17 RK4 steps of the plant) takes about 30 us, the objects
around it three times as much. This loop runs the cycles of a whole run in one compiled call.
It calls the same compiled functions as the objects do (``_joint_reference`` of the outer loop,
``sliding_mode_law`` or ``rmrc_law``, ``antagonistic_tensions``, the simulator's ``kernels``)
in the step order of ``app.loop.headless`` and takes the simulator's noise from its own generator in
the same order, so its log equals the step-by-step loop's (``tests/test_compiled_loop.py``);
afterwards the controller and the simulator are in the state the step-by-step loop leaves them
in.

It covers the sliding-mode controllers (SMC, AFSMC and the ablations: ``cycle.sliding_cycle``)
and the RMRC baseline (``laws.rmrc_law``) with the antagonistic or the single-tendon allocation
on the ``Simulator`` without actuation delay, tracker latency or encoder play (one
``kernels.plant_cycle`` per cycle, the simulator's own step); ``supported`` says why anything
else runs step by step.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numba import njit

from app.loop.allocators import Antagonistic, single_tendon
from control_core.controllers import RMRC, SlidingModeController
from control_core.cycle import allocate_into, sliding_cycle
from control_core.inverse_kinematics import bend_limit
from control_core.laws import DYNAMIC, F_HAT, FORCE, SURFACE, SWITCHING, rmrc_law
from control_core.reference import OuterLoop
from drivers.simulator import Simulator
from drivers.simulator.kernels import FRAME_SIZE, plant_cycle

# status of ``_run_sliding`` and ``_run_rmrc``
FINISHED, DIVERGED, FORCE_NOT_FINITE = 0, 1, 2


def supported(controller: object, driver: object, allocator: object) -> str | None:
    """None if the compiled loop can run this combination, else the reason it cannot."""
    reason = controller_supported(controller)
    return reason if reason is not None else plant_supported(driver, allocator)


def controller_supported(controller: object) -> str | None:
    """None for a controller a compiled cycle models (exact types, no method replaced on the
    instance), else the reason."""
    if type(controller) is RMRC:
        return "the controller's step is replaced" if _patched(controller, "step") else None
    if type(controller) is not SlidingModeController:
        return (f"controller {type(controller).__name__} is neither a SlidingModeController "
                "nor RMRC")
    if type(controller.outer_loop) is not OuterLoop or _patched(controller, "step",
                                                                 "control_law"):
        return "the controller's step or outer loop is replaced"
    return None


def plant_supported(driver: object, allocator: object) -> str | None:
    """None for a simulator and an allocation ``kernels.plant_cycle`` and ``allocate_into``
    model, else the reason."""
    if type(driver) is not Simulator:
        return f"driver {type(driver).__name__} is not the Simulator"
    if _patched(driver, "step", "reset"):
        return "the driver's step is replaced"
    reason = driver.compiled_step_refusal()
    if reason is not None:
        return reason
    if not (type(allocator) is Antagonistic or allocator is single_tendon):
        return "the allocator is neither Antagonistic nor single_tendon"
    return None


def _patched(instance: object, *methods: str) -> bool:
    return not vars(instance).keys().isdisjoint(methods)  # (the live core asks every cycle)


def allocation_arguments(allocator: object) -> tuple[bool, float, float]:
    """``allocate_into``'s allocation for an ``Antagonistic`` or ``single_tendon``."""
    if isinstance(allocator, Antagonistic):
        return False, allocator.pretension, allocator.tension_max
    return True, 0.0, 0.0


def outer_arguments(controller: SlidingModeController) -> tuple:
    """``sliding_cycle``'s outer-loop constants (its state is ``outer_loop.state``)."""
    robot, outer = controller.robot, controller.outer_loop
    return (outer.kp, robot.L, robot.H, robot.R, bend_limit(robot), robot.limits.stroke,
            outer.ki, outer.bound)


def run_compiled(controller: SlidingModeController | RMRC, driver: Simulator,
                 allocator: object, positions: np.ndarray, velocities: np.ndarray,
                 accelerations: np.ndarray, first_frame: object,
                 log: dict[str, np.ndarray]) -> None:
    """Run ``len(positions)`` cycles from ``first_frame`` (the frame ``driver.reset`` gave),
    filling the arrays of ``log`` (the ``RunLog`` fields, preallocated)."""
    sensors = driver.spec.sensors
    steps = len(positions)
    draws_per_cycle = (4 if sensors.tension_noise > 0.0 else 0) + (
        2 if sensors.tracker_noise > 0.0 else 0)
    generator_state = driver.rng.bit_generator.state
    draws = driver.rng.standard_normal(steps * draws_per_cycle)
    clock = np.array([driver.t, driver.next_tracker_sample])
    counters = np.array([driver.slack_count, 0])
    frame = np.empty(FRAME_SIZE)
    frame[0:2], frame[2:4], frame[4:8] = first_frame.q, first_frame.dq, first_frame.tensions
    frame[8:10] = np.nan if first_frame.tip is None else np.asarray(first_frame.tip, float)
    frame[10:12], frame[12:14] = driver.state[4:6], driver.tip_history[-1][1]
    plant = (driver.dt, clock, counters, driver.physics, driver.substeps,
             driver.spec.load.start, driver.spec.load.mass > 0.0, driver.sensor_arguments(),
             driver.state, driver.applied, driver.backlash_sign, driver.q_trace,
             driver.q_history, driver.tip_trace, driver._table, np.empty((2, 2)),
             np.empty((2, 2)), draws)
    logs = tuple(log[name] for name in _LOG_FIELDS)
    allocation = allocation_arguments(allocator)
    if type(controller) is RMRC:
        status, failed_at, command = _run_rmrc(
            positions, velocities, driver.dt, controller.law_arguments, controller.command,
            allocation, plant, frame, logs)
    else:
        status, failed_at, command = _run_sliding(
            positions, velocities, accelerations, driver.dt, outer_arguments(controller),
            controller.outer_loop.state, controller.law_arguments, allocation, plant, frame,
            logs)
    # leave the simulator as the step-by-step loop leaves it
    driver.rng.bit_generator.state = generator_state
    driver.rng.standard_normal(int(counters[1]))
    driver.t, driver.next_tracker_sample = float(clock[0]), float(clock[1])
    driver.slack_count = int(counters[0])
    driver.tip_history = deque([(driver.t, frame[12:14].copy())])
    if status == DIVERGED:
        driver.raise_diverged(failed_at, command)
    if status == FORCE_NOT_FINITE:
        raise ValueError(f"generalized force is not finite: {command[:2].tolist()}")


_LOG_FIELDS = ("t", "q", "dq", "tensions", "tip", "tip_desired", "command", "f_hat",
               "switching", "s", "dynamic", "force", "true_tip", "true_friction")


@njit(cache=True)
def _log_frame(k, t, frame, logs):
    """Step 1: the frame of this cycle."""
    logs[0][k] = t
    logs[1][k], logs[2][k], logs[3][k], logs[4][k] = (frame[0:2], frame[2:4], frame[4:8],
                                                      frame[8:10])


@njit(cache=True)
def _allocate_and_step(k, out, position, allocation, plant, frame, command, logs):
    """Steps 4-5 of cycle k: the allocation, the log of the cycle, the plant; returns
    (status, time, command) - the time and command of a failure."""
    (dt, clock, counters, physics, substeps, load_start, has_load, sensors, state, applied,
     backlash_sign, q_trace, q_history, tip_trace, table, rows, readings, draws) = plant
    if not allocate_into(out[FORCE, 0], out[FORCE, 1], allocation, command):
        return FORCE_NOT_FINITE, clock[0], command
    logs[5][k], logs[6][k] = position, command
    logs[7][k], logs[8][k] = out[F_HAT], out[SWITCHING]
    logs[9][k], logs[10][k], logs[11][k] = out[SURFACE], out[DYNAMIC], out[FORCE]
    logs[12][k], logs[13][k] = frame[12:14], frame[10:12]
    t = clock[0]
    failed, _ = plant_cycle(command, dt, clock, counters, physics, substeps, load_start,
                            has_load, sensors, state, applied, backlash_sign, q_trace,
                            q_history, tip_trace, table, rows, readings,
                            draws[counters[1]:], frame)
    if failed >= 0:
        return DIVERGED, t + (failed + 1) * physics[0], table[failed].copy()
    return FINISHED, clock[0], command


@njit(cache=True)
def _run_sliding(positions, velocities, accelerations, dt, outer, outer_state, law_arguments,
                 allocation, plant, frame, logs):
    """The cycles of ``app.loop.headless.run_closed_loop`` with a sliding-mode controller; returns
    (status, time, command)."""
    clock = plant[1]
    out = np.empty((7, 2))
    joint = np.empty((3, 2))
    command = np.empty(4)
    for k in range(positions.shape[0]):
        _log_frame(k, clock[0], frame, logs)
        # 2-3. the controller: outer loop (Eq. 10), then the law (Eq. 21)
        sliding_cycle(frame[0:2], frame[2:4], frame[8:10], positions[k], velocities[k],
                      accelerations[k], dt, outer, outer_state, law_arguments, joint, out)
        status, t, failed = _allocate_and_step(k, out, positions[k], allocation, plant, frame,
                                               command, logs)
        if status != FINISHED:
            return status, t, failed
    return FINISHED, clock[0], command


@njit(cache=True)
def _run_rmrc(positions, velocities, dt, law_arguments, rmrc_command, allocation, plant, frame,
              logs):
    """The cycles of ``app.loop.headless.run_closed_loop`` with RMRC (Eq. 24); returns (status,
    time, command)."""
    clock = plant[1]
    Kp, servo, geometry = law_arguments
    out = np.empty((7, 2))
    command = np.empty(4)
    for k in range(positions.shape[0]):
        _log_frame(k, clock[0], frame, logs)
        rmrc_law(frame[0:2], frame[2:4], frame[8:10], positions[k], velocities[k], dt, Kp,
                 servo, geometry, rmrc_command, out)
        status, t, failed = _allocate_and_step(k, out, positions[k], allocation, plant, frame,
                                               command, logs)
        if status != FINISHED:
            return status, t, failed
    return FINISHED, clock[0], command
