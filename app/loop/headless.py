"""A headless closed-loop run: controller, allocation and a driver at a fixed control rate.

Step order of one cycle (the order a real loop keeps):
1. the sensor frame of this cycle (the driver returned it at the end of the last step);
2. sample the reference at the frame's time;
3. the controller computes F_d and advances its adaptive state by dt;
4. the allocation turns F_d into tensions T_1..T_4 (Eq. 12 unless told otherwise);
5. the driver applies the tensions for one cycle and returns the next frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from app.loop.allocators import Allocator, antagonistic
from app.loop.compiled_loop import run_compiled, supported
from control_core import Controller, Observation, Robot
from control_core.trajectories import Trajectory
from drivers.base import Driver


class _Sample(NamedTuple):
    """One row of the precomputed reference (the TaskReference protocol, without copies)."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray


@dataclass(frozen=True)
class RunLog:
    """One row per control cycle; ``true_*`` are NaN when the driver has no ground truth."""

    t: np.ndarray
    q: np.ndarray  # encoder
    dq: np.ndarray
    tensions: np.ndarray  # measured
    tip: np.ndarray  # tracker, NaN where no sample
    tip_desired: np.ndarray
    command: np.ndarray  # commanded tensions (before the plant makes pushes slack)
    f_hat: np.ndarray
    switching: np.ndarray
    s: np.ndarray
    dynamic: np.ndarray  # M ddq_r + C dq_r (Table 7)
    force: np.ndarray  # F_d (the generalized force, before Eq. 12)
    true_tip: np.ndarray
    true_friction: np.ndarray


def run_closed_loop(robot: Robot, controller: Controller, trajectory: Trajectory,
                    driver: Driver, *, allocator: Allocator | None = None,
                    duration: float | None = None, seed: int | None = None,
                    compiled: bool | None = None) -> RunLog:
    """Run the trajectory (or ``duration`` seconds of it) in closed loop and log every cycle.

    ``compiled``: run the cycles in one compiled call (``app.loop.compiled_loop``; the same log, a
    several times higher real-time factor) - None uses it where it applies, True requires it,
    False steps the objects one cycle at a time.
    """
    allocator = allocator or antagonistic(robot)
    dt = 1.0 / driver.rate
    seconds = trajectory.duration if duration is None else duration
    steps = int(round(seconds * driver.rate))
    if steps < 2:
        raise ValueError(f"a run of {seconds:g} s at {driver.rate:g} Hz has fewer than 2 control "
                         "cycles: lengthen the trajectory (period, cycles) or the duration")
    reason = supported(controller, driver, allocator)
    if compiled and reason is not None:
        raise ValueError(f"the compiled loop cannot run this: {reason}")
    controller.reset(seed)
    frame = driver.reset(seed)
    # the whole reference at once: the cycle times are known, and one vectorised evaluation
    # costs less than a call per cycle
    positions, velocities, accelerations = trajectory.sample_many(np.arange(steps) * dt)
    try:
        if reason is None and compiled is not False:
            log = {name: np.full((steps, width), np.nan) if width else np.full(steps, np.nan)
                   for name, width in _LOG_WIDTHS.items()}
            run_compiled(controller, driver, allocator, positions, velocities, accelerations,
                         frame, log)
            return RunLog(**log)
        return _step_by_step(controller, driver, allocator, frame, positions, velocities,
                             accelerations, dt)
    finally:
        driver.close()


_LOG_WIDTHS = {"t": 0, "q": 2, "dq": 2, "tensions": 4, "tip": 2, "tip_desired": 2, "command": 4,
               "f_hat": 2, "switching": 2, "s": 2, "dynamic": 2, "force": 2, "true_tip": 2,
               "true_friction": 2}


def _step_by_step(controller: Controller, driver: Driver, allocator: Allocator, frame: object,
                  positions: np.ndarray, velocities: np.ndarray, accelerations: np.ndarray,
                  dt: float) -> RunLog:
    nan2 = np.full(2, np.nan)
    rows: dict[str, list[np.ndarray]] = {name: [] for name in RunLog.__dataclass_fields__}
    for k in range(len(positions)):
        reference = _Sample(positions[k], velocities[k], accelerations[k])
        output = controller.step(Observation(q=frame.q, dq=frame.dq, tip=frame.tip),
                                 reference, dt)
        command = allocator(output.force)
        truth = getattr(driver, "truth", None)
        for name, value in (
                ("t", frame.t), ("q", frame.q), ("dq", frame.dq),
                ("tensions", frame.tensions),
                ("tip", nan2 if frame.tip is None else frame.tip),
                ("tip_desired", reference.p), ("command", command), ("f_hat", output.f_hat),
                ("switching", output.switching), ("s", output.s),
                ("dynamic", output.dynamic), ("force", output.force),
                ("true_tip", nan2 if truth is None else truth.tip),
                ("true_friction", nan2 if truth is None else truth.friction)):
            rows[name].append(value)
        frame = driver.step(command)
    return RunLog(**{name: np.array(values, dtype=float) for name, values in rows.items()})
