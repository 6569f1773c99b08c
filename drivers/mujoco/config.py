"""MuJoCo plant files (``assets/plants/mujoco.toml``): the discretisation, MuJoCo's own friction
and damping, and the sensors (the simulator's sensor schema, so noise means the same here).

A plant file is a MuJoCo plant when it has a ``[mujoco]`` table (``drivers.plants`` dispatches
on that); the robot (geometry, masses, E I) still comes from a robot file.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path

from control_core.config import (Field, check_sections, read_section, read_toml, resolve)

from ..sensing import SENSOR_SCHEMA, SensorSpec
from ..simulator.config import LOAD_SCHEMA, LoadSpec
from .model import MIN_DAMPING_RATIO

INTEGRATORS = ("implicitfast", "implicit", "Euler")  # those mj_step1 / mj_step2 can split


@dataclass(frozen=True)
class MujocoSpec:
    name: str
    links: int = 10  # rigid links (= joints) of the backbone
    timestep: float = 5e-4  # s, the largest MuJoCo step; the driver divides the cycle evenly
    integrator: str = "implicitfast"
    frictionloss: float = 0.0  # N, MuJoCo's dry friction on every tendon's length
    damping_ratio: float = 0.25  # of critical on the first bending mode, as joint damping
    seed: int = 0
    sensors: SensorSpec = field(default_factory=SensorSpec)
    load: LoadSpec = field(default_factory=LoadSpec)
    source: str = ""

    def with_load(self, mass: float, mode: str = "constant", start: float = 0.0) -> "MujocoSpec":
        return replace(self, load=replace(self.load, mass=mass, mode=mode, start=start))

    def with_links(self, links: int) -> "MujocoSpec":
        return replace(self, links=links)


PLANT_SCHEMA = {
    "name": Field(kind="str"),
    "source": Field(kind="str", default=""),
    "seed": Field(kind="int", lo=0, default=0),
}
MUJOCO_SCHEMA = {
    "links": Field(kind="int", lo=2, hi=100, default=10, doc="rigid links of the backbone"),
    "timestep": Field("time", lo=1e-6, hi=1e-3, default=5e-4, doc="largest MuJoCo step"),
    "integrator": Field(kind="str", choices=INTEGRATORS, default="implicitfast"),
    "frictionloss": Field("force", lo=0.0, hi=100.0, default=0.0,
                          doc="tendon friction loss (MuJoCo's dry friction), per tendon"),
    "damping_ratio": Field(lo=MIN_DAMPING_RATIO, hi=10.0, default=0.25,
                           doc="joint damping as a ratio of critical on the first mode (at "
                               "least 0.05: drivers/mujoco/model.py)"),
}


def is_mujoco_plant(name_or_path: str | os.PathLike[str]) -> bool:
    """Whether the plant file (bundled name or path) describes a MuJoCo plant."""
    return "mujoco" in read_toml(resolve(name_or_path, "plants"))


def load_mujoco_plant(name_or_path: str | os.PathLike[str] = "mujoco") -> MujocoSpec:
    """A MuJoCo plant set by bundled name or TOML path; a file that breaks the schema raises
    ``ConfigError`` naming the file and the key."""
    path: Path = resolve(name_or_path, "plants")
    source = str(path)
    data = read_toml(path)
    check_sections(data, allowed=("plant", "mujoco", "sensors", "load"),
                   required=("plant", "mujoco"), source=source)
    main = read_section(data["plant"], PLANT_SCHEMA, source=source, section="plant")
    engine = read_section(data["mujoco"], MUJOCO_SCHEMA, source=source, section="mujoco")
    sensors = read_section(data.get("sensors", {}), SENSOR_SCHEMA, source=source,
                           section="sensors")
    load = read_section(data.get("load", {}), LOAD_SCHEMA, source=source, section="load")
    return MujocoSpec(name=main["name"], seed=main["seed"], source=main["source"] or source,
                      sensors=SensorSpec(**sensors),
                      load=LoadSpec(**{**load, "pulley": tuple(load["pulley"])}), **engine)
