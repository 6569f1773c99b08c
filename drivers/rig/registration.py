"""Point-based registration of the tracker to the base frame: the rigid transform that carries
points measured by the tracker onto the same points' known base-frame coordinates, in the
least-squares sense (Arun et al. 1987 / Kabsch; scipy's ``Rotation.align_vectors`` on the
centred points), and its fiducial registration error (FRE, the RMS residual).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

COLUMNS = ("tracker_x", "tracker_y", "tracker_z", "base_x", "base_y", "base_z")


@dataclass(frozen=True)
class Registration:
    transform: np.ndarray  # 4x4, tracker frame -> base frame, metres
    fre: float  # m, RMS distance of the registered points from their base coordinates
    residuals: np.ndarray  # m, per point

    def toml(self) -> str:
        """The ``[tracker.registration]`` table of a rig file."""
        rows = ",\n            ".join(", ".join(f"{v:.9f}" for v in row)
                                      for row in self.transform[:3, :3])
        translation = ", ".join(f'"{v * 1e3:.4f} mm"' for v in self.transform[:3, 3])
        return (f"[tracker.registration]\n# point-based, FRE {self.fre * 1e3:.3f} mm over "
                f"{len(self.residuals)} points\nrotation = [{rows}]\n"
                f"translation = [{translation}]\n")


def register(tracker_points: np.ndarray, base_points: np.ndarray) -> Registration:
    """The rigid transform with ``base ~ R tracker + t``; needs three or more points that are
    not on one line."""
    tracker_points = np.asarray(tracker_points, dtype=float)
    base_points = np.asarray(base_points, dtype=float)
    if tracker_points.shape != base_points.shape or tracker_points.ndim != 2 \
            or tracker_points.shape[1] != 3:
        raise ValueError(f"need two (n, 3) arrays of the same points, got "
                         f"{tracker_points.shape} and {base_points.shape}")
    if not (np.all(np.isfinite(tracker_points)) and np.all(np.isfinite(base_points))):
        raise ValueError("a registration point is not finite")
    if len(tracker_points) < 3:
        raise ValueError(f"a registration needs at least 3 points, got {len(tracker_points)}")
    tracker_centre, base_centre = tracker_points.mean(axis=0), base_points.mean(axis=0)
    spread = np.linalg.svd(base_points - base_centre, compute_uv=False)
    if spread[1] < 1e-3 * spread[0] or spread[1] < 1e-6:
        raise ValueError("the registration points lie on one line (or on one point): the "
                         "rotation about that line is not determined")
    _check_metres(tracker_points, base_points)
    rotation, _ = Rotation.align_vectors(base_points - base_centre,
                                         tracker_points - tracker_centre)
    matrix = rotation.as_matrix()
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = matrix, base_centre - matrix @ tracker_centre
    residuals = np.linalg.norm(tracker_points @ matrix.T + transform[:3, 3] - base_points, axis=1)
    return Registration(transform, float(np.sqrt(np.mean(residuals ** 2))), residuals)


MAX_COORDINATE = 10.0  # m: beyond any tracker's volume (a Polaris Vega reaches about 3 m)


def _check_metres(tracker_points: np.ndarray, base_points: np.ndarray) -> None:
    """The points are in metres, in both frames: a rigid transform keeps the distances between
    them, so a set in millimetres shows as a scale of 1000, or as coordinates no tracker
    reaches."""
    for name, points in (("tracker", tracker_points), ("base", base_points)):
        largest = float(np.max(np.abs(points)))
        if largest > MAX_COORDINATE:
            raise ValueError(f"a {name} coordinate is {largest:g} m, beyond any tracker's "
                             "volume: the points must be in metres (millimetres?)")
    pairs = np.triu_indices(len(base_points), k=1)
    tracker_distances = np.linalg.norm(tracker_points[pairs[0]] - tracker_points[pairs[1]], axis=1)
    base_distances = np.linalg.norm(base_points[pairs[0]] - base_points[pairs[1]], axis=1)
    scale = float(np.sum(tracker_distances) / np.sum(base_distances))
    if not 0.5 < scale < 2.0:  # a unit, not noise or a point out of place (the FRE shows those)
        raise ValueError(f"the tracker's points are {scale:.4g} times as far apart as the base "
                         "points: a rigid transform keeps distances, so the two sets are not "
                         "the same points in the same unit (one in millimetres?)")


def read_points(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A CSV with the header ``tracker_x,tracker_y,tracker_z,base_x,base_y,base_z`` (metres),
    one point per row."""
    with open(path, newline="", encoding="utf-8") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None or tuple(name.strip() for name in header) != COLUMNS:
            raise ValueError(f"{path}: the header must be {','.join(COLUMNS)}, got {header}")
        rows = []
        for number, row in enumerate(reader, start=2):
            if not row:
                continue
            try:
                values = [float(value) for value in row]
            except ValueError:
                raise ValueError(f"{path}: row {number}: not numbers: {row}") from None
            if len(values) != len(COLUMNS):
                raise ValueError(f"{path}: row {number}: {len(values)} values, 6 expected")
            rows.append(values)
    points = np.array(rows, dtype=float).reshape(-1, 6)
    return points[:, :3], points[:, 3:]
