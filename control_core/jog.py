"""Operator jog: a bounded, rate-limited offset of the tip reference while a trajectory runs.

The offset stays inside a disc of radius ``max_offset_m`` about the reference (so a workspace
check with ``margin_m = max_offset_m`` covers it, see ``trajectories.check_workspace``) and moves
toward the operator's target at no more than ``max_rate_m_s``, so the reference the controller
sees never jumps in position. The jogged reference itself is ``cycle.live_reference``'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numba import njit



def _finite_positive(value: float, name: str, unit: str) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be a positive finite value in {unit}, got {value!r}")
    return value


@dataclass(frozen=True)
class JogTarget:
    """What :meth:`Jog.set_target` accepted: ``target`` is ``requested`` clipped to the disc."""

    requested: np.ndarray
    target: np.ndarray
    clipped: bool


class Jog:
    """A tip offset (m) bounded by ``max_offset_m`` and moved at no more than ``max_rate_m_s``."""

    def __init__(self, max_offset_m: float, max_rate_m_s: float) -> None:
        self.max_offset_m = _finite_positive(max_offset_m, "max_offset_m", "m")
        self.max_rate_m_s = _finite_positive(max_rate_m_s, "max_rate_m_s", "m/s")
        # row 0: the offset applied now, row 1: the (clipped) target; one array, advanced in
        # place by ``jog_step`` (a cycle of ``cycle.live_reference``, the live core's both paths)
        self.state = np.zeros((2, 2))

    @property
    def offset(self) -> np.ndarray:
        """The offset applied now (m)."""
        return self.state[0].copy()

    @property
    def target(self) -> np.ndarray:
        """The (clipped) offset being moved to (m)."""
        return self.state[1].copy()

    def set_target(self, offset: Sequence[float] | np.ndarray) -> JogTarget:
        """Aim at ``offset`` [dx, dy] (m), clipped radially to the disc; the clip is reported."""
        requested = np.array(offset, dtype=float)
        if requested.shape != (2,):
            raise ValueError(f"jog target must be an offset [dx, dy] in m, got shape "
                             f"{requested.shape}")
        if not np.all(np.isfinite(requested)):
            raise ValueError(f"jog target must be finite, got {requested.tolist()} (NaN or inf)")
        norm = float(np.linalg.norm(requested))
        clipped = norm > self.max_offset_m
        target = requested * (self.max_offset_m / norm) if clipped else requested.copy()
        self.state[1] = target
        return JogTarget(requested=requested, target=target.copy(), clipped=clipped)


@njit(cache=True)
def jog_step(state: np.ndarray, max_rate: float, dt: float, velocity: np.ndarray) -> None:
    """Advance a jog's state (2, 2) [offset, target] by ``dt`` s, in place: the offset moves
    along the straight line to the target by at most ``max_rate * dt``; both ends lie in the
    disc, so every intermediate offset does too (the disc is convex). The mean velocity over
    the step into ``velocity`` (2,)."""
    x, y = state[0, 0], state[0, 1]
    gx, gy = state[1, 0] - x, state[1, 1] - y
    distance = math.sqrt(gx * gx + gy * gy)
    reach = max_rate * dt
    if distance <= reach:
        state[0, 0], state[0, 1] = state[1, 0], state[1, 1]
    else:
        state[0, 0], state[0, 1] = x + gx * (reach / distance), y + gy * (reach / distance)
    velocity[0], velocity[1] = (state[0, 0] - x) / dt, (state[0, 1] - y) / dt
