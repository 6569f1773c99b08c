"""Plant files (``assets/plants/*.toml``): friction, sensors, loads and extra effects.

The robot (geometry, masses, E I) comes from a robot file; the plant file says what the
simulated world adds to it. Every extra effect is off unless its table sets ``enabled = true``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, make_dataclass, replace

from control_core.config import (ConfigError, Field, check_sections, read_section, read_toml,
                                 resolve)
from control_core.effects import EFFECTS, dataclass_fields

from ..sensing import SENSOR_SCHEMA, SensorSpec  # noqa: F401 (the plant files' [sensors])


@dataclass(frozen=True)
class FrictionSpec:
    enabled: bool = True
    mu: float | None = None  # None: the robot file's declared value
    sigma: float | None = None  # N/m
    alpha: float | None = None


@dataclass(frozen=True)
class LoadSpec:
    mass: float = 0.0  # kg
    mode: str = "constant"  # "constant": a weight at the tip; "pulley": a string to a pulley
    pulley: tuple[float, float, float] = (0.25, 0.0, 0.15)  # m, pulley position (pulley mode)
    start: float = 0.0  # s, when the load is applied


EffectsSpec = make_dataclass(
    "EffectsSpec", dataclass_fields(declared_only=False), frozen=True,
    namespace={"__doc__": """A simulated world's effects beyond the robot file (all off by
    default): each registered effect's parameters (``control_core.effects``), a plant file's
    ``[effects.<name>]`` tables."""})
EffectsSpec.__module__ = __name__  # (where pickle and the docs find it)


@dataclass(frozen=True)
class PlantSpec:
    name: str
    step: float = 1e-3  # s, fixed integration step
    seed: int = 0
    friction: FrictionSpec = field(default_factory=FrictionSpec)
    sensors: SensorSpec = field(default_factory=SensorSpec)
    load: LoadSpec = field(default_factory=LoadSpec)
    effects: EffectsSpec = field(default_factory=EffectsSpec)
    source: str = ""

    def with_load(self, mass: float, mode: str = "constant", start: float = 0.0) -> "PlantSpec":
        return replace(self, load=replace(self.load, mass=mass, mode=mode, start=start))

    def with_effects(self, **values: float) -> "PlantSpec":
        return replace(self, effects=replace(self.effects, **values))


PLANT_SCHEMA = {
    "name": Field(kind="str"),
    "source": Field(kind="str", default=""),
    "step": Field("time", lo=1e-5, hi=1e-3, doc="fixed integration step, at most 1 ms"),
    "seed": Field(kind="int", lo=0, default=0),
}
FRICTION_SCHEMA = {
    "enabled": Field(kind="bool", default=True),
    "mu": Field(lo=0.0, hi=10.0, default=None),
    "sigma": Field("stiffness", lo=0.0, lo_open=True, hi=1e9, default=None),
    "alpha": Field(lo=0.0, lo_open=True, hi=10.0, default=None),
}
LOAD_SCHEMA = {
    "mass": Field("mass", lo=0.0, hi=1.0, default=0.0),
    "mode": Field(kind="str", choices=("constant", "pulley"), default="constant"),
    "pulley": Field("length", kind="vector", length=3, lo=-10.0, hi=10.0,
                    default=(0.25, 0.0, 0.15)),
    "start": Field("time", lo=0.0, hi=1e4, default=0.0),
}
EFFECT_SCHEMAS = {name: {p.key: p.plant_schema or p.schema for p in effect.parameters}
                  for name, effect in EFFECTS.items() if effect.plant_file}
# each table's keys, by the EffectsSpec attribute they set
EFFECT_KEYS = {name: {p.key: p.name for p in effect.parameters}
               for name, effect in EFFECTS.items() if effect.plant_file}


def load_plant(name_or_path: str | os.PathLike[str] = "rig") -> PlantSpec:
    """A plant set by bundled name (``"ideal"``, ``"rig"``) or a TOML path."""
    path = resolve(name_or_path, "plants")
    source = str(path)
    data = read_toml(path)
    check_sections(data, allowed=("plant", "friction", "sensors", "load", "effects"),
                   required=("plant",), source=source)
    main = read_section(data["plant"], PLANT_SCHEMA, source=source, section="plant")
    friction = read_section(data.get("friction", {}), FRICTION_SCHEMA, source=source,
                            section="friction")
    sensors = read_section(data.get("sensors", {}), SENSOR_SCHEMA, source=source,
                           section="sensors")
    load = read_section(data.get("load", {}), LOAD_SCHEMA, source=source, section="load")
    effects = _read_effects(data.get("effects", {}), source)
    return PlantSpec(name=main["name"], step=main["step"], seed=main["seed"],
                     source=main["source"] or source, friction=FrictionSpec(**friction),
                     sensors=SensorSpec(**sensors),
                     load=LoadSpec(**{**load, "pulley": tuple(load["pulley"])}),
                     effects=effects)


def _read_effects(data: dict, source: str) -> EffectsSpec:
    """Every effect table is validated, enabled or not; only enabled ones take effect."""
    check_sections(data, allowed=tuple(EFFECT_SCHEMAS), required=(), source=source,
                   prefix="effects.")
    values: dict[str, float] = {}
    for name, schema in EFFECT_SCHEMAS.items():
        if name not in data:
            continue
        table = dict(data[name])
        enabled = table.pop("enabled", False)
        if not isinstance(enabled, bool):
            raise ConfigError(source, f"effects.{name}.enabled", "expected true or false")
        read = read_section(table, schema, source=source, section=f"effects.{name}")
        if enabled:
            values.update({attribute: read[key] for key, attribute in EFFECT_KEYS[name].items()})
    return EffectsSpec(**values)
