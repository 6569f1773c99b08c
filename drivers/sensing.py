"""The sensors of a simulated arm, written once for the simulator and the MuJoCo plant.

A plant file's ``[sensors]`` (:class:`SensorSpec`) says how a rig's sensors would read the arm:
encoders quantised to a resolution, the amplifier's velocity as an encoder difference over a
window, load cells with a noise, and a tracker with a noise and a rate. :class:`SimulatedSensors`
is that model for a driver that integrates the arm itself (``drivers.simulator``,
``drivers.mujoco``): one generator per run (seeded by ``reset``), drawn in a fixed order per
frame - the four cells, then the tracker's x and y when it samples - so a run is the same for
the same seed whichever plant or loop gives it. The compiled kernels below are the ones the
simulator's compiled cycle (``drivers.simulator.kernels.plant_cycle``) calls too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from numba import njit

from control_core.config import Field


@dataclass(frozen=True)
class SensorSpec:
    encoder_resolution: float = 0.0  # m per count (0: exact)
    velocity_window: float = 0.0  # s, encoder difference window for dq (0: the true dq)
    tracker_noise: float = 0.0  # m RMS per axis
    tracker_rate: float = 0.0  # Hz (0: a sample every cycle)
    tension_noise: float = 0.0  # N RMS


SENSOR_SCHEMA = {
    "encoder_resolution": Field("length", lo=0.0, hi=1e-3, default=0.0),
    "velocity_window": Field("time", lo=0.0, hi=0.1, default=0.0),
    "tracker_noise": Field("length", lo=0.0, hi=0.01, default=0.0),
    "tracker_rate": Field("frequency", lo=0.0, hi=10_000.0, default=0.0),
    "tension_noise": Field("force", lo=0.0, hi=10.0, default=0.0),
}


@njit(cache=True)
def quantised(value: float, resolution: float) -> float:
    """An encoder's reading of ``value``: the nearest count of ``resolution`` (0: exact)."""
    if resolution > 0.0:
        return np.rint(value / resolution) * resolution
    return value


@njit(cache=True)
def read_tensions(applied: np.ndarray, noise: float, z: np.ndarray, out: np.ndarray) -> None:
    """The four load cells: a loaded cell reads T + noise z, clipped at 0; a slack tendon's
    tared cell reads 0 (a noisy zero clipped to T >= 0 would bias Q by 0.4 sigma toward the
    slack side). ``z`` is unused without noise."""
    for i in range(4):
        if applied[i] <= 0.0:
            out[i] = 0.0
        elif noise > 0.0:
            out[i] = max(applied[i] + noise * z[i], 0.0)
        else:
            out[i] = applied[i]


@njit(cache=True)
def tracker_due(t: float, next_sample: float, rate: float) -> tuple[bool, float]:
    """Whether the tracker gives a sample at time t, and the time of its next one (a tracker
    without a rate samples every cycle)."""
    if rate <= 0.0:
        return True, next_sample
    if t + 1e-9 < next_sample:
        return False, next_sample
    return True, next_sample + 1.0 / rate


_NO_DRAWS = np.zeros(4)  # read_tensions' z without noise (never read)


def window_steps(window: float, h: float) -> int:
    """The velocity window in integration steps of ``h`` (0: no window, the true dq)."""
    return max(1, round(window / h)) if window > 0.0 else 0


class SimulatedSensors:
    """The sensor model of a simulated plant, mixed into its driver (whose ``spec.sensors`` is
    its :class:`SensorSpec`); ``rng``, ``next_tracker_sample`` and ``window_steps`` are the driver's
    (the compiled loop reads and advances them). The driver calls :meth:`reset_sensors` from its
    ``reset``, then per frame :meth:`read_cells` before :meth:`read_tracker` (the draws' order)."""

    rng: np.random.Generator
    next_tracker_sample: float
    window_steps: int

    @property
    def sensors(self) -> SensorSpec:
        return self.spec.sensors

    def stated_noise(self) -> tuple[float, float]:
        """The plant file's sensor noise (``[sensors]``): the tracker's, a load cell's."""
        return (self.sensors.tracker_noise, self.sensors.tension_noise)

    def reset_sensors(self, seed: int, h: float) -> None:
        """A new run: the generator seeded, the tracker's clock at 0, the window in steps."""
        self.rng = np.random.default_rng(seed)
        self.next_tracker_sample = 0.0
        self.window_steps = window_steps(self.sensors.velocity_window, h)

    def read_cells(self, applied: np.ndarray) -> np.ndarray:
        """The load cells' reading of the tensions ``applied`` (a new array: a frame keeps it)."""
        noise = self.sensors.tension_noise
        out = np.empty(4)
        read_tensions(applied, noise, self.rng.standard_normal(4) if noise > 0.0 else _NO_DRAWS,
                      out)
        return out

    def read_tracker(self, t: float, tip: Callable[[], np.ndarray]) -> np.ndarray | None:
        """The tracker's sample at ``t`` (None if its clock has not ticked): ``tip()`` (a new
        array, the tip the tracker sees) with the tracker's noise."""
        sensors = self.sensors
        due, self.next_tracker_sample = tracker_due(t, self.next_tracker_sample,
                                                    sensors.tracker_rate)
        if not due:
            return None
        seen = tip()
        if sensors.tracker_noise > 0.0:
            seen += sensors.tracker_noise * self.rng.standard_normal(2)
        return seen

    def read_encoder(self, q: np.ndarray) -> np.ndarray:
        """Encoders on the tendons' lengths ``q`` (2,) without a drive between them: quantised
        (a new array)."""
        resolution = self.sensors.encoder_resolution
        return np.array([quantised(float(q[0]), resolution), quantised(float(q[1]), resolution)])
