"""Timed reference trajectories for the tip and the workspace check (their files: :mod:`.trajectory_files`).

The paper's timing (Sec. 3.1, 3.4): the tip leaves the straight configuration ``p = [0, 0]`` on a
straight "initial straight line from the center to the target trajectory" at constant speed over
``lead_in`` seconds (3 s for the circle, 1 s for the compound path, kept at every speed), then
runs ``cycles`` passes of the path at the constant speed ``path length / period`` (the "tracking
time" 20 s of Exp. D1 gives 21.99 mm/s on the circle and 20.77 mm/s on the compound path; D2 and
D3 use 10 s and 6 s). Before ``t = 0`` and after the end the reference holds still. The velocity
jumps at the lead-in start, at corners and at the end are the paper's; :mod:`.smoothing` removes
them (Sec. 3.5 names jerk-free planning as the missing piece).

Every trajectory is a :class:`Trajectory`: ``duration`` and ``sample(t) -> Reference`` (SI units,
base frame, tip ``p = [x, y]``, CONVENTIONS.md), plus the vectorised ``sample_many``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .inverse_kinematics import WorkspaceError, inverse_kinematics, outside_workspace
from .paths import Path, left_normal
from .robot import Robot

CENTRE = (0.0, 0.0)  # the straight configuration: every lead-in starts here (Sec. 3.4)
CLOSURE_TOL_M = 1e-6  # a path repeated over cycles must end within 1 um of its start


@dataclass(frozen=True)
class Reference:
    """Desired tip position ``p`` (m), velocity ``v`` (m/s), acceleration ``a`` (m/s^2), each (2,).

    Base frame, SI units (CONVENTIONS.md); the arrays are read-only copies.
    """

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray

    def __post_init__(self) -> None:
        for name in ("p", "v", "a"):
            value = np.array(getattr(self, name), dtype=float)  # a private, read-only copy
            if value.shape != (2,):
                raise ValueError(f"Reference.{name} must have shape (2,), got {value.shape}")
            value.flags.writeable = False
            object.__setattr__(self, name, value)


def as_times(times: Sequence[float] | np.ndarray | float) -> np.ndarray:
    """Sample times as a flat float array; NaN and inf are rejected."""
    t = np.asarray(times, dtype=float).reshape(-1)
    if not np.all(np.isfinite(t)):
        raise ValueError("sample times must be finite (got NaN or inf)")
    return t


class Trajectory(ABC):
    """The interface the controller uses: ``duration`` and ``sample(t)``."""

    name: str = "trajectory"

    @property
    @abstractmethod
    def duration(self) -> float:
        """Time (s) after which the reference holds still at :attr:`end_point`."""

    @abstractmethod
    def sample_many(self, times: Sequence[float] | np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(P, V, A)``, each (n, 2), at the given times (s)."""

    @abstractmethod
    def velocity_jumps(self) -> list[tuple[float, np.ndarray]]:
        """``(t, v(t+) - v(t-))`` at every velocity discontinuity (empty when v is continuous)."""

    @property
    @abstractmethod
    def max_acceleration(self) -> float:
        """Bound (m/s^2) of |a| between velocity jumps (Dirac impulses at the jumps excluded)."""

    @property
    @abstractmethod
    def max_speed(self) -> float:
        """Largest |v| (m/s): a Lipschitz constant of p(t)."""

    def sample(self, t: float) -> Reference:
        """The reference at time ``t`` (s); holds still before 0 and after :attr:`duration`."""
        P, V, A = self.sample_many(np.array([t], dtype=float))
        return Reference(P[0], V[0], A[0])

    @property
    def start_point(self) -> np.ndarray:
        return self.sample_many([0.0])[0][0]

    @property
    def end_point(self) -> np.ndarray:
        return self.sample_many([self.duration])[0][0]

    def distance_to_path(self, points: np.ndarray) -> np.ndarray:
        """Distance (m) from each point (n, 2) to the geometric path the reference traces.

        Generic fallback: nearest of dense samples (spacing <= 0.5 ms * max_speed).
        """
        from scipy.spatial import cKDTree

        step = 5e-4
        times = np.append(np.arange(0.0, self.duration, step), self.duration)
        return cKDTree(self.sample_many(times)[0]).query(np.asarray(points, dtype=float))[0]


class PathTrajectory(Trajectory):
    """Straight lead-in from [0, 0], then ``cycles`` passes of ``path`` at constant speed.

    On the path ``v = V T(s)`` and ``a = V**2 kappa(s) n(s)`` with ``V = path.length / period``:
    the centripetal ``V**2 / r`` on arcs, zero on lines. At a joint the sample is right-continuous
    (the segment that starts there).
    """

    def __init__(self, path: Path, *, period: float, cycles: int = 1, lead_in: float = 0.0,
                 name: str = "path") -> None:
        if not (math.isfinite(period) and period > 0.0):
            raise ValueError(f"period must be a positive time in s, got {period!r}")
        if isinstance(cycles, bool) or not isinstance(cycles, (int, np.integer)) or cycles < 1:
            raise ValueError(f"cycles must be an integer >= 1, got {cycles!r}")
        if not (math.isfinite(lead_in) and lead_in >= 0.0):
            raise ValueError(f"lead_in must be a time >= 0 s, got {lead_in!r}")
        start = path.start_point
        if lead_in == 0.0 and np.any(start != 0.0):
            raise ValueError("lead_in = 0 s would make the reference jump from [0, 0] to the path "
                             f"start {tuple(start)} m")
        if cycles > 1 and path.closure_gap() > CLOSURE_TOL_M:
            raise ValueError(f"the path ends {path.closure_gap() * 1e3:.3f} mm from its start: "
                             f"only a closed path can be repeated over cycles = {cycles}")
        self.path = path
        self.period = float(period)
        self.cycles = int(cycles)
        self.lead_in = float(lead_in)
        self.name = name
        # The lead-in is a straight line from the centre, run at constant velocity.
        self.lead_in_velocity = start / self.lead_in if self.lead_in > 0.0 else np.zeros(2)
        self.lead_in_velocity.flags.writeable = False

    @property
    def speed(self) -> float:
        """Path speed V = length / period (m/s)."""
        return self.path.length / self.period

    @property
    def duration(self) -> float:
        return self.lead_in + self.cycles * self.period

    @property
    def max_speed(self) -> float:
        return max(self.speed, float(np.linalg.norm(self.lead_in_velocity)))

    @property
    def max_acceleration(self) -> float:
        return self.speed ** 2 * self.path.max_curvature

    @property
    def geometry(self) -> Path:
        """The traced path including the lead-in line (when it has a length)."""
        if self.lead_in > 0.0 and np.any(self.path.start_point != 0.0):
            return self.path.prepend_line_from(CENTRE)
        return self.path

    def distance_to_path(self, points: np.ndarray) -> np.ndarray:
        return self.geometry.distance(points)

    def sample_many(self, times: Sequence[float] | np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._evaluate(as_times(times), left=False)

    def sample_left(self, times: Sequence[float] | np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Left limits ``(P, V, A)`` (t -> t-); they differ from :meth:`sample_many` at jumps."""
        return self._evaluate(as_times(times), left=True)

    def _evaluate(self, t: np.ndarray, *, left: bool
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = t.size
        P, V, A = np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2))
        T0, end = self.lead_in, self.duration
        # Half-open phase intervals, closed on the right for left limits.
        if left:
            before, lead, on_path = t <= 0.0, (t > 0.0) & (t <= T0), (t > T0) & (t <= end)
        else:
            before, lead, on_path = t < 0.0, (t >= 0.0) & (t < T0), (t >= T0) & (t < end)
        after = ~(before | lead | on_path)
        P[before] = CENTRE if T0 > 0.0 else self.path.start_point
        P[lead] = t[lead, None] * self.lead_in_velocity
        V[lead] = self.lead_in_velocity
        if np.any(on_path):
            tau = np.mod(t[on_path] - T0, self.period)
            if left:  # the instant a pass ends belongs to that pass, not to the next one
                tau = np.where(tau == 0.0, self.period, tau)
            s = tau * self.speed
            position, tangent, curvature = self.path.evaluate(s, left=left)
            P[on_path] = position
            V[on_path] = self.speed * tangent
            A[on_path] = (self.speed ** 2 * curvature)[:, None] * left_normal(tangent)
        P[after] = self.path.end_point
        return P, V, A

    def velocity_jumps(self) -> list[tuple[float, np.ndarray]]:
        """Jumps from the geometry (exact, no sampling): lead-in start and end, corners, end."""
        V = self.speed
        first, last = self.path.segments[0].start_tangent, self.path.segments[-1].end_tangent
        jumps: list[tuple[float, np.ndarray]] = []
        if self.lead_in > 0.0:
            jumps.append((0.0, self.lead_in_velocity.copy()))
        jumps.append((self.lead_in, V * first - self.lead_in_velocity))
        for k in range(self.cycles):
            t_pass = self.lead_in + k * self.period
            if k > 0:  # the join between passes is a corner too
                jumps.append((t_pass, V * (first - last)))
            for s, before, after in self.path.corners():
                jumps.append((t_pass + s / V, V * (after - before)))
        jumps.append((self.duration, -V * last))
        # Smooth joins (a closed circle's pass boundary, a lead-in in line with the path at the
        # path speed) give zero jumps up to round-off: they are not discontinuities.
        return [(t, dv) for t, dv in jumps if np.linalg.norm(dv) > 1e-12]


# ----------------------------------------------------------------------------- workspace

def check_workspace(robot: Robot, trajectory: Trajectory, *, margin_m: float = 0.0,
                    step_s: float = 0.01) -> None:
    """Raise :class:`WorkspaceError` at the first sample the robot cannot reach.

    Samples every ``step_s`` seconds from 0 to the end (both included) and tests each point
    against the workspace (the full IK's own test, compiled, for all points at once; the IK
    then words the error); with ``margin_m > 0`` also the point pushed ``margin_m`` further from the axis
    (room for an operator jog of that size; exact for a rotationally symmetric workspace, and
    near [0, 0] eight directions are tried). Between samples the tip moves at most
    ``step_s * max_speed``.
    """
    if not (math.isfinite(margin_m) and margin_m >= 0.0):
        raise ValueError(f"margin_m must be a finite length >= 0 m, got {margin_m!r}")
    if not (math.isfinite(step_s) and step_s > 0.0):
        raise ValueError(f"step_s must be a positive time in s, got {step_s!r}")
    duration = trajectory.duration
    times = np.append(np.arange(0.0, duration, step_s), duration)
    points = trajectory.sample_many(times)[0]
    candidates = [("", points)]  # each point, then (with a margin) each point grown by it
    if margin_m > 0.0:
        radius = np.linalg.norm(points, axis=1)
        grown = points * (1.0 + margin_m / np.maximum(radius, 1e-300))[:, None]
        near = (radius <= 1e-9)[:, None]  # no outward direction there: try eight
        directions = np.arange(8) * math.pi / 4.0 if near.any() else np.zeros(1)
        candidates += [("grown", np.where(near, margin_m * np.array([math.cos(a), math.sin(a)]),
                                          grown)) for a in directions]
    outside = np.array([outside_workspace(robot, targets) for _, targets in candidates])
    failing = np.nonzero(outside.any(axis=0))[0]
    if failing.size == 0:
        return
    k = int(failing[0])  # the first sample in time, as the run would meet it
    which = int(np.argmax(outside[:, k]))
    note, target = candidates[which][0], candidates[which][1][k]
    if note:
        note = (f" grown by the margin {margin_m * 1e3:.2f} mm to "
                f"({target[0] * 1e3:.2f}, {target[1] * 1e3:.2f}) mm")
    p, t = points[k], times[k]
    try:
        inverse_kinematics(robot, target)
    except WorkspaceError as exc:
        raise WorkspaceError(
            f"trajectory {trajectory.name!r} leaves the workspace of robot "
            f"{robot.name!r} at t = {t:.3f} s, p = ({p[0] * 1e3:.2f}, {p[1] * 1e3:.2f}) "
            f"mm{note}: {exc}") from exc
    raise AssertionError("outside_workspace and inverse_kinematics disagree")
