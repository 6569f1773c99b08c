"""Physical quantities in parameter files.

A value in a TOML file is either a bare number, read in the SI unit of its key, or a string
``"<number> <unit>"`` such as ``"148 mm"`` or ``"56.278 GPa"``. The unit must measure the key's
dimension: a length given in ``GPa`` is an error, never a silent guess.
"""

from __future__ import annotations

import math
import re

# dimension -> {unit symbol: factor to SI}
UNITS: dict[str, dict[str, float]] = {
    "length": {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6},
    "mass": {"kg": 1.0, "g": 1e-3},
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6},
    "frequency": {"Hz": 1.0, "kHz": 1e3},
    "force": {"N": 1.0, "mN": 1e-3},
    "pressure": {"Pa": 1.0, "kPa": 1e3, "MPa": 1e6, "GPa": 1e9},
    "area_moment": {"m^4": 1.0, "mm^4": 1e-12},
    "angle": {"rad": 1.0, "deg": math.pi / 180.0},
    "velocity": {"m/s": 1.0, "mm/s": 1e-3},
    "acceleration": {"m/s^2": 1.0, "mm/s^2": 1e-3},
    "stiffness": {"N/m": 1.0, "N/mm": 1e3},
    "damping": {"N*s/m": 1.0},
    "compliance": {"m/N": 1.0},
    "stiffness_rate": {"N/(m*s)": 1.0},
    "dimensionless": {"": 1.0, "1": 1.0},
    "per_second": {"1/s": 1.0},
    "per_second2": {"1/s^2": 1.0},
}


_QUANTITY = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(\S*)\s*$")


class UnitError(ValueError):
    """A value whose unit is unknown or of the wrong dimension."""


def to_si(value: object, dimension: str) -> float:
    """Convert a bare number (already SI) or a ``"<number> <unit>"`` string to SI."""
    if dimension not in UNITS:
        raise KeyError(f"unknown dimension {dimension!r}")
    if isinstance(value, bool):
        raise UnitError(f"expected a {dimension}, got the boolean {value!r}")
    if isinstance(value, (int, float)):
        return float(value)
    if not isinstance(value, str):
        raise UnitError(f"expected a {dimension} (number or 'number unit' string), got {value!r}")
    match = _QUANTITY.match(value)
    if match is None:
        raise UnitError(f"cannot read {value!r} as '<number> <unit>'")
    number, unit = float(match.group(1)), match.group(2)
    factors = UNITS[dimension]
    if unit not in factors:
        allowed = ", ".join(repr(u) for u in factors if u)
        raise UnitError(f"unit {unit!r} in {value!r} is not a {dimension} (allowed: {allowed})")
    return number * factors[unit]
