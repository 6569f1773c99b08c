"""The two transports of a real rig: the actuators (amplifiers, encoders, load cells behind the
embedded controller) and the tracker. They move raw values and nothing else: no scaling, no
registration, no limits, no timing; :class:`drivers.rig.RigDriver` holds that policy.

An implementation talks to a device (``ads.AdsActuators``, ``polaris.PolarisTracker``) or to a
function (``mock.MockActuators``, ``mock.MockTracker``), so the whole driver runs in a test
without hardware.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ActuatorCommand:
    setpoints: np.ndarray  # N, T_1..T_4, already checked by the driver
    enable: bool  # False: the amplifiers produce no force
    heartbeat: int  # counts cycles; the PLC's watchdog disables the amplifiers when it stalls


@dataclass(frozen=True)
class ActuatorSample:
    counts: np.ndarray  # (4,) int, encoder counts of the four tendon drives
    forces: np.ndarray  # (4,) float, load-cell values in their raw unit
    status: int  # the PLC's fault code, 0: fine
    velocities: np.ndarray | None = None  # (4,) counts/s if the amplifiers give it


@dataclass(frozen=True)
class ToolPose:
    frame: int  # the tracker's own frame counter (it advances at the tracker's rate)
    pose: np.ndarray | None  # 4x4, tool frame -> tracker frame, metres; None: tool not seen
    error: float | None = None  # m, RMS error of the marker fit (None: the device gives none)
    outside_volume: bool = False  # the tool is out of, or partly out of, the tracker's volume


class ActuatorTransport(abc.ABC):
    @abc.abstractmethod
    def write(self, command: ActuatorCommand) -> None:
        """Send the command; it acts from now until the next one."""

    @abc.abstractmethod
    def read(self) -> ActuatorSample:
        """The latest sample of the encoders, load cells and PLC status."""

    def close(self) -> None:
        """Release the connection (the driver has already commanded no force)."""


class TrackerTransport(abc.ABC):
    @abc.abstractmethod
    def read(self) -> ToolPose:
        """The latest pose of the tool on the arm's tip."""

    def close(self) -> None:
        """Stop tracking and release the device."""
