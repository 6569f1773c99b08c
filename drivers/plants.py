"""Which driver a plant file stands for: the one place a ``--plant`` becomes a driver.

A plant file with a ``[mujoco]`` table is the MuJoCo arm (``drivers.mujoco``, the optional
``mujoco`` extra); any other is the simulator's (``drivers.simulator``).
"""

from __future__ import annotations

import math
import os
from dataclasses import replace

from control_core import Robot
from control_core.rate_aware import lightest_mass, stiffest_static

from .base import Driver
from .mujoco.config import MujocoSpec, is_mujoco_plant, load_mujoco_plant
from .simulator import PlantSpec, Simulator, load_plant

AnyPlant = PlantSpec | MujocoSpec


def load_any_plant(name_or_path: str | os.PathLike[str]) -> AnyPlant:
    """The plant set by bundled name (ideal, rig, mujoco) or TOML path."""
    if is_mujoco_plant(name_or_path):
        return load_mujoco_plant(name_or_path)
    return load_plant(name_or_path)


def make_driver(robot: Robot, plant: AnyPlant, rate: float, *,
                allow_push: bool = False) -> Driver:
    """The driver of ``plant`` for the arm ``robot`` at ``rate`` Hz. ``allow_push``: the MuJoCo
    plant makes a push slack (and counts it) as the simulator always does, instead of refusing
    it; the simulator ignores it."""
    if isinstance(plant, MujocoSpec):
        from .mujoco.driver import MujocoDriver
        return MujocoDriver(robot, plant, rate=rate, allow_push=allow_push)
    return Simulator(robot, plant, rate=rate)


def describe(plant: AnyPlant) -> str:
    """A short name of the plant for a run's driver field."""
    if isinstance(plant, MujocoSpec):
        return (f"MuJoCo ({plant.name} plant, {plant.links} links, damping ratio "
                f"{plant.damping_ratio:g}, tendon friction loss {plant.frictionloss:g} N)")
    return f"simulator ({plant.name} plant)"


def structural_damping(robot: Robot, ratio: float) -> float:
    """c = 2 zeta sqrt(k m) (N s/m in tendon space) for the first bending mode: the stiffest N
    and the lightest mass over the stroke (``control_core.rate_aware``)."""
    return 2.0 * ratio * math.sqrt(stiffest_static(robot) * lightest_mass(robot))


def live_plant(robot: Robot, name_or_path: str | os.PathLike[str],
               damping_ratio: float) -> tuple[AnyPlant, str]:
    """The plant ``tdcr core`` runs (and a retrack of its runs reruns): the plant file with the
    backbone's structural damping of ``damping_ratio`` on its first bending mode, MuJoCo's
    joint damping or, on the simulator, a backbone damping added to its effects (undeclared:
    the controllers are not told of it); and its description for the run's driver field."""
    plant = load_any_plant(name_or_path)
    if isinstance(plant, MujocoSpec):
        plant = replace(plant, damping_ratio=damping_ratio)
        return plant, describe(plant)
    damping = structural_damping(robot, damping_ratio)
    plant = plant.with_effects(backbone_damping=plant.effects.backbone_damping + damping)
    return plant, (f"simulator ({plant.name} plant, structural damping {damping:.1f} N s/m, "
                   "undeclared)")
