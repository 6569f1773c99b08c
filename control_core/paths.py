"""Paths as geometry: a start point and a chain of line and arc segments (paper Sec. 3.1, Fig. 5).

A path is parameterised by arc length ``s`` in ``[0, length]`` (metres). Every segment gives the
position, the unit tangent ``T`` and the signed curvature ``kappa`` (1/m, positive where the path
turns counter-clockwise, i.e. from +x toward +y in the base frame). At constant speed ``V`` the
acceleration is ``V**2 * kappa * n`` with ``n`` the left normal of ``T``: ``V**2 / r`` toward the
centre on an arc, zero on a line. Tangent jumps between segments are allowed: they are the
"angular elements" of the paper's compound trajectory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

TWO_PI = 2.0 * math.pi


def _as_point(value: Sequence[float] | np.ndarray, what: str) -> tuple[float, float]:
    array = np.asarray(value, dtype=float)
    if array.shape != (2,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{what} must be a finite [x, y] in metres, got {value!r}")
    return float(array[0]), float(array[1])


def left_normal(tangent: np.ndarray) -> np.ndarray:
    """The tangent turned by +90 deg (rows of an (n, 2) array)."""
    return np.column_stack([-tangent[:, 1], tangent[:, 0]])


@dataclass(frozen=True)
class Line:
    """A straight segment from ``start`` to ``end`` (m)."""

    start: tuple[float, float]
    end: tuple[float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _as_point(self.start, "line start"))
        object.__setattr__(self, "end", _as_point(self.end, "line end"))
        if self.length == 0.0:
            raise ValueError(f"line from {self.start} to {self.end} has zero length")

    @property
    def length(self) -> float:
        return math.hypot(self.end[0] - self.start[0], self.end[1] - self.start[1])

    @property
    def end_point(self) -> np.ndarray:
        return np.array(self.end)

    @property
    def start_tangent(self) -> np.ndarray:
        return (np.array(self.end) - np.array(self.start)) / self.length

    @property
    def end_tangent(self) -> np.ndarray:
        return self.start_tangent

    @property
    def max_curvature(self) -> float:
        return 0.0

    def evaluate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (n, 2), unit tangent (n, 2), curvature (n,) at local arc lengths ``s``."""
        s = np.asarray(s, dtype=float).reshape(-1)
        tangent = np.broadcast_to(self.start_tangent, (s.size, 2)).copy()
        return np.array(self.start) + s[:, None] * tangent, tangent, np.zeros(s.size)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Euclidean distance from each point (n, 2) to the segment."""
        a, u = np.array(self.start), self.start_tangent
        along = np.clip((points - a) @ u, 0.0, self.length)
        return np.linalg.norm(points - (a + along[:, None] * u), axis=1)


@dataclass(frozen=True)
class Arc:
    """A circular arc from ``start`` about ``center`` by the signed ``sweep`` (rad, + = CCW).

    The radius is the distance from the start to the centre; ``|sweep|`` may exceed 2 pi.
    """

    start: tuple[float, float]
    center: tuple[float, float]
    sweep: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _as_point(self.start, "arc start"))
        object.__setattr__(self, "center", _as_point(self.center, "arc centre"))
        if not math.isfinite(self.sweep) or self.sweep == 0.0:
            raise ValueError(f"arc sweep must be a finite non-zero angle, got {self.sweep!r}")
        if self.radius == 0.0:
            raise ValueError(f"arc about {self.center} has zero radius (centre = start point)")

    @property
    def radius(self) -> float:
        return math.hypot(self.start[0] - self.center[0], self.start[1] - self.center[1])

    @property
    def length(self) -> float:
        return self.radius * abs(self.sweep)

    @property
    def _sign(self) -> float:
        return 1.0 if self.sweep > 0.0 else -1.0

    @property
    def _angle0(self) -> float:
        return math.atan2(self.start[1] - self.center[1], self.start[0] - self.center[0])

    @property
    def end_point(self) -> np.ndarray:
        return self.evaluate(np.array([self.length]))[0][0]

    @property
    def start_tangent(self) -> np.ndarray:
        return self.evaluate(np.array([0.0]))[1][0]

    @property
    def end_tangent(self) -> np.ndarray:
        return self.evaluate(np.array([self.length]))[1][0]

    @property
    def max_curvature(self) -> float:
        return 1.0 / self.radius

    def evaluate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (n, 2), unit tangent (n, 2), signed curvature (n,) at local arc length ``s``."""
        s = np.asarray(s, dtype=float).reshape(-1)
        angle = self._angle0 + self._sign * s / self.radius
        radial = np.column_stack([np.cos(angle), np.sin(angle)])
        position = np.array(self.center) + self.radius * radial
        # d(radial)/d(angle) = [-sin, cos]; the sweep sign sets the direction of travel.
        tangent = self._sign * np.column_stack([-radial[:, 1], radial[:, 0]])
        return position, tangent, np.full(s.size, self._sign / self.radius)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Euclidean distance from each point (n, 2) to the arc (not the full circle)."""
        rel = points - np.array(self.center)
        rho = np.linalg.norm(rel, axis=1)
        to_circle = np.abs(rho - self.radius)
        if abs(self.sweep) >= TWO_PI:
            return to_circle
        # Angle travelled from the start to the point's direction, in the sense of travel.
        travelled = np.mod(self._sign * (np.arctan2(rel[:, 1], rel[:, 0]) - self._angle0), TWO_PI)
        ends = np.minimum(np.linalg.norm(points - np.array(self.start), axis=1),
                          np.linalg.norm(points - self.end_point, axis=1))
        return np.where(travelled <= abs(self.sweep), to_circle, ends)


Segment = Line | Arc


@dataclass(frozen=True)
class Path:
    """A start point and a chain of segments, each starting where the previous one ends."""

    start: tuple[float, float]
    segments: tuple[Segment, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _as_point(self.start, "path start"))
        object.__setattr__(self, "segments", tuple(self.segments))
        if not self.segments:
            raise ValueError("a path needs at least one segment (its length would be zero)")
        here = np.array(self.start)
        for index, segment in enumerate(self.segments):
            if not np.allclose(segment.start, here, rtol=0.0, atol=1e-12):
                raise ValueError(f"segment {index} starts at {segment.start}, not at the end "
                                 f"{tuple(here)} of the previous one")
            here = segment.end_point
        lengths = np.array([segment.length for segment in self.segments])
        object.__setattr__(self, "_breaks", np.concatenate([[0.0], np.cumsum(lengths)]))

    @classmethod
    def chain(cls, start: Sequence[float], specs: Sequence[tuple[Any, ...]]) -> "Path":
        """Build from ``("line", end)`` and ``("arc", center, sweep)`` items, chained."""
        here = _as_point(start, "path start")
        segments: list[Segment] = []
        for spec in specs:
            kind = spec[0]
            if kind == "line":
                segment: Segment = Line(here, spec[1])
            elif kind == "arc":
                segment = Arc(here, spec[1], float(spec[2]))
            else:
                raise ValueError(f"unknown segment type {kind!r} (line or arc)")
            segments.append(segment)
            here = _as_point(segment.end_point, "segment end")
        return cls(start, tuple(segments))

    @property
    def length(self) -> float:
        return float(self._breaks[-1])

    @property
    def breaks(self) -> np.ndarray:
        """Arc length at the start of each segment, then the total length (n_segments + 1,)."""
        return self._breaks.copy()

    @property
    def end_point(self) -> np.ndarray:
        return self.segments[-1].end_point

    @property
    def start_point(self) -> np.ndarray:
        return np.array(self.start)

    @property
    def max_curvature(self) -> float:
        return max(segment.max_curvature for segment in self.segments)

    def closure_gap(self) -> float:
        """Distance from the end back to the start (m): zero for a closed path."""
        return float(np.linalg.norm(self.end_point - np.array(self.start)))

    def corners(self) -> list[tuple[float, np.ndarray, np.ndarray]]:
        """``(s, tangent before, tangent after)`` at every interior segment joint."""
        return [(float(self._breaks[i + 1]), self.segments[i].end_tangent,
                 self.segments[i + 1].start_tangent) for i in range(len(self.segments) - 1)]

    def evaluate(self, s: np.ndarray, *, left: bool = False
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (n, 2), tangent (n, 2), curvature (n,) at arc lengths ``s`` (clipped to [0, L]).

        At a joint the segment that starts there is used (``left=False``) or the one that ends
        there (``left=True``): the right and left limits of the tangent at a corner.
        """
        s = np.clip(np.asarray(s, dtype=float).reshape(-1), 0.0, self.length)
        index = np.searchsorted(self._breaks[1:-1], s, side="left" if left else "right")
        position = np.empty((s.size, 2))
        tangent = np.empty((s.size, 2))
        curvature = np.empty(s.size)
        for i, segment in enumerate(self.segments):
            mask = index == i
            if np.any(mask):
                local = np.clip(s[mask] - self._breaks[i], 0.0, segment.length)
                position[mask], tangent[mask], curvature[mask] = segment.evaluate(local)
        return position, tangent, curvature

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance from each point (n, 2) to the nearest point of the path (m)."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        return np.min([segment.distance(points) for segment in self.segments], axis=0)

    def prepend_line_from(self, origin: Sequence[float]) -> "Path":
        """This path with a straight segment from ``origin`` to its start in front."""
        return Path(origin, (Line(origin, self.start),) + self.segments)

