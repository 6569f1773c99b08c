"""``tip_offset``: the arm's tip sits a constant vector from the end of its constant-curvature arc.

Everything of the effect is here (``control_core.effects.base.Effect``): the simulated world
and a declared model add d to the CC tip; the residual analysis fits d in closed form and
checks that it is one vector over the whole path; the correction layer moves the tracker and the
reference into the arc's frame; the report plots the residual against the bend direction.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from scipy import stats

from control_core.config import Field

from .base import (Array, CorrectionTerm, Definition, Effect, Evidence, Fit, Parameter,
                   Signals)

PHYSICS = (
    "The arm's tip sits a constant vector d (base frame, m) from the end of the "
    "constant-curvature arc of its tendon lengths: a shape one arc cannot take (a backbone "
    "that sags most near its base under its own weight and the end effector's, a kink at a "
    "joint), or a tracker whose registration to the base is off by d. The encoders and the "
    "tracker give the same data for both, so the name is the measurement's, not a cause's; the "
    "dynamics are the CC model's. A tracked tip p then reads p(q) + d at every q: the "
    "kinematic residual is the same vector in every bend direction and over the whole run.")

# each component: beyond +-20 mm the tracker is not registered to the base at all
BOUNDS = (-0.02, 0.02)
# below an optical tracker's own stated accuracy (NDI Polaris: 0.25 mm RMS) an offset is the
# tracker's calibration as much as the arm's shape
MIN_SIZE = 0.25e-3
SHARE = 0.2  # a part's offset may differ from the rest's by 20 % of |d|


def offset(effects: Any) -> Array:
    return np.array((effects.tip_offset_x, effects.tip_offset_y))


def tip_shift(effects: Any, q: Array, robot: Any = None) -> Array:
    """The tip's displacement from the CC arc's end: d, whatever q."""
    return offset(effects)


def fitted(effects: Any, x: Array) -> dict[str, float]:
    """The model's offset with x (m, base frame) added to it."""
    return {"tip_offset_x": effects.tip_offset_x + float(x[0]),
            "tip_offset_y": effects.tip_offset_y + float(x[1])}


def solve(residuals: Sequence[Array]) -> Array:
    """The least-squares d: the kinematic residual is e(d) = e(0) - d exactly (every predicted
    tip moves by d), so d is the mean of e(0) over the rows with a sample, within ``BOUNDS``."""
    total, count = np.zeros(2), 0
    for e in residuals:
        e = e[np.isfinite(e).all(axis=1)]
        total, count = total + e.sum(axis=0), count + len(e)
    return np.clip(total / max(count, 1), *BOUNDS)


def _mean_variance(x: Array) -> float:
    """Newey-West variance of the mean of a series (the lags of the Diebold-Mariano test)."""
    n = x.size
    centred = x - x.mean()
    lags = int(math.floor(4.0 * (n / 100.0) ** (2.0 / 9.0)))
    variance = float(centred @ centred) / n
    for lag in range(1, min(lags, n - 1) + 1):
        variance += 2.0 * (1.0 - lag / (lags + 1.0)) * float(centred[lag:] @ centred[:-lag]) / n
    return max(variance, 0.0) / n


def _parts(runs: Sequence[Any], blocks: list[list[Array]]) -> dict[str, list]:
    """Per split, per part, per run the rows of the part: bend-direction sectors and time."""
    sectors = []
    for k, name in enumerate(("+x", "+y", "-x", "-y")):
        masks = []
        for run in runs:
            phi = np.arctan2(-run.q[:, 1], -run.q[:, 0])
            masks.append(np.abs(np.angle(np.exp(1j * (phi - k * math.pi / 2)))) < math.pi / 4)
        sectors.append((name, masks))
    times = [(f"block {k + 1}", masks) for k, masks in enumerate(blocks)]
    return {"bend direction": sectors, "time": times}


def check(evidence: Evidence, x: Any) -> Definition:
    """One vector: the mean kinematic residual of each part of the path (four bend-direction
    sectors, phi = atan2(-q2, -q1) centred on +-x, +-y; and the time blocks) against the offset
    of the rest of the run. It fails where a part differs significantly (z test of the
    difference of the two means with Newey-West variances, Bonferroni over parts and
    components) and by more than ``max(0.25 mm, 20 % of |d|)`` (the tracker's stated accuracy,
    or the 20 % within which a parameter is taken as right)."""
    x = np.asarray(x, dtype=float)
    e = evidence.residual("kinematic")
    tolerance = max(MIN_SIZE, SHARE * float(np.hypot(*x)))
    tests, found = [], {}
    for split, parts in _parts(evidence.runs, evidence.blocks).items():
        for name, masks in parts:
            inside = np.vstack([r[m] for r, m in zip(e, masks)])
            outside = np.vstack([r[~m] for r, m in zip(e, masks)])
            inside = inside[np.all(np.isfinite(inside), axis=1)]
            outside = outside[np.all(np.isfinite(outside), axis=1)]
            if inside.shape[0] < 30 or outside.shape[0] < 30:
                continue
            diff = inside.mean(axis=0) - outside.mean(axis=0)
            se = np.sqrt([_mean_variance(inside[:, j]) + _mean_variance(outside[:, j])
                          for j in range(2)])
            p = 2.0 * stats.norm.sf(np.abs(diff) / np.maximum(se, 1e-300))
            tests.append((split, name, diff, p))
            found[f"{split}: {name}"] = [float(v) for v in inside.mean(axis=0)]
    count = 2 * max(len(tests), 1)
    failing = [(split, name, diff) for split, name, diff, p in tests
               if np.any((p < evidence.alpha / count) & (np.abs(diff) > tolerance))]
    if not failing:
        return Definition("tip_offset", True, "the same vector in every part of the path",
                          "the same vector in every bend direction and time block", found)
    split, name, diff = max(failing, key=lambda f: float(np.hypot(*f[2])))
    return Definition(
        "tip_offset", False, "the same vector in every part of the path",
        f"not a constant offset: in the {split} part {name} it differs from the rest of the "
        f"run's by ({diff[0] * 1e3:.2f}, {diff[1] * 1e3:.2f}) mm (significant, and beyond "
        f"{tolerance * 1e3:.2f} mm)", found)


class ArcFrame(CorrectionTerm):
    """The law's model is the arc, so it works in the arc's frame: the tracker sample and the
    reference are both moved by -d, and the outer loop's IK then asks for the q whose arc ends
    at p - d, where the arm's tip is p (without it a proportional outer loop leaves
    d / (1 + k_p) of it). This takes the tracker as the truth; were the offset the tracker's
    registration instead, the tracker sample alone would need moving (the data cannot tell
    them apart)."""

    moves_frame = True

    def __init__(self, effects: Any) -> None:
        self.d = offset(effects)

    def to_model_frame(self, tip: Array | None, p: Array) -> tuple[Array | None, Array]:
        if tip is not None:
            tip = np.asarray(tip, dtype=float) - self.d
        return tip, p - self.d


def regressor(run: Any, signals: Signals) -> tuple[Array, str]:
    """The bend direction: a constant offset is flat against it in both components."""
    phi = np.arctan2(-run.q[:, 1], -run.q[:, 0])
    return np.column_stack([phi, phi]), "bend direction phi = atan2(-q2, -q1) (rad)"


_LENGTH = Field("length", lo=-0.05, hi=0.05, default=0.0)

EFFECT = Effect(
    name="tip_offset", physics=PHYSICS,
    parameters=(Parameter("tip_offset_x", "x", _LENGTH), Parameter("tip_offset_y", "y", _LENGTH)),
    compiled=False, refusal="the plant has a tip offset", tip_shift=tip_shift,
    fit=Fit("offset_m", "kinematic", BOUNDS, fitted, MIN_SIZE,
            size=lambda x: float(np.hypot(x[0], x[1])), pin_low=True,
            components=("offset_x_m", "offset_y_m"), solve=solve),
    check=check, correction=ArcFrame, regressor=regressor)
