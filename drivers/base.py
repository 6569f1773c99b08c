"""The driver contract: what the control loop needs from a plant, simulated or real.

Like a transport, a driver does I/O and nothing else: no control policy, no allocation, no
logging. One control cycle is exactly one ``step``:

1. ``reset()`` once: bring the plant to its start state and return the first sensor frame (t = 0).
2. Then per cycle: the loop computes the tensions from the last frame and calls
   ``step(tensions)``, which applies them (held until the next call, zero-order hold), waits for
   or simulates one cycle, and returns the sensor frame at the start of the next cycle. A
   simulated or replayed plant does not wait (``paces = False``): the loop paces it; a real one
   waits in ``step`` (``paces = True``) and the loop does not sleep on top.
3. ``close()`` at the end, also after an error: the driver leaves the plant safe (no tension).

Tensions are T_1..T_4 in newtons. Every driver refuses a non-finite command. A negative entry
would be a push, which a tendon cannot give: the simulator applies it as slack (zero force) and
counts it; a hardware driver refuses it.
"""

from __future__ import annotations

import abc
import math
from typing import Callable

import msgspec
import numpy as np


class SensorFrame(msgspec.Struct, frozen=True):
    """What the sensors gave at time ``t`` (CONVENTIONS.md: before that cycle's command acts).

    A frozen struct rather than a frozen dataclass: a frame is made every cycle, and a frozen
    dataclass's ``__init__`` sets each field through ``object.__setattr__`` (about 3 us for
    these ten at 1 kHz, a tenth of the cycle; a struct takes a tenth of that). Change a field
    with ``msgspec.structs.replace``."""

    t: float  # s, from the run's start
    q: np.ndarray  # m, encoder tendon-length changes [q1, q2]
    dq: np.ndarray  # m/s
    tensions: np.ndarray  # N, measured T_1..T_4 at the actuators
    tip: np.ndarray | None  # m, tracker [x, y]; None when no sample arrived this cycle
    # a replayed run's own record of what it tracked and commanded (None on a live plant)
    recorded_desired: np.ndarray | None = None  # m, [xd, yd]
    recorded_command: np.ndarray | None = None  # N, [u1..u4], NaN where not recorded
    # a simulator's ground truth at ``t``, for the page and the logs only (no controller reads
    # it); None on a real plant
    true_friction: np.ndarray | None = None  # N, the plant's friction per pair
    true_tip: np.ndarray | None = None  # m, [x, y] of the plant's own tip
    # a plant whose arm is not the CC curve (MuJoCo): its disks' frames from the base to the
    # arc end, then the tip's, rows [x, y, z, qw, qx, qy, qz] (for the page only); None: the
    # CC curve of q is the arm
    backbone: np.ndarray | None = None


class CommandError(ValueError):
    """A tension command a driver must not apply."""


def check_command(tensions: np.ndarray, *, allow_push: bool = False) -> np.ndarray:
    """The command as a (4,) float array; raises :class:`CommandError` if it is not finite, or
    negative (a push) unless ``allow_push`` (the simulator, which makes it slack)."""
    tensions = np.asarray(tensions, dtype=float)
    if tensions.shape != (4,):
        raise CommandError(f"tension command must have 4 values, got shape {tensions.shape}")
    values = tensions.tolist()
    if all(map(math.isfinite, values)) and (allow_push or min(values) >= 0.0):
        return tensions
    for i, value in enumerate(values):  # name the first bad one
        if not math.isfinite(value):
            raise CommandError(f"tension command T{i + 1} is not finite ({value})")
        if value < 0.0:
            raise CommandError(f"tension command T{i + 1} = {value} N would push a tendon")
    raise AssertionError("unreachable")


class Driver(abc.ABC):
    """A plant the control loop can run against."""

    rate: float  # Hz, the control cycle rate the driver keeps
    paces: bool = False  # True: ``step`` itself waits for the next cycle start (hardware)
    late_cycles: int = 0  # a pacing driver counts here the cycles it started late

    @abc.abstractmethod
    def reset(self, seed: int | None = None) -> SensorFrame:
        """Start state and the first frame (t = 0)."""

    @abc.abstractmethod
    def step(self, tensions: np.ndarray) -> SensorFrame:
        """Apply ``tensions`` for one cycle; the frame at the start of the next cycle."""

    def close(self) -> None:
        """Leave the plant safe; the default has nothing to release."""

    def stated_noise(self) -> tuple[float, float] | None:
        """The sensors' stated RMS noise: the tracker's (m per axis) and a load cell's (N);
        None where not stated. Read once by the process that builds the core (the console's
        live model health draws its noise band from it)."""
        return None

    def interrupt_with(self, should_stop: Callable[[], bool]) -> None:
        """Let a long ``reset`` (a rig holds the arm for seconds) end early, with an error, once
        ``should_stop()`` is true; the default resets at once and needs none."""
