"""Antagonistic allocation of the generalized force to four tendon tensions (Eq. 12).

Pair i couples tendon i (on +x for i = 1, +y for i = 2) and tendon i+2 opposite it, and
Q_i = T_{i+2} - T_i (CONVENTIONS.md). A push is never commanded: F_di <= 0 is pulled by tendon i,
F_di > 0 by tendon i+2. An optional pretension T_0 is added to both tendons of a pair (Q_i is
unchanged, both stay taut), and a maximum tension caps |F_di| at T_max - T_0, keeping its sign,
so the identity Q_i = T_{i+2} - T_i always holds for the force actually produced.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True)
class Allocation:
    tensions: np.ndarray  # (4,) N, T_1..T_4, all >= 0
    generalized_force: np.ndarray  # (2,) N, the Q the tensions produce
    saturated: np.ndarray  # (2,) bool, the tension limit bound on pair i


def allocate(force: np.ndarray, pretension: float = 0.0,
             tension_max: float = math.inf) -> Allocation:
    """Eq. (12) with optional pretension and tension cap."""
    if np.shape(force) != (2,):
        raise ValueError(f"generalized force must have shape (2,), got {np.shape(force)}")
    f1, f2 = float(force[0]), float(force[1])
    if not (math.isfinite(f1) and math.isfinite(f2)):
        raise ValueError(f"generalized force is not finite: [{f1}, {f2}]")
    if not 0.0 <= pretension < tension_max:
        raise ValueError(f"need 0 <= pretension < tension_max, got {pretension}, {tension_max}")
    limit = tension_max - pretension
    tensions = np.empty(4)
    antagonistic_tensions(f1, f2, pretension, tension_max, tensions)
    return Allocation(tensions=tensions, generalized_force=tensions[2:] - tensions[:2],
                      saturated=np.array([abs(f1) > limit, abs(f2) > limit]))


@njit(cache=True)
def antagonistic_tensions(f1: float, f2: float, pretension: float, tension_max: float,
                          out: np.ndarray) -> None:
    """Eq. (12) into ``out`` (4,): the tensions of ``allocate`` without its checks, for loops
    that have checked their inputs."""
    limit = tension_max - pretension
    p1, p2 = min(max(f1, -limit), limit), min(max(f2, -limit), limit)
    out[0], out[1] = pretension + max(-p1, 0.0), pretension + max(-p2, 0.0)
    out[2], out[3] = pretension + max(p1, 0.0), pretension + max(p2, 0.0)


def generalized_force(tensions: np.ndarray) -> np.ndarray:
    """Q_i = T_{i+2} - T_i for tensions (..., 4)."""
    tensions = np.asarray(tensions, dtype=float)
    return tensions[..., 2:] - tensions[..., :2]
