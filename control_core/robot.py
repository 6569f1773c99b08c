"""The robot parameter set: geometry, masses, backbone stiffness, limits, declared friction."""

from __future__ import annotations

import os
from dataclasses import dataclass, field, make_dataclass, replace
from functools import cached_property

import numpy as np

from .effects import ArmTerms, arm_terms, dataclass_fields, declared_parameters, schema
from .config import (ConfigError, Field, check_sections, positive, read_section, read_toml,
                     resolve)


@dataclass(frozen=True)
class DahlCapstan:
    """Declared tendon friction, CONVENTIONS.md / Appendix B (Eqs. B.1, B.2).

    ``sigma`` (N/m) is the Dahl rest stiffness, ``alpha`` its shape exponent, ``mu`` the capstan
    coefficient: ``f_c = T_pull (1 - exp(-mu theta))``.
    """

    mu: float
    sigma: float
    alpha: float
    model: str = "dahl_capstan"


@dataclass(frozen=True)
class Limits:
    """Safe operating limits used by the IK, the trajectories and the allocation."""

    stroke: float  # m, max |q_i| of either tendon pair
    bend: float  # rad, max bending angle theta
    tension_max: float  # N, max commanded tension of any tendon
    pretension: float  # N, tension added to both tendons of a pair (Eq. 12 keeps Q_i)


class _Declared:
    def nonzero(self) -> dict[str, float]:
        """The declared effects' parameters, by name (a play's pair only with its play)."""
        return declared_parameters(self)


ModelEffects = make_dataclass(
    "ModelEffects", dataclass_fields(declared_only=True), bases=(_Declared,), frozen=True,
    namespace={"__doc__": """Effects beyond the two-mass model that a model declares (robot file
    ``[model_effects]``, e.g. found by ``tdcr residual``): each registered effect's parameters
    (``control_core.effects``), all zero in the paper's sets.

    Those with a part in the compiled arm (``Robot.terms``: a tip payload, a backbone damping)
    enter the dynamics the controller compensates; the others describe the drive, the sensors
    and the arm's shape, as the simulated world's effects of the same names do.
    """})
ModelEffects.__module__ = __name__  # (where pickle and the docs find it)


@dataclass(frozen=True)
class Robot:
    """Table 1 / Table B.1 parameters in SI units (CONVENTIONS.md)."""

    name: str
    L: float  # m, backbone length
    H: float  # m, end-effector height
    R: float  # m, tendon radius
    m1: float  # kg, arc-midpoint mass
    m2: float  # kg, end-effector mass, at H/2 along the end tangent
    E: float  # Pa, Young's modulus
    I: float  # m^4, second moment of area
    gravity: np.ndarray = field(default_factory=lambda: np.array([0.0, -9.8, 0.0]))
    limits: Limits = Limits(stroke=8e-3, bend=1.2, tension_max=20.0, pretension=0.0)
    friction: DahlCapstan | None = None
    source: str = ""
    effects: ModelEffects = ModelEffects()

    @cached_property
    def gravity_xyz(self) -> tuple[float, float, float]:
        """Gravity as plain floats, for the scalar hot path of ``model_terms``."""
        gx, gy, gz = (float(g) for g in self.gravity)
        return gx, gy, gz

    @cached_property
    def terms(self) -> ArmTerms:
        """What the declared effects put into the compiled arm and drive (``ArmTerms``)."""
        return arm_terms(self.effects)

    @property
    def bending_stiffness(self) -> float:
        """E I / L in N m / rad: U_e = (E I / 2 L) theta^2 (Eq. 8)."""
        return self.E * self.I / self.L

    def replace(self, **changes: object) -> "Robot":
        return replace(self, **changes)

    def sidecar(self) -> dict[str, object]:
        """The ``robot`` / ``gravity`` / ``friction`` keys of a ``tdcr-run/1`` JSON sidecar."""
        friction = None
        if self.friction is not None:
            friction = {"model": self.friction.model, "mu": self.friction.mu,
                        "sigma": self.friction.sigma, "alpha": self.friction.alpha}
        keys = {"robot": {k: getattr(self, k) for k in CONSTANTS},
                "gravity": [float(g) for g in self.gravity], "friction": friction}
        if self.effects.nonzero():  # a further key: these effects are part of the declared model
            keys["model_effects"] = self.effects.nonzero()
        return keys


# the two-mass model's constants (Table 1), in the order a robot file and a sidecar give them
CONSTANTS: tuple[str, ...] = ("L", "H", "R", "m1", "m2", "E", "I")

ROBOT_SCHEMA = {
    "name": Field(kind="str"),
    "source": Field(kind="str", default=""),
    "L": positive("length", hi=2.0, doc="backbone length"),
    "H": Field("length", lo=0.0, hi=1.0, doc="end-effector height"),
    "R": positive("length", hi=0.1, doc="tendon radius"),
    "m1": positive("mass", hi=10.0, doc="arc-midpoint mass"),
    "m2": Field("mass", lo=0.0, hi=10.0, doc="end-effector mass"),
    "E": positive("pressure", hi=1e12, doc="Young's modulus"),
    "I": positive("area_moment", hi=1e-6, doc="second moment of area"),
    "gravity": Field("acceleration", kind="vector", length=3, lo=-100.0, hi=100.0,
                     default=(0.0, -9.8, 0.0)),
}
LIMITS_SCHEMA = {
    "stroke": positive("length", hi=0.1, doc="max |q_i|"),
    "bend": Field("angle", lo=0.0, lo_open=True, hi=np.pi, doc="max bending angle"),
    "tension_max": positive("force", hi=1e4),
    "pretension": Field("force", lo=0.0, hi=1e3, default=0.0),
}
MODEL_EFFECTS_SCHEMA = schema(declared_only=True)
FRICTION_SCHEMA = {
    "model": Field(kind="str", choices=("dahl_capstan",)),
    "mu": Field(lo=0.0, hi=10.0),
    "sigma": positive("stiffness", hi=1e9),
    "alpha": positive("dimensionless", hi=10.0),
}


def load_robot(name_or_path: str | os.PathLike[str] = "experiment") -> Robot:
    """Load a robot set by bundled name (``"experiment"``, ``"simulation"``) or TOML path."""
    path = resolve(name_or_path, "robots")
    source = str(path)
    data = read_toml(path)
    check_sections(data, allowed=("robot", "limits", "friction", "model_effects"),
                   required=("robot", "limits"), source=source)
    values = read_section(data["robot"], ROBOT_SCHEMA, source=source, section="robot")
    limits = Limits(**read_section(data["limits"], LIMITS_SCHEMA, source=source, section="limits"))
    if limits.pretension >= limits.tension_max:
        raise ConfigError(source, "limits.pretension", "must be below limits.tension_max")
    friction = None
    if "friction" in data:
        f = read_section(data["friction"], FRICTION_SCHEMA, source=source, section="friction")
        friction = DahlCapstan(mu=f["mu"], sigma=f["sigma"], alpha=f["alpha"], model=f["model"])
    effects = ModelEffects(**read_section(data.get("model_effects", {}), MODEL_EFFECTS_SCHEMA,
                                          source=source, section="model_effects"))
    gravity = np.array(values.pop("gravity"), dtype=float)
    values["source"] = values["source"] or source
    return Robot(gravity=gravity, limits=limits, friction=friction, effects=effects, **values)
