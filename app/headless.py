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
from typing import Callable, NamedTuple

import numpy as np

from control_core import Controller, Observation, Robot, allocate
from control_core.trajectories import Trajectory
from drivers.base import Driver

Allocator = Callable[[np.ndarray], np.ndarray]


def antagonistic(robot: Robot) -> Allocator:
    """Eq. (12) with the robot's pretension and tension cap."""
    limits = robot.limits
    return lambda force: allocate(force, limits.pretension, limits.tension_max).tensions


def single_tendon(force: np.ndarray) -> np.ndarray:
    """No antagonistic allocation: each pair is driven by tendon i alone, T_i = -F_di, so a
    positive F_di is a push (a negative tension), which the plant can only meet with slack."""
    return np.array([-force[0], -force[1], 0.0, 0.0])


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
    true_tip: np.ndarray
    true_friction: np.ndarray


def run_closed_loop(robot: Robot, controller: Controller, trajectory: Trajectory,
                    driver: Driver, *, allocator: Allocator | None = None,
                    duration: float | None = None, seed: int | None = None) -> RunLog:
    allocator = allocator or antagonistic(robot)
    dt = 1.0 / driver.rate
    seconds = trajectory.duration if duration is None else duration
    steps = int(round(seconds * driver.rate))
    if steps < 2:
        raise ValueError(f"a run of {seconds:g} s at {driver.rate:g} Hz has fewer than 2 control "
                         "cycles: lengthen the trajectory (period, cycles) or the duration")
    controller.reset(seed)
    frame = driver.reset(seed)
    nan2 = np.full(2, np.nan)
    rows: dict[str, list[np.ndarray]] = {name: [] for name in RunLog.__dataclass_fields__}
    # the whole reference at once: the cycle times are known, and one vectorised evaluation
    # costs less than a call per cycle
    positions, velocities, accelerations = trajectory.sample_many(np.arange(steps) * dt)
    try:
        for k in range(steps):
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
                    ("dynamic", output.dynamic),
                    ("true_tip", nan2 if truth is None else truth.tip),
                    ("true_friction", nan2 if truth is None else truth.friction)):
                rows[name].append(value)
            frame = driver.step(command)
    finally:
        driver.close()
    return RunLog(**{name: np.array(values, dtype=float) for name, values in rows.items()})
