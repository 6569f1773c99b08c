"""The real rig as a :class:`drivers.base.Driver`: the policy between the control loop and the
two transports (actuators, tracker).

``reset()``: connect (again, after a fault), enable the amplifiers at the hold tension for
``settle_time`` so the backbone straightens, take the encoder zero (only at the first reset: the
operator starts with the arm straight) and return the first frame.

``step(tensions)``, one cycle:

1. refuse a command that is not finite, pushes, or exceeds ``safety.tension_max``
   (:class:`~drivers.base.CommandError`);
2. write it (with the heartbeat the PLC's watchdog expects) at once: it acts from now on;
3. wait for the next cycle start (absolute deadlines; a cycle more than a period late is
   counted in ``late_cycles`` and the schedule restarts, as in ``app.core_process``);
4. read the actuators and the tracker and convert them (below); a bad value raises
   :class:`SensorError` naming the channel, a PLC fault :class:`PlcFault`.

The driver paces the loop itself (``paces = True``): its frame is what the sensors show at the
start of the next cycle, as the contract asks, and the loop must not sleep again.

Conversions. Drive j's tendon-length change is ``metres_per_count[j] (counts_j - zero_j)``. In
force mode the drive of a slack tendon does not follow its tendon, so q_i comes from the drive of
the pair's pulling tendon under the last command (tendon i: q_i = x_i; tendon i+2: q_i = -x_{i+2};
equal tensions, as at the hold: their mean). Tensions are ``newtons_per_unit (raw - offset)``,
clipped at 0 (a tared cell's noise around zero), and a reading below ``-force_floor`` is a broken
cell. The tip is the tool-tip point (``tool_tip``, in the tool's frame) carried by the tool's
pose and the registration into the base frame, [x, y]; a repeated tracker frame or an unseen tool
is no sample (None), and no sample for ``tracker_timeout`` is a :class:`SensorError`.
"""

from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from ..base import CommandError, Driver, SensorFrame, check_command
from .config import RigSpec
from .transports import (ActuatorCommand, ActuatorSample, ActuatorTransport, ToolPose,
                         TrackerTransport)


class RigError(RuntimeError):
    """The rig cannot go on: the core faults and the driver is closed."""


class SensorError(RigError):
    """A sensor gave a value that cannot be a measurement (non-finite, impossible, absent)."""


class PlcFault(RigError):
    """The embedded controller reports a fault of its own."""


class RigDriver(Driver):
    paces = True

    def __init__(self, rig: RigSpec, connect_actuators: Callable[[], ActuatorTransport],
                 connect_tracker: Callable[[], TrackerTransport | None], *,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        """``connect_*`` open a transport; they are called by ``reset`` (again after a close).
        ``clock`` and ``sleep`` are injectable so a test runs the rig's timing without waiting."""
        self.rig, self.rate, self.dt = rig, rig.rate, 1.0 / rig.rate
        self._connect_actuators, self._connect_tracker = connect_actuators, connect_tracker
        self.clock, self.sleep = clock, sleep
        self.actuators: ActuatorTransport | None = None
        self.tracker: TrackerTransport | None = None
        self.zero: np.ndarray | None = None  # counts of the straight arm, from the first reset
        self.late_cycles = 0
        self.heartbeat = 0
        self._pulling = np.zeros(4)  # the last command, which says which drive follows q_i
        self._start = self._deadline = 0.0
        self._last_counts: np.ndarray | None = None
        self._last_read = 0.0
        self._last_tracker_frame: int | None = None
        self._last_tip_time = 0.0

    # -- the contract ----------------------------------------------------------------------

    def reset(self, seed: int | None = None) -> SensorFrame:
        try:
            return self._reset()
        except BaseException:  # half connected, maybe enabled at the hold: leave it safe
            try:
                self.close()
            except Exception:
                pass
            raise

    def _reset(self) -> SensorFrame:
        if self.actuators is None:
            self.actuators = self._connect_actuators()
        if self.tracker is None:
            self.tracker = self._connect_tracker()
        hold = np.full(4, self.rig.safety.hold_tension)
        settle_until = self.clock() + self.rig.safety.settle_time
        while True:  # keep the heartbeat going while the arm settles
            self._send(hold, enable=True)
            now = self.clock()
            if now >= settle_until:
                break
            self.sleep(min(self.dt, settle_until - now))
        sample = self._read_actuators()
        if self.zero is None:
            self.zero = sample.counts.copy()
        self._start = self._deadline = self._last_read = self._last_tip_time = self.clock()
        self._last_counts, self._last_tracker_frame = sample.counts, None
        self.late_cycles = 0
        return self._frame(sample, 0.0)

    def step(self, tensions: np.ndarray) -> SensorFrame:
        if self.actuators is None:
            raise RigError("the rig is not connected: reset() first")
        command = check_command(tensions)
        limit = self.rig.safety.tension_max
        for i, value in enumerate(command):
            if value > limit:
                raise CommandError(f"tension command T{i + 1} = {value:g} N exceeds the rig's "
                                   f"limit of {limit:g} N")
        self._send(command, enable=True)
        self._wait_for_next_cycle()
        sample = self._read_actuators()
        return self._frame(sample, self.clock() - self._start)

    def close(self) -> None:
        """No force, amplifiers disabled, both transports released; the first failure is
        raised after every step was tried (the PLC's watchdog covers a link that is down)."""
        failure: BaseException | None = None
        if self.actuators is not None:
            try:
                self._send(np.zeros(4), enable=False)
            except Exception as error:
                failure = error
        for name in ("actuators", "tracker"):
            transport = getattr(self, name)
            setattr(self, name, None)
            if transport is None:
                continue
            try:
                transport.close()
            except Exception as error:
                failure = failure or error
        if failure is not None:
            raise failure

    # -- policy ----------------------------------------------------------------------------

    def _send(self, setpoints: np.ndarray, *, enable: bool) -> None:
        self.heartbeat = (self.heartbeat + 1) & 0xFFFFFFFF
        try:
            self.actuators.write(ActuatorCommand(setpoints=setpoints.copy(), enable=enable,
                                                 heartbeat=self.heartbeat))
        except Exception as error:
            raise RigError(f"actuators: write failed: {error}") from error
        self._pulling = setpoints.copy()

    def _wait_for_next_cycle(self) -> None:
        self._deadline += self.dt
        now = self.clock()
        if now > self._deadline + self.dt:
            self.late_cycles += 1
            self._deadline = now
        elif self._deadline > now:
            self.sleep(self._deadline - now)

    def _read_actuators(self) -> ActuatorSample:
        try:
            sample = self.actuators.read()
        except Exception as error:
            raise RigError(f"actuators: read failed: {error}") from error
        if sample.status != 0:
            raise PlcFault(f"the PLC reports fault code {sample.status}")
        for name, values in (("encoder counts", sample.counts), ("load cells", sample.forces),
                             ("drive velocities", sample.velocities)):
            if values is not None and np.shape(values) != (4,):
                raise SensorError(f"{name}: {np.shape(values)} values, 4 expected")
        return sample

    def _frame(self, sample: ActuatorSample, t: float) -> SensorFrame:
        scaling = self.rig.scaling
        now = self.clock()
        lengths = np.asarray(scaling.metres_per_count) * (sample.counts - self.zero)
        if sample.velocities is not None:
            rates = np.asarray(scaling.metres_per_count) * sample.velocities
        else:
            elapsed = max(now - self._last_read, 1e-9)
            rates = np.asarray(scaling.metres_per_count) * (sample.counts - self._last_counts) \
                / elapsed if t > 0.0 else np.zeros(4)
        self._last_counts, self._last_read = sample.counts, now
        q, dq = np.empty(2), np.empty(2)
        for i in range(2):
            q[i] = self._pair_value(i, lengths)
            dq[i] = self._pair_value(i, rates)
        for j, value in enumerate(dq.tolist()):
            if not math.isfinite(value):
                raise SensorError(f"drive velocity of pair {j + 1} reads {value}")
        return SensorFrame(t=t, q=q, dq=dq, tensions=self._tensions(sample.forces),
                           tip=self._tip(now))

    def _pair_value(self, i: int, per_drive: np.ndarray) -> float:
        """Pair i's value from the drive of its pulling tendon (see the module's docstring)."""
        own, opposite = self._pulling[i], self._pulling[i + 2]
        if own > opposite:
            return float(per_drive[i])
        if opposite > own:
            return float(-per_drive[i + 2])
        return 0.5 * float(per_drive[i] - per_drive[i + 2])

    def _tensions(self, raw: np.ndarray) -> np.ndarray:
        scaling = self.rig.scaling
        tensions = np.asarray(scaling.newtons_per_unit) * (raw - np.asarray(scaling.force_offset))
        for j, value in enumerate(tensions.tolist()):
            if not math.isfinite(value):
                raise SensorError(f"load cell of tendon {j + 1} reads {raw[j]}")
            if value < -scaling.force_floor:
                raise SensorError(f"load cell of tendon {j + 1} reads {value:.3g} N, below "
                                  f"-{scaling.force_floor:g} N: a tendon cannot push")
        return np.maximum(tensions, 0.0)

    def _tip(self, now: float) -> np.ndarray | None:
        if self.tracker is None:
            return None
        try:
            reading: ToolPose = self.tracker.read()
        except Exception as error:
            raise RigError(f"tracker: read failed: {error}") from error
        fresh = reading.pose is not None and reading.frame != self._last_tracker_frame
        if not fresh:
            silent = now - self._last_tip_time
            if silent > self.rig.safety.tracker_timeout:
                raise SensorError(f"tracker: no sample of the tool for {silent:.2f} s "
                                  f"(limit {self.rig.safety.tracker_timeout:g} s): is the "
                                  "marker in view?")
            return None
        self._last_tracker_frame, self._last_tip_time = reading.frame, now
        tool_tip = np.append(self.rig.tracker.tool_tip, 1.0)
        tip = self.rig.tracker.registration @ (reading.pose @ tool_tip)
        return tip[:2].copy()
