"""Trajectory files (``assets/trajectories/*.toml`` or a user's): their schema, reading, and
``load_trajectory``, which builds the timed trajectory a file describes (smoothed if it asks).

Apart from :mod:`.trajectories` so that both it and :mod:`.smoothing` sit below the loader:
the loader needs the smoother, the smoother builds on ``Trajectory``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from .config import (ConfigError, Field, assets_dir, check_sections, positive, read_section,
                     read_toml, resolve)
from .paths import Arc, Line, Path, Segment
from .robot import Robot
from .smoothing import SmoothTrajectory
from .trajectories import CLOSURE_TOL_M, PathTrajectory, Trajectory, check_workspace


# ----------------------------------------------------------------------------- file schema

TRAJECTORY_SCHEMA = {
    "name": Field(kind="str"),
    "description": Field(kind="str", default=""),
    "period": positive("time", hi=3600.0,
                       doc="time for one pass of the path (the paper's tracking time)"),
    "cycles": Field(kind="int", lo=1, hi=10000, doc="number of passes of the path"),
    "lead_in": Field("time", lo=0.0, hi=3600.0,
                     doc="time of the straight line from [0, 0] to the path start"),
    "smooth": Field(kind="bool", default=False, doc="pass the reference through the FIR smoother"),
    "smoothing": positive("time", kind="vector", length=3, hi=10.0, default=(0.3, 0.15, 0.075),
                          doc="FIR window lengths T1 >= T2 >= T3"),
}
PATH_SCHEMA = {
    "start": Field("length", kind="vector", length=2, lo=-1.0, hi=1.0, doc="first point [x, y]"),
}
PATH_KEYS = ("segments", "start")
SEGMENT_TYPES = ("arc", "line")
SEGMENT_SCHEMAS = {
    "line": {
        "type": Field(kind="str", choices=SEGMENT_TYPES),
        "to": Field("length", kind="vector", length=2, lo=-1.0, hi=1.0, doc="end point [x, y]"),
    },
    "arc": {
        "type": Field(kind="str", choices=SEGMENT_TYPES),
        "center": Field("length", kind="vector", length=2, lo=-1.0, hi=1.0, doc="centre [x, y]"),
        "sweep": Field("angle", lo=-20.0 * math.pi, hi=20.0 * math.pi,
                       doc="signed sweep angle, positive counter-clockwise"),
    },
}
MIN_SEGMENT_M = 1e-6  # shorter lines, and arcs of smaller radius, are treated as zero


@dataclass(frozen=True)
class TrajectorySpec:
    """The validated contents of a trajectory file (SI units)."""

    name: str
    description: str
    path: Path
    period: float
    cycles: int
    lead_in: float
    smooth: bool
    smoothing: tuple[float, float, float]
    source: str


def _read_path(data: Any, *, source: str) -> Path:
    if not isinstance(data, dict):
        raise ConfigError(source, "path", f"expected a table, got {type(data).__name__}")
    unknown = sorted(set(data) - set(PATH_KEYS))
    if unknown:
        raise ConfigError(source, f"path.{unknown[0]}",
                          f"unknown key (known keys: {', '.join(PATH_KEYS)})")
    start = read_section({k: v for k, v in data.items() if k != "segments"}, PATH_SCHEMA,
                         source=source, section="path")["start"]
    raw_segments = data.get("segments")
    if raw_segments is None:
        raise ConfigError(source, "path.segments", "missing: give [[path.segments]] tables")
    if not isinstance(raw_segments, list):
        raise ConfigError(source, "path.segments", "expected an array of tables [[path.segments]]")
    if not raw_segments:
        raise ConfigError(source, "path.segments", "the path has zero length: give at least one "
                                                    "line or arc segment")
    here = np.array(start)
    segments: list[Segment] = []
    for index, raw in enumerate(raw_segments):
        section = f"path.segments[{index}]"
        if not isinstance(raw, dict):
            raise ConfigError(source, section, "expected a table")
        kind = raw.get("type")
        if kind not in SEGMENT_SCHEMAS:
            raise ConfigError(source, f"{section}.type",
                              f"expected one of {', '.join(SEGMENT_TYPES)}, got {kind!r}")
        values = read_section(raw, SEGMENT_SCHEMAS[kind], source=source, section=section)
        if kind == "line":
            end = np.array(values["to"])
            if np.linalg.norm(end - here) < MIN_SEGMENT_M:
                raise ConfigError(source, f"{section}.to", "line has zero length (its end is the "
                                  f"current point {tuple(np.round(here * 1e3, 6))} mm)")
            segment: Segment = Line(tuple(here), tuple(end))
        else:
            center = np.array(values["center"])
            if np.linalg.norm(center - here) < MIN_SEGMENT_M:
                raise ConfigError(source, f"{section}.center", "arc has zero radius (the centre is "
                                  f"the current point {tuple(np.round(here * 1e3, 6))} mm)")
            if values["sweep"] == 0.0:
                raise ConfigError(source, f"{section}.sweep", "arc sweep must not be zero")
            segment = Arc(tuple(here), tuple(center), values["sweep"])
        segments.append(segment)
        here = segment.end_point
    return Path(start, tuple(segments))


def read_trajectory_spec(name_or_path: str | os.PathLike[str]) -> TrajectorySpec:
    """Read and validate a trajectory file; errors are :class:`ConfigError` naming file and key."""
    file = resolve(name_or_path, "trajectories")
    source = str(file)
    data = read_toml(file)
    check_sections(data, allowed=("trajectory", "path"), required=("trajectory", "path"),
                   source=source)
    values = read_section(data["trajectory"], TRAJECTORY_SCHEMA, source=source,
                          section="trajectory")
    windows = tuple(values["smoothing"])
    if not windows[0] >= windows[1] >= windows[2]:
        raise ConfigError(source, "trajectory.smoothing",
                          f"windows must satisfy T1 >= T2 >= T3, got {windows} s")
    path = _read_path(data["path"], source=source)
    start = path.start_point
    if values["lead_in"] == 0.0 and np.any(start != 0.0):
        raise ConfigError(source, "trajectory.lead_in", "0 s would make the reference jump from "
                          f"[0, 0] to the path start {tuple(start * 1e3)} mm")
    if values["cycles"] > 1 and path.closure_gap() > CLOSURE_TOL_M:
        raise ConfigError(source, "path.segments", f"the path ends {path.closure_gap() * 1e3:.3f} "
                          f"mm from its start; cycles = {values['cycles']} needs a closed path")
    return TrajectorySpec(name=values["name"], description=values["description"], path=path,
                          period=values["period"], cycles=values["cycles"],
                          lead_in=values["lead_in"], smooth=values["smooth"],
                          smoothing=windows, source=source)


def _override(value: float | int | None, name: str, *, integer: bool = False,
              allow_zero: bool = False) -> float | int | None:
    if value is None:
        return None
    if integer:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} override must be an integer >= 1, got {value!r}")
        return int(value)
    value = float(value)
    if not math.isfinite(value) or value < 0.0 or (value == 0.0 and not allow_zero):
        raise ValueError(f"{name} override must be a {'non-negative' if allow_zero else 'positive'}"
                         f" finite time in s, got {value!r}")
    return value


def bundled_trajectories() -> tuple[str, ...]:
    """The names of the trajectory files in ``assets/trajectories`` (what a console may name)."""
    return tuple(sorted(path.stem for path in (assets_dir() / "trajectories").glob("*.toml")))


def load_trajectory(name_or_path: str | os.PathLike[str], robot: Robot | None = None, *,
                    period: float | None = None, cycles: int | None = None,
                    smooth: bool | None = None, lead_in: float | None = None) -> Trajectory:
    """Load a bundled (``"circle"``, ``"compound"``) or user trajectory file.

    ``period`` (s), ``cycles``, ``smooth`` and ``lead_in`` (s) override the file's keys (the paper's
    Exp. D1-D3 use periods 20, 10, 6 s and keep the lead-in times). When ``robot`` is given the
    trajectory is checked to stay inside its reachable workspace before it is returned
    ("every trajectory checks that it stays inside the reachable workspace ... before it starts").
    """
    spec = read_trajectory_spec(name_or_path)
    period = _override(period, "period")
    cycles = _override(cycles, "cycles", integer=True)
    lead_in = _override(lead_in, "lead_in", allow_zero=True)
    if smooth is not None and not isinstance(smooth, bool):
        raise ValueError(f"smooth override must be True or False, got {smooth!r}")
    trajectory: Trajectory = PathTrajectory(
        spec.path, period=spec.period if period is None else period,
        cycles=spec.cycles if cycles is None else cycles,
        lead_in=spec.lead_in if lead_in is None else lead_in, name=spec.name)
    if spec.smooth if smooth is None else smooth:
        try:
            trajectory = SmoothTrajectory(trajectory, spec.smoothing)
        except ValueError as exc:
            raise ConfigError(spec.source, "trajectory.smoothing", str(exc)) from None
    if robot is not None:
        check_workspace(robot, trajectory)
    return trajectory
