"""The plant's own arm in a run log: extra ``tdcr-run/1`` columns (CONVENTIONS.md lets further
columns follow ``u4``; a reader that does not know them keeps them as extras).

``shape{k}_x, shape{k}_y, shape{k}_z`` (m, base frame), k = 0 .. K-1: the points of the plant's
own backbone from the base disk's centre along the disks to the arc end, then the tip (the
MuJoCo plant: its n + 1 disks and its tip site). Where the plant is not the CC curve of q, this
is the arm the run really had. A row without them (all three empty for every k) has no shape
of its own: at most ``SHAPE_RATE`` rows a second carry one, so that a 1 kHz run's file stays
small. A log without these columns is one whose arm is the CC curve of q (every log before
them, and every run on the simulator).

Values are rounded to 0.1 um (``DECIMALS``): shorter text, five times finer than the encoder.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

SHAPE_RATE = 60.0  # Hz, the most rows a second that carry the shape (the console's rate)
DECIMALS = 7  # m: 0.1 um
_NAME = re.compile(r"shape(\d+)_([xyz])")


def shape_columns(t: np.ndarray, shape: np.ndarray) -> dict[str, np.ndarray]:
    """The columns of ``shape`` (rows, K, 3), one row per log row at times ``t``; rows closer
    than 1 / SHAPE_RATE to the last one kept are left empty."""
    shape = np.asarray(shape, dtype=float)
    if shape.ndim != 3 or shape.shape[0] != len(t) or shape.shape[2] != 3:
        raise ValueError(f"a shape needs (rows, points, 3) values, one row per log row "
                         f"({len(t)}), got {shape.shape}")
    ticks = np.floor(np.asarray(t) * SHAPE_RATE + 1e-6)  # (+1e-6: k / 60 * 60 may be k - ulp)
    kept = np.r_[True, ticks[1:] != ticks[:-1]] if len(t) else np.zeros(0, dtype=bool)
    values = np.where(kept[:, None, None], np.round(shape, DECIMALS), np.nan)
    return {f"shape{k}_{axis}": values[:, k, i]
            for k in range(shape.shape[1]) for i, axis in enumerate("xyz")}


def split_shape(extras: dict[str, np.ndarray], source: str | Path
                ) -> tuple[np.ndarray | None, dict[str, np.ndarray]]:
    """From a run's extra columns: its shape (rows, K, 3), NaN in rows without one, or None
    (the arm is the CC curve of q); and the other extras. A broken set of shape columns is
    refused with a ``ValueError`` naming ``source`` and the column or row."""
    found = {name: _NAME.fullmatch(name) for name in extras}
    found = {name: match for name, match in found.items() if match}
    rest = {name: values for name, values in extras.items() if name not in found}
    if not found:
        return None, rest
    points = 1 + max(int(match.group(1)) for match in found.values())
    missing = [f"shape{k}_{axis}" for k in range(points) for axis in "xyz"
               if f"shape{k}_{axis}" not in found]
    if missing:
        raise ValueError(f"{source}: column {missing[0]} is missing (the shape columns go "
                         f"shape0_x .. shape{points - 1}_z, x, y and z for every point)")
    shape = np.stack([np.column_stack([extras[f"shape{k}_{axis}"] for axis in "xyz"])
                      for k in range(points)], axis=1)
    empty = np.isnan(shape).reshape(len(shape), -1)
    partial = np.flatnonzero(empty.any(axis=1) & ~empty.all(axis=1))
    if partial.size:
        raise ValueError(f"{source}: data row {partial[0] + 1} has part of a shape (its shape "
                         "columns are all given or all empty)")
    return shape, rest


def shape_sidecar(points: int) -> str:
    """What a log's sidecar says of its shape columns (key ``shape``)."""
    return (f"the plant's own backbone: {points - 1} disks, then the tip (columns "
            "shape{k}_x/y/z, app/records/shape_columns.py)")


def shape_column_names(points: int) -> tuple[str, ...]:
    """The columns of a shape of ``points`` points, in ``shape_columns``' order."""
    return tuple(f"shape{k}_{axis}" for k in range(points) for axis in "xyz")


class ShapeRows:
    """A live recorder's shape columns, one row at a time, thinned as ``shape_columns`` thins
    a whole log: a row carries the shape only where ``t`` reaches the next 1 / SHAPE_RATE
    tick, the others are empty."""

    def __init__(self, points: int) -> None:
        self.names = shape_column_names(points)
        self._empty = np.full(3 * points, np.nan)
        self._tick: float | None = None

    def row(self, t: float, shape: np.ndarray | None) -> np.ndarray:
        """The columns of this row; ``shape`` (points, 3 or more): the points' positions first
        (None: a frame without one, an empty row)."""
        tick = np.floor(t * SHAPE_RATE + 1e-6)
        if shape is None or tick == self._tick:
            return self._empty
        self._tick = tick
        return np.round(np.asarray(shape, dtype=float)[:, :3], DECIMALS).ravel()
