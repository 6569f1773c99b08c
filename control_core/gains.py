"""Controller parameter sets (Table 1, Table B.1 and the project's documented choices)."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from .config import (ConfigError, Field, check_sections, positive, read_section, read_toml,
                     resolve)


@dataclass(frozen=True)
class FuzzyFrictionParams:
    length_range: tuple[float, float]  # m, range of q_i covered by the sets
    velocity_range: tuple[float, float]  # m/s, range of dq_i
    length_sets: int  # m
    velocity_sets: int  # n
    overlap: float  # membership where neighbouring sets cross
    initial: tuple[float, float]  # N, range of the random initial rule centres
    seed: int
    bound: float = math.inf  # N, projection of the rule centres onto [-bound, bound]


@dataclass(frozen=True)
class FuzzySwitchingParams:
    surface_range: tuple[float, float]  # m/s, range of s_k
    sets: int  # r
    overlap: float
    initial: tuple[float, float]  # N
    seed: int
    bound: float = math.inf  # N
    initial_shape: str = "random"  # or "sign": W_k sgn(centre) added to the random centres
    leakage: float = 0.0  # 1/s, sigma-modification of Eq. (19) toward the initial centres


@dataclass(frozen=True)
class RateAwareParams:
    """AFSMC-RA's rule (``control_core.rate_aware``): the same for every robot."""

    slope_margin: float = 1.0  # S = margin G* - K; 1: the one-cycle sign-reversal limit G*
    initial_shape: str = "sign"  # W_hat starts as W sgn(s) (+ the random draw), or "random"


@dataclass(frozen=True)
class OuterIntegralParams:
    """AFSMC-RA's outer-loop integral (``control_core.outer_integral``): Eq. (10) + z."""

    enabled: bool = True  # False: AFSMC-RA's outer loop is Eq. (10) as printed
    separation: float = 10.0  # the integral's time constant over the inner loop's 1/gamma
    bound: float = 0.01  # m, |z| <= bound: how far the loop may move the reference itself


@dataclass(frozen=True)
class RmrcParams:
    Kp: np.ndarray  # 1/s, Eq. (24)
    servo_kp: float  # N/m, tendon position servo
    servo_kd: float  # N*s/m


@dataclass(frozen=True)
class ControllerParams:
    name: str
    source: str
    rate: float  # Hz, control cycle rate
    gamma: np.ndarray  # 1/s, s = gamma e + de
    K: np.ndarray  # N*s/m
    W: np.ndarray  # N, SMC switching gains
    Gamma: np.ndarray  # m/N, Eq. (16)
    phi: np.ndarray  # m/N, Eq. (19)
    outer_kp: float  # Eq. (10)
    fuzzy_f: FuzzyFrictionParams
    fuzzy_s: FuzzySwitchingParams
    rmrc: RmrcParams
    rate_aware: RateAwareParams = RateAwareParams()
    outer_integral: OuterIntegralParams = OuterIntegralParams()

    @property
    def period(self) -> float:
        return 1.0 / self.rate


def _pair(dimension: str, **kw: object) -> Field:
    return Field(dimension, kind="vector", length=2, **kw)


CONTROLLER_SCHEMA = {
    "name": Field(kind="str"),
    "source": Field(kind="str", default=""),
    "rate": Field("frequency", lo=1.0, hi=10_000.0),
    "gamma": _pair("per_second", lo=0.0, lo_open=True, hi=1e4),
    "K": _pair("damping", lo=0.0, lo_open=True, hi=1e5),
    "W": _pair("force", lo=0.0, hi=1e3),
    "Gamma": _pair("compliance", lo=0.0, lo_open=True, hi=1e6),
    "phi": _pair("compliance", lo=0.0, lo_open=True, hi=1e6),
    "outer_kp": Field(lo=0.0, hi=0.99, doc="Eq. (10) gain; >= 1 makes the discrete loop oscillate"),
}
FUZZY_F_SCHEMA = {
    "length_range": _pair("length", lo=-0.1, hi=0.1),
    "velocity_range": _pair("velocity", lo=-10.0, hi=10.0),
    "length_sets": Field(kind="int", lo=2, hi=15),
    "velocity_sets": Field(kind="int", lo=2, hi=15),
    "overlap": Field(lo=0.0, lo_open=True, hi=1.0, hi_open=True, default=0.5),
    "initial": _pair("force", lo=-100.0, hi=100.0),
    "seed": Field(kind="int", lo=0),
    "bound": Field("force", lo=0.0, lo_open=True, hi=1e3, allow_inf=True, default=math.inf,
                   doc="projection bound of the rule centres (inf: the paper's law as printed)"),
}
FUZZY_S_SCHEMA = {
    "surface_range": _pair("velocity", lo=-10.0, hi=10.0),
    "sets": Field(kind="int", lo=2, hi=31),
    "overlap": Field(lo=0.0, lo_open=True, hi=1.0, hi_open=True, default=0.5),
    "initial": _pair("force", lo=-100.0, hi=100.0),
    "seed": Field(kind="int", lo=0),
    "bound": Field("force", lo=0.0, lo_open=True, hi=1e3, allow_inf=True, default=math.inf,
                   doc="projection bound of the rule centres (inf: the paper's law as printed)"),
    "initial_shape": Field(kind="str", choices=("random", "sign"), default="random",
                           doc="start W_hat from W sgn(s), the term it replaces, or from the "
                               "random centres alone"),
    "leakage": Field("per_second", lo=0.0, hi=1e3, default=0.0,
                     doc="sigma-modification of Eq. (19) toward the initial centres (0: as "
                         "printed)"),
}
RATE_AWARE_SCHEMA = {
    "slope_margin": Field(lo=0.0, lo_open=True, hi=1.0, default=1.0,
                          doc="fraction of the gain G* at which one held cycle reverses s "
                              "(control_core/rate_aware.py); 1 is that limit"),
    "initial_shape": Field(kind="str", choices=("random", "sign"), default="sign",
                           doc="AFSMC-RA's start of W_hat"),
}
OUTER_INTEGRAL_SCHEMA = {
    "enabled": Field(kind="bool", default=True,
                     doc="AFSMC-RA's integral in Eq. (10) (false: the proportional loop)"),
    "separation": Field(lo=1.0, lo_open=True, hi=1e3, default=10.0,
                        doc="the integral's time constant (1 + k_p) / k_i over 1 / gamma"),
    "bound": Field("length", lo=0.0, lo_open=True, hi=0.1, default=0.01,
                   doc="the largest |z|, the reference's move by the integral"),
}
RMRC_SCHEMA = {
    "Kp": _pair("per_second", lo=0.0, hi=1e3),
    "servo_kp": positive("stiffness", hi=1e7),
    "servo_kd": Field("damping", lo=0.0, hi=1e5),
}


def _ordered(values: dict, key: str, source: str, section: str) -> tuple[float, float]:
    lo, hi = values[key]
    if not hi > lo:
        raise ConfigError(source, f"{section}.{key}", f"needs [lo, hi] with hi > lo, got {values[key]}")
    return lo, hi


def load_controller(name_or_path: str | os.PathLike[str] = "experiment") -> ControllerParams:
    """Load a controller set by bundled name (``"experiment"``, ``"simulation"``) or TOML path."""
    path = resolve(name_or_path, "controllers")
    source = str(path)
    data = read_toml(path)
    sections = ("controller", "fuzzy_f", "fuzzy_s", "rmrc")
    check_sections(data, allowed=(*sections, "rate_aware", "outer_integral"), required=sections,
                   source=source)
    main = read_section(data["controller"], CONTROLLER_SCHEMA, source=source, section="controller")
    ff = read_section(data["fuzzy_f"], FUZZY_F_SCHEMA, source=source, section="fuzzy_f")
    fs = read_section(data["fuzzy_s"], FUZZY_S_SCHEMA, source=source, section="fuzzy_s")
    rm = read_section(data["rmrc"], RMRC_SCHEMA, source=source, section="rmrc")
    ra = read_section(data.get("rate_aware", {}), RATE_AWARE_SCHEMA, source=source,
                      section="rate_aware")
    oi = read_section(data.get("outer_integral", {}), OUTER_INTEGRAL_SCHEMA, source=source,
                      section="outer_integral")
    for values, section, keys in ((ff, "fuzzy_f", ("length_range", "velocity_range")),
                                  (fs, "fuzzy_s", ("surface_range",))):
        for key in keys:
            values[key] = _ordered(values, key, source, section)
    for values, section in ((ff, "fuzzy_f"), (fs, "fuzzy_s")):
        lo, hi = values["initial"]
        if hi < lo:
            raise ConfigError(source, f"{section}.initial", "needs [lo, hi] with hi >= lo")
    vectors = {k: np.array(main[k]) for k in ("gamma", "K", "W", "Gamma", "phi")}
    return ControllerParams(
        name=main["name"], source=main["source"] or source, rate=main["rate"],
        outer_kp=main["outer_kp"], **vectors,
        fuzzy_f=FuzzyFrictionParams(**ff), fuzzy_s=FuzzySwitchingParams(**fs),
        rmrc=RmrcParams(Kp=np.array(rm["Kp"]), servo_kp=rm["servo_kp"], servo_kd=rm["servo_kd"]),
        rate_aware=RateAwareParams(**ra), outer_integral=OuterIntegralParams(**oi))
