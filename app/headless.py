"""A headless closed-loop run: controller, allocation and plant at a fixed control rate.

Step order of one cycle (the order a real loop keeps):
1. observe the plant (sensors at t, before this cycle's command acts);
2. sample the reference at t;
3. the controller computes F_d and advances its adaptive state by dt;
4. Eq. (12) allocates F_d to tensions T_1..T_4 >= 0;
5. the plant integrates the held tensions over dt.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control_core import Controller, Robot, allocate
from control_core.trajectories import Trajectory
from drivers.nominal import NominalPlant


@dataclass(frozen=True)
class RunLog:
    """One row per control cycle."""

    t: np.ndarray
    q: np.ndarray
    tip: np.ndarray
    tip_desired: np.ndarray
    tensions: np.ndarray
    f_hat: np.ndarray
    friction: np.ndarray  # the plant's true friction at the observed velocity
    dynamic: np.ndarray  # M ddq_r + C dq_r (Table 7)
    switching: np.ndarray


def run_closed_loop(robot: Robot, controller: Controller, trajectory: Trajectory,
                    plant: NominalPlant, *, rate: float = 60.0,
                    duration: float | None = None) -> RunLog:
    dt = 1.0 / rate
    steps = int(round((trajectory.duration if duration is None else duration) * rate))
    controller.reset()
    plant.reset()
    rows: dict[str, list[np.ndarray]] = {name: [] for name in RunLog.__dataclass_fields__}
    for k in range(steps):
        t = k * dt
        observation = plant.observe()
        reference = trajectory.sample(t)
        output = controller.step(observation, reference, dt)
        allocation = allocate(output.force, robot.limits.pretension, robot.limits.tension_max)
        for name, value in (("t", t), ("q", observation.q), ("tip", observation.tip),
                            ("tip_desired", reference.p), ("tensions", allocation.tensions),
                            ("f_hat", output.f_hat),
                            ("friction", plant.friction_force(observation.dq)),
                            ("dynamic", output.dynamic), ("switching", output.switching)):
            rows[name].append(value)
        plant.apply(allocation.tensions, dt)
    return RunLog(**{name: np.array(values) for name, values in rows.items()})
