"""The real rig as a :class:`drivers.base.Driver`: the policy between the control loop and the
two transports (actuators, tracker).

``reset()``: connect (again, after a fault), write ``enable`` FALSE once (so the hold's TRUE is
the edge that re-arms the PLC's latched watchdog), and hold the straight arm for
``settle_time``: the
hold tensions give Q = N(0), the model's generalized force that holds the straight arm against
gravity (Eq. 12 with ``hold_tension`` on every tendon), and every hold cycle reads and checks
the PLC and the load cells. At the first reset the encoder zero is taken there (homing); at every
reset the held arm must read straight (``zero_tolerance``: a drive or PLC that restarted has
lost the zero) and, with a tracker, its tip must be on the axis (``straight_tolerance``: the
registration or the arm is off). A stop requested meanwhile (``interrupt_with``) aborts the
hold.

``step(tensions)``, one cycle:

1. refuse a command that is not finite, pushes, or exceeds ``safety.tension_max``
   (:class:`~drivers.base.CommandError`);
2. write it (with the heartbeat the PLC's watchdog expects) at once: it acts from now on;
3. wait for the next cycle start (absolute deadlines; a cycle more than a period late is
   counted in ``late_cycles`` and the schedule restarts, as in ``app.live.core_process``);
4. read the actuators and the tracker and convert them (below); a bad value raises
   :class:`SensorError` naming the channel, a PLC fault :class:`PlcFault`;
5. check that every tendon follows its commands: its measured tension must lie within
   ``follow_tolerance`` of the range of what was commanded over the last ``follow_time`` (which
   allows the force loop's lag and the PLC's slew limit that long); outside it for
   ``follow_time`` in a row (a disturbance the force loop rejects) is a :class:`TendonError`
   (a detached or broken tendon reads about 0 N under a sustained pull, and so does one whose
   amplifier does not drive). At the end of the reset's hold every tendon must carry its hold
   tension to within ``follow_tolerance``, and at least ``taut_tension``.

The driver paces the loop itself (``paces = True``): its frame is what the sensors show at the
start of the next cycle, as the contract asks, and the loop must not sleep again. Any error
leaves the driver to ``close()``: no force, amplifiers disabled.

Conversions. Drive j's tendon-length change is ``metres_per_count[j] (counts_j - zero_j)``. In
force mode the drive of a slack tendon does not follow its tendon, so q_i comes from the drives
whose measured tension is at least ``taut_tension``: both, their mean (x_i - x_{i+2}) / 2; one,
that one (q_i = x_i, or -x_{i+2}); neither, the last ones. With the robot's pretension at 0
(Eq. 12 as printed) a pair's slack drive takes up its slack when the pair switches, and q_i
steps by that slack: a pretension > 0 keeps both drives following. |q_i| beyond the stroke
(plus ``zero_tolerance``) is a :class:`SensorError`. Tensions are ``newtons_per_unit (raw -
offset)``, clipped at 0 (a tared cell's noise around zero); a reading below ``-force_floor`` or
above ``tension_ceiling`` is a broken cell or an overloaded tendon. The tip is the tool-tip point
(``tool_tip``, in the tool's frame) carried by the tool's pose and the registration into the
base frame, [x, y]. A repeated tracker frame, an unseen tool, a tool outside the tracker's
volume and a pose whose marker fit errs more than ``marker_error_max`` are no sample (None);
no sample for ``tracker_timeout`` is a :class:`SensorError`. A frame's ``t`` is the clock at
its read, from the reset.
"""

from __future__ import annotations

import collections
import math
import time
from typing import Callable

import numpy as np

from control_core import Robot, allocate, model_terms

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


class TendonError(RigError):
    """A tendon does not carry the tension commanded: detached, broken, or not driven."""


class RigDriver(Driver):
    paces = True

    def __init__(self, rig: RigSpec, robot: Robot,
                 connect_actuators: Callable[[], ActuatorTransport],
                 connect_tracker: Callable[[], TrackerTransport | None], *,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        """``connect_*`` open a transport; they are called by ``reset`` (again after a close).
        ``clock`` and ``sleep`` are injectable so a test runs the rig's timing without waiting."""
        self.rig, self.robot, self.rate, self.dt = rig, robot, rig.rate, 1.0 / rig.rate
        self._connect_actuators, self._connect_tracker = connect_actuators, connect_tracker
        self.clock, self.sleep = clock, sleep
        self.should_stop: Callable[[], bool] = lambda: False
        _, _, straight = model_terms(robot, np.zeros(2), np.zeros(2))
        hold = allocate(straight, rig.safety.hold_tension, rig.safety.tension_max)
        if hold.saturated.any():
            raise ValueError(f"{rig.path}: holding robot {robot.name!r} straight needs Q = "
                             f"{straight.round(2).tolist()} N, beyond safety.tension_max "
                             f"({rig.safety.tension_max:g} N) with the hold tension")
        self.hold = hold.tensions
        self.actuators: ActuatorTransport | None = None
        self.tracker: TrackerTransport | None = None
        self.zero: np.ndarray | None = None  # counts of the straight arm, from the first reset
        self.late_cycles = 0
        self.heartbeat = 0
        self._start = self._deadline = 0.0
        self._last_counts: np.ndarray | None = None
        self._last_read = 0.0
        self._last_tracker_frame: int | None = None
        self._last_tip_time = 0.0
        self._sources = ["both", "both"]  # per pair: which drives give q (see _source)
        # the commands of the last follow_time (a cycle each): the band a tension may lie in
        self._recent: collections.deque[np.ndarray] = collections.deque(
            maxlen=math.ceil(rig.safety.follow_time * rig.rate) + 1)
        self._outside_since: list[float | None] = [None] * 4  # tendon j left that band then

    # -- the contract ----------------------------------------------------------------------

    def stated_noise(self) -> tuple[float, float] | None:
        """The rig file's stated noise (``tracker.noise``, ``scaling.force_noise``): both
        stated, or a load cell's where the rig has no tracker; None otherwise."""
        tracker, cells = self.rig.tracker, self.rig.scaling.force_noise
        if cells is None or (tracker.kind != "none" and tracker.noise is None):
            return None
        return (0.0 if tracker.noise is None else tracker.noise, cells)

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
        # FALSE, a cycle for the PLC to see it, then TRUE: the edge that re-arms its latched
        # watchdog (docs/hardware.md); every read follows a write by a cycle
        self._send(np.zeros(4), enable=False)
        self.sleep(self.dt)
        settle_until = self.clock() + self.rig.safety.settle_time
        previous, held_tip = None, None
        while True:  # hold the straight arm; the heartbeat goes on, every reading is checked
            if self.should_stop():
                raise RigError("reset interrupted (a stop or an emergency stop)")
            self._send(self.hold, enable=True)
            self.sleep(self.dt)
            sample, now = self._read_actuators(), self.clock()
            tensions = self._tensions(sample.forces)
            held_tip = self._held_tip(held_tip)
            if now >= settle_until:
                break
            previous = (sample.counts, now)
        self._check_held(tensions)
        self._check_still(sample, previous, now)
        homing = self.zero is None
        if homing:  # the arm is held straight now
            self.zero = sample.counts.copy()
        self._start = self._deadline = self._last_read = self._last_tip_time = self.clock()
        self._last_counts = sample.counts
        self._sources = ["both", "both"]  # all four tendons are taut at the hold (checked)
        self._recent.clear()
        self._recent.append(self.hold)
        self._outside_since = [None] * 4
        self.late_cycles = 0
        try:
            self._check_straight(sample, held_tip)
            return self._frame(sample, tensions, 0.0, held_tip)
        except Exception:
            if homing:  # a zero that failed its checks is not kept
                self.zero = None
            raise

    def _held_tip(self, last: np.ndarray | None) -> np.ndarray | None:
        """The latest tip the tracker gave during the hold (None: no tracker, or not seen)."""
        if self.tracker is None:
            return None
        try:
            reading = self.tracker.read()
        except Exception as error:
            raise RigError(f"tracker: read failed: {error}") from error
        if not self._seen(reading):
            return last
        self._last_tracker_frame = reading.frame  # the first cycle's frame must be a new one
        return self._registered(reading.pose)

    def _check_still(self, sample: ActuatorSample, previous, now: float) -> None:
        """A zero taken on a moving arm is wrong by its swing: the drives must be at rest."""
        scale = np.abs(np.asarray(self.rig.scaling.metres_per_count))
        if sample.velocities is not None:
            speeds = scale * np.abs(sample.velocities)
        elif previous is not None and now > previous[1]:
            speeds = scale * np.abs(sample.counts - previous[0]) / (now - previous[1])
        else:
            return  # a hold of one read: nothing to compare
        limit = self.rig.safety.settle_speed
        if np.max(speeds) > limit:
            j = int(np.argmax(speeds))
            raise SensorError(f"after the {self.rig.safety.settle_time:g} s hold drive {j + 1} "
                              f"still moves at {speeds[j] * 1e3:.2f} mm/s (limit "
                              f"{limit * 1e3:g} mm/s): the arm is not at rest (lengthen "
                              "safety.settle_time or steady the arm, then reset), or "
                              "scaling.metres_per_count is wrong")

    def _check_straight(self, sample: ActuatorSample, tip: np.ndarray | None) -> None:
        """Held straight, every drive must read its zero and the tip be on the axis."""
        safety = self.rig.safety
        lengths = np.asarray(self.rig.scaling.metres_per_count) * (sample.counts - self.zero)
        j = int(np.argmax(np.abs(lengths)))
        if abs(lengths[j]) > safety.zero_tolerance:
            raise SensorError(
                f"held straight, drive {j + 1} reads {lengths[j] * 1e3:.2f} mm, beyond "
                f"{safety.zero_tolerance * 1e3:g} mm: the encoder zero taken when the core "
                "started no longer holds (a drive or the PLC restarted?). Restart the core "
                "with the arm straight to home it again")
        if self.tracker is None:
            return
        if tip is None:
            raise SensorError("tracker: the tool was not seen during the hold, so the straight "
                              "arm could not be checked: is the marker in view?")
        if np.hypot(*tip) > safety.straight_tolerance:
            raise SensorError(
                f"held straight, the tip is tracked at ({tip[0] * 1e3:.2f}, {tip[1] * 1e3:.2f})"
                f" mm, beyond {safety.straight_tolerance * 1e3:g} mm from the axis: check the "
                "registration, the tool tip and the arm")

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
        tensions = self._tensions(sample.forces)
        self._recent.append(command)
        self._check_following(tensions, self.clock())
        return self._frame(sample, tensions, self.clock() - self._start, self._tip(self.clock()))

    def interrupt_with(self, should_stop: Callable[[], bool]) -> None:
        self.should_stop = should_stop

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
            meaning = self.rig.ads.fault_codes.get(sample.status)
            raise PlcFault(f"the PLC reports fault code {sample.status}"
                           + (f": {meaning}" if meaning else " (not in ads.fault_codes)"))
        for name, values in (("encoder counts", sample.counts), ("load cells", sample.forces),
                             ("drive velocities", sample.velocities)):
            if values is not None and np.shape(values) != (4,):
                raise SensorError(f"{name}: {np.shape(values)} values, 4 expected")
        return sample

    def _frame(self, sample: ActuatorSample, tensions: np.ndarray, t: float,
               tip: np.ndarray | None) -> SensorFrame:
        scaling = self.rig.scaling
        now = self.clock()
        lengths = np.asarray(scaling.metres_per_count) * (sample.counts - self.zero)
        if sample.velocities is not None:
            rates = np.asarray(scaling.metres_per_count) * sample.velocities
        elif t > 0.0:
            rates = np.asarray(scaling.metres_per_count) * (sample.counts - self._last_counts) \
                / max(now - self._last_read, 1e-9)
        else:
            rates = np.zeros(4)
        self._last_counts, self._last_read = sample.counts, now
        taut = tensions >= scaling.taut_tension
        for i in range(2):
            self._sources[i] = _source(taut[i], taut[i + 2], self._sources[i])
        q = np.array([_pair_value(lengths, i, self._sources[i]) for i in range(2)])
        dq = np.array([_pair_value(rates, i, self._sources[i]) for i in range(2)])
        for i in range(2):
            if not math.isfinite(dq[i]):
                raise SensorError(f"drive velocity of pair {i + 1} reads {dq[i]}")
            limit = self.robot.limits.stroke + self.rig.safety.zero_tolerance
            if abs(q[i]) > limit:
                raise SensorError(f"q{i + 1} = {q[i] * 1e3:.2f} mm is beyond the stroke "
                                  f"({limit * 1e3:.2f} mm with the zero tolerance): the encoder "
                                  "zero is lost or a drive ran away")
        return SensorFrame(t=t, q=q, dq=dq, tensions=tensions, tip=tip)

    def _tensions(self, raw: np.ndarray) -> np.ndarray:
        scaling = self.rig.scaling
        tensions = np.asarray(scaling.newtons_per_unit) * (raw - np.asarray(scaling.force_offset))
        for j, value in enumerate(tensions.tolist()):
            if not math.isfinite(value):
                raise SensorError(f"load cell of tendon {j + 1} reads {raw[j]}")
            if value < -scaling.force_floor:
                raise SensorError(f"load cell of tendon {j + 1} reads {value:.3g} N, below "
                                  f"-{scaling.force_floor:g} N: a tendon cannot push")
            if value > self.rig.safety.tension_ceiling:
                raise SensorError(f"load cell of tendon {j + 1} reads {value:.3g} N, above "
                                  f"{self.rig.safety.tension_ceiling:g} N: the tendon is "
                                  "overloaded or the cell is broken")
        return np.maximum(tensions, 0.0)

    def _tip(self, now: float) -> np.ndarray | None:
        if self.tracker is None:
            return None
        try:
            reading: ToolPose = self.tracker.read()
        except Exception as error:
            raise RigError(f"tracker: read failed: {error}") from error
        fresh = self._seen(reading) and reading.frame != self._last_tracker_frame
        if not fresh:
            silent = now - self._last_tip_time
            if silent > self.rig.safety.tracker_timeout:
                raise SensorError(f"tracker: no sample of the tool for {silent:.2f} s "
                                  f"(limit {self.rig.safety.tracker_timeout:g} s): is the "
                                  "marker in view?")
            return None
        self._last_tracker_frame, self._last_tip_time = reading.frame, now
        return self._registered(reading.pose)

    def _seen(self, reading: ToolPose) -> bool:
        """The tool is in view, inside the tracker's volume (where its accuracy holds), and its
        markers fit (a marker partly hidden, smeared or reflected fits worse)."""
        return reading.pose is not None and not reading.outside_volume and (
            reading.error is None or reading.error <= self.rig.tracker.marker_error_max)

    def _check_held(self, tensions: np.ndarray) -> None:
        """At the end of the hold every tendon carries its hold tension (and is taut)."""
        tolerance = self.rig.safety.follow_tolerance
        for j in range(4):
            low = max(self.rig.scaling.taut_tension, self.hold[j] - tolerance)
            if not low <= tensions[j] <= self.hold[j] + tolerance:
                raise TendonError(
                    f"held straight, tendon {j + 1} reads {tensions[j]:.2f} N for a hold of "
                    f"{self.hold[j]:.2f} N (from {low:.2f} to {self.hold[j] + tolerance:.2f} N "
                    f"expected after {self.rig.safety.settle_time:g} s): {_NOT_FOLLOWING}")

    def _check_following(self, tensions: np.ndarray, now: float) -> None:
        """Every tendon's measured tension lies in the band of its commands over the last
        ``follow_time`` (the last one written a cycle before), widened by the tolerance, or
        has been outside it for less than ``follow_time``."""
        recent = np.array(self._recent)
        lowest, highest = recent.min(axis=0), recent.max(axis=0)
        safety = self.rig.safety
        for j in range(4):
            if lowest[j] - safety.follow_tolerance <= tensions[j] \
                    <= highest[j] + safety.follow_tolerance:
                self._outside_since[j] = None
                continue
            if self._outside_since[j] is None:
                self._outside_since[j] = now
            if now - self._outside_since[j] < safety.follow_time:
                continue
            commanded = (f"{lowest[j]:.2f} N" if lowest[j] == highest[j]
                         else f"{lowest[j]:.2f} to {highest[j]:.2f} N")
            raise TendonError(
                f"tendon {j + 1} does not follow its command: {tensions[j]:.2f} N measured "
                f"for {now - self._outside_since[j]:.2f} s, {commanded} commanded over the last "
                f"{safety.follow_time:g} s (tolerance {safety.follow_tolerance:g} N): "
                f"{_NOT_FOLLOWING}, or the force loop or the PLC's slew limit is slower than "
                "safety.follow_time")

    def _registered(self, pose: np.ndarray) -> np.ndarray:
        """The tool-tip point carried by the tool's pose and the registration: base [x, y]."""
        tool_tip = np.append(self.rig.tracker.tool_tip, 1.0)
        return (self.rig.tracker.registration @ (pose @ tool_tip))[:2].copy()


_NOT_FOLLOWING = ("a detached or broken tendon, an amplifier that does not drive, or a wrong "
                  "scaling.newtons_per_unit or force_offset")


def _source(own_taut: bool, opposite_taut: bool, last: str) -> str:
    """Which drives of a pair follow its tendons: those whose tendon is taut; with neither
    (a pair switching under a pretension of 0) the last ones, until the other takes up its
    slack, rather than whichever load cell's noise is higher."""
    if own_taut and opposite_taut:
        return "both"
    if own_taut or opposite_taut:
        return "own" if own_taut else "opposite"
    return last


def _pair_value(per_drive: np.ndarray, i: int, source: str) -> float:
    """Pair i's value from its drives: x_i, -x_{i+2} (CONVENTIONS.md), or their mean."""
    own, opposite = float(per_drive[i]), -float(per_drive[i + 2])
    return {"own": own, "opposite": opposite, "both": 0.5 * (own + opposite)}[source]
