"""The allocation adapters a loop calls each cycle: generalized force F_d in, four tendon
tensions out (``control_core.allocation`` holds the law, Eq. 12; these fix its limits)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from control_core import Robot, allocate
from control_core.allocation import antagonistic_tensions

Allocator = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Antagonistic:
    """Eq. (12) with a pretension and a tension cap (``allocate``, without its telemetry)."""

    pretension: float
    tension_max: float

    def __post_init__(self) -> None:
        allocate(np.zeros(2), self.pretension, self.tension_max)  # the limits' own checks

    def __call__(self, force: np.ndarray) -> np.ndarray:
        f1, f2 = np.asarray(force, dtype=float).tolist()
        if not (math.isfinite(f1) and math.isfinite(f2)):
            raise ValueError(f"generalized force is not finite: [{f1}, {f2}]")
        tensions = np.empty(4)
        antagonistic_tensions(f1, f2, self.pretension, self.tension_max, tensions)
        return tensions


def antagonistic(robot: Robot) -> Antagonistic:
    """Eq. (12) with the robot's pretension and tension cap."""
    return Antagonistic(robot.limits.pretension, robot.limits.tension_max)


def single_tendon(force: np.ndarray) -> np.ndarray:
    """No antagonistic allocation: each pair is driven by tendon i alone, T_i = -F_di, so a
    positive F_di is a push (a negative tension), which the plant can only meet with slack."""
    return np.array([-force[0], -force[1], 0.0, 0.0])
