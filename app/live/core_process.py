"""The control-core process: a :class:`ControlCore` against a driver at a fixed rate, on a bus.

Per cycle, in this order (see ``app.live.core`` for what the core does inside):

1. take what arrived: an emergency stop first, whatever else waits; then at most
   ``COMMANDS_PER_CYCLE`` commands and console liveliness events, oldest first - the rest wait
   for the next cycles, and what does not fit the inbox (``INBOX_LIMIT``) is dropped and
   counted in one status, so a flood of commands costs each cycle a bounded amount of work and
   the loop keeps its rate. A Start's costly part (its trajectory, the checks, a fresh
   controller: milliseconds, more than a 1 kHz period) is prepared on a thread of its own, one
   Start at a time, and swapped in at the first cycle boundary after it is ready, unless an
   emergency stop came after it or the mode no longer allows it (``ControlCore.begin``). Commands
   are decoded and checked by ``app.wire.messages`` on arrival (a payload that is not a valid
   command is refused with a status message). A Reset resets the driver here; a rig's reset
   holds the arm for seconds, and an emergency stop arriving meanwhile ends it (the driver is
   then closed: no force);
2. ``core.cycle(frame)``: the tensions and the state of this cycle;
3. ``driver.step(tensions)``: apply them and read the next frame; a driver error is a FAULT, the
   driver is closed (which leaves the plant without tension) and no longer stepped until a Reset;
4. publish the state, and the status when it changed (and at 1 Hz): one status for each
   message said since the last (several refusals in one cycle are each said once);
5. sleep to the next deadline. Deadlines are absolute (start + k dt), so the rate does not
   drift; a cycle that starts more than one period late counts every period it missed, a stall
   of the core (``STALL``) is said as such, and the schedule restarts from now, rather than
   running a burst of catch-up cycles. How late each cycle started goes into the status
   (p50 / p99 / max) and the run log (its ``t_wall`` column, its sidecar's ``lateness_ms``).

The simulator does not wait in ``step``: this loop paces it to real time. A driver that paces
itself (``driver.paces``, the rig: its ``step`` returns at the next cycle start) is not slept
for again; its own late cycles (``driver.late_cycles``) are counted as the loop's.
"""

from __future__ import annotations

import itertools
import math
import os
import queue
import re
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable

import msgspec
import numpy as np

from control_core import load_robot
from drivers.base import Driver, SensorFrame

from app.live.core import STALL, ControlCore, CoreSettings, RunFolder
from app.live.setup import CoreConfig
from app.records.header import controller_params
from app.records.runlog import read_run
from app.live.realtime import ordinary_scheduling
from app.wire.bus import Bus
from app.wire.messages import (CONSOLE_NAME, EmergencyStop, Jog, ProtocolError, ReleaseControl,
                               Reset, SetLoad, Start, Status, Stop, TakeControl, UseModel,
                               decode, encode, keys)

COMMANDS = (Start, Stop, Jog, EmergencyStop, Reset, TakeControl, ReleaseControl, SetLoad,
            UseModel)
STATUS_PERIOD = 1.0  # s
COMMANDS_PER_CYCLE = 16  # inbox items handled per cycle, at most (one Start among them)
INBOX_LIMIT = 256  # items waiting, at most: beyond, an arrival is dropped and counted


def build_core(config: CoreConfig):
    """The control core and its driver that ``config`` describes: ``(ControlCore, Driver)``."""
    if config.rate is not None and (config.rig is not None or config.replay is not None):
        raise ValueError("--rate is for the simulator: a rig file sets its own rate, and a "
                         "replay plays at its recorded one")
    robot = (read_run(Path(config.replay)).robot if config.replay is not None
             else load_robot(config.robot))
    params = controller_params(config.controller_set_name(), rate=config.rate,
                               leakage=config.leakage, outer_integral=config.outer_integral)
    driver, name, params = _driver(config, robot, params)
    core = ControlCore(robot, params, driver_name=name, settings=CoreSettings(),
                       recorder=RunFolder(Path(config.record)),
                       open_loop=config.replay is not None,
                       run_config=config.run_config(params.rate), config=config)
    core.message += (f" (Fuzzy_s leakage {params.fuzzy_s.leakage:g} 1/s; AFSMC-RA's outer-loop "
                     f"integral {'on' if params.outer_integral.enabled else 'off'})")
    core.sensor_noise = driver.stated_noise()
    return core, driver


def _driver(config: CoreConfig, robot, params) -> tuple[Driver, str, object]:
    """What the core drives, its name for the status, and the controller set at its rate (a
    rig's rate is its file's, a replay's its recording's)."""
    if config.replay is not None:  # open loop: the recorded frames, whatever is commanded
        from app.records.runlog import read_run
        from drivers.replay import Replay

        driver = Replay(read_run(Path(config.replay)), loop=True)  # whenever the page opens
        return driver, f"replay of {Path(config.replay).name}", replace(params,
                                                                     rate=driver.rate)
    if config.rig is not None:  # the real arm: the rig file sets the loop's rate
        from drivers.rig import load_rig, open_rig

        rig = load_rig(config.rig)
        return (open_rig(rig, robot), f"rig {rig.name} (ADS {rig.ads.ip_address})",
                replace(params, rate=rig.rate))
    from drivers.plants import live_plant, make_driver

    plant, name = live_plant(robot, config.plant, config.damping_ratio)
    return make_driver(robot, plant, params.rate), name, params


def serve(core: ControlCore, driver: Driver, bus: Bus, *, arm: str = "tdcr",
          stop: threading.Event | None = None, max_cycles: int | None = None,
          pace: bool = True, report: Callable[[Status], str | None] | None = None,
          prepare_apart: bool | None = None) -> None:
    """Run until ``stop`` is set (or ``max_cycles`` have run); always leaves the driver closed
    and the run log closed. ``pace=False`` runs the cycles back to back (simulation tests).
    ``report`` also gets every status whose mode or message changed (the terminal's log); it
    must not block (``app.live.terminal``), and what it returns, if anything, is said on the bus
    (its own trouble: the terminal went away). ``prepare_apart``: prepare a Start on its own
    thread (default: when paced; unpaced, in the cycle, so that a simulation test's cycles are
    deterministic)."""
    prepare_apart = pace if prepare_apart is None else prepare_apart
    stop = stop or threading.Event()
    names = keys(arm)
    inbox = _Inbox(core, names)
    preparer = _StartPreparer(core) if prepare_apart else None
    inbox.listen(bus)
    bus.declare_alive(f"{names['alive_core']}/{os.getpid()}")  # who started it can tell
    loop = _Loop(core, driver, bus, names["status"], report)
    pacer = _Pacer(core, pace, stop, inbox.emergency)
    # a rig's reset holds the arm for seconds: a stop or an emergency stop ends that too
    driver.interrupt_with(lambda: stop.is_set() or inbox.emergency.is_set())
    core.load_switchable = hasattr(driver, "set_load")  # (the status says the load in force)
    try:
        loop.first_reset()
        while not stop.is_set() and (max_cycles is None or loop.cycles < max_cycles):
            pacer.cycle_starts(loop)  # (a stall is known before the liveliness events it caused)
            inbox.take_liveliness()
            if inbox.emergency.is_set():  # 1. an emergency stop before anything else
                inbox.emergency.clear()
                core.apply(EmergencyStop(console="(first in line)"))
            if preparer is not None:  # a Start prepared meanwhile: now, at a cycle boundary
                inbox.begin_prepared(preparer.take())
            loop.dispatch(inbox, preparer)
            inbox.say_counts()
            loop.step()  # 2.-4.
            pacer.wait(loop)  # 5.
    finally:
        if loop.driver_ok:  # first: whatever else fails below, the plant is left without tension
            _close(driver)
        if preparer is not None:
            preparer.close()
        core.shutdown()
        try:
            bus.publish(names["status"], encode(msgspec.structs.replace(
                core.status(), message="control core stopped")))
        finally:
            bus.close()


class _Inbox:
    """What the bus delivers, on the bus's threads: commands decoded and checked on arrival
    into a bounded queue (a flood is dropped and counted, never grows), an emergency stop seen
    at once (``emergency``, taken first in the next cycle even when the queue is full), and the
    consoles' liveliness apart (never dropped: one event per token change, all taken each
    cycle, so a flood cannot hide that the console in control went)."""

    def __init__(self, core: ControlCore, names: dict[str, str]) -> None:
        self.core, self.names = core, names
        self.queue: queue.Queue = queue.Queue(maxsize=INBOX_LIMIT)
        self.alive_events: queue.SimpleQueue = queue.SimpleQueue()
        self.arrivals = itertools.count(1)  # every command's place in line
        self.last_estop = 0  # the place of the latest emergency stop
        self.dropped = 0  # arrivals the full queue refused, since the last status said so
        self.ignored = 0  # commands from consoles not in control, dropped on arrival
        self.lock = threading.Lock()
        self.emergency = threading.Event()  # seen on arrival: it also ends a driver's reset
        self.console_token = re.compile(re.escape(names["alive_console"]) + r"/" + CONSOLE_NAME)

    def listen(self, bus: Bus) -> None:
        bus.subscribe(self.names["command"], self.on_command)
        bus.subscribe(self.names["estop"], self.on_command)  # (its own key: messages.keys)
        bus.watch_alive(self.names["alive_console"] + "/*", self.on_alive)

    # -- on the bus's threads: never block, never grow ---------------------------------------
    def deliver(self, item: tuple) -> None:
        try:
            self.queue.put_nowait(item)
        except queue.Full:
            with self.lock:
                self.dropped += 1

    def on_command(self, key: str, payload: bytes) -> None:  # decoded once, here, on arrival
        names = self.names
        on_estop = key == names["estop"]
        try:
            command = decode(payload, key=key, expect=(EmergencyStop,) if on_estop
                             else COMMANDS)
        except ProtocolError as error:
            if on_estop:  # the key means "stop" whatever came with it: fail safe, say what
                command = EmergencyStop(console="(undecodable emergency stop)")
            self.deliver(("refused", key, error))
            if not on_estop:
                return
        if key != names["command"] and not on_estop and not isinstance(command, EmergencyStop):
            # A put on a wildcard (ARM/*, ARM/**) reaches these subscribers with its own key,
            # and the bus's access control, which denies a watcher's put on the exact key only,
            # lets it through: commands are taken on the exact key alone (an E-stop from any).
            self.deliver(("refused", key, ProtocolError(
                f"{key[:64]!r}: commands are taken on {names['command']!r} only")))
            return
        place = next(self.arrivals)
        if isinstance(command, EmergencyStop):
            self.last_estop = max(self.last_estop, place)  # a Reset sent before must not undo it
            self.emergency.set()
        elif not self.core.may_command(command):  # a watching console's flood never queues
            with self.lock:
                self.ignored += 1
            return
        self.deliver(("command", place, command))

    def on_alive(self, key: str, alive: bool) -> None:  # a wildcard token names no console
        if self.console_token.fullmatch(key):
            self.alive_events.put((key, alive))

    # -- on the loop's thread ----------------------------------------------------------------
    def take_liveliness(self) -> None:
        """Every liveliness change first: who may command is known before the commands."""
        while True:
            try:
                key, alive = self.alive_events.get_nowait()
            except queue.Empty:
                return
            self.core.console_seen(key.rsplit("/", 1)[-1], alive)

    def begin_prepared(self, ready: tuple | None) -> None:
        if ready is None:
            return
        place, prepared = ready
        if place < self.last_estop:
            self.core.refuse("start refused: an emergency stop came after it")
        else:
            self.core.begin(prepared)

    def commands(self):
        """At most ``COMMANDS_PER_CYCLE`` commands, oldest first, as (place, command); what
        could not be decoded is refused here."""
        for _ in range(COMMANDS_PER_CYCLE):
            try:
                kind, key, value = self.queue.get_nowait()
            except queue.Empty:
                return
            if kind == "refused":
                self.core.refuse(f"command refused: {value}")
            else:
                yield key, value

    def say_counts(self) -> None:
        """The flood's counts since the last cycle, in one message each (the dropped last, so
        that it is what this cycle's status says)."""
        core = self.core
        with self.lock:
            dropped, self.dropped = self.dropped, 0
            others, self.ignored = self.ignored, 0
        if others:
            core.refuse(f"{others} command{'s' if others > 1 else ''} from consoles not in "
                        f"control ignored ({core.operator or 'none'} is)")
        if dropped:
            core.refuse(f"{dropped} command{'s' if dropped > 1 else ''} dropped: more than "
                        f"{INBOX_LIMIT} were waiting (a flood?)")


class _Loop:
    """The cycle itself, on the loop's thread: the commands' dispatch (each rule checked once,
    in ``ControlCore``), the controller, the driver, the publication."""

    def __init__(self, core: ControlCore, driver: Driver, bus: Bus, status_key: str,
                 report: Callable[[Status], str | None] | None) -> None:
        self.core, self.driver, self.bus = core, driver, bus
        self.status_key, self.report = status_key, report
        self.state_key = status_key.rsplit("/", 1)[0] + "/state"
        self.driver_ok = True
        self.frame: SensorFrame | None = None
        self.cycles = 0
        self.late_seen = 0  # the driver's late cycles already counted
        self.last_status = -float("inf")
        self.last_said: tuple | None = None
        self.reset_since_last = False  # the driver was reset since the last cycle started

    def first_reset(self) -> None:
        core, driver = self.core, self.driver
        if driver.paces:  # a real plant's reset holds the arm for seconds first: say so
            core.resetting()
            self.publish_status()
        try:
            self.frame = driver.reset()
            if driver.paces:
                core.reset_driver()
        except Exception as error:  # e.g. the rig is off: come up in FAULT, a Reset retries
            core.fault(f"driver reset failed: {type(error).__name__}: {error}")
            self.driver_ok = _close(driver)
            self.frame = SensorFrame(t=0.0, q=np.zeros(2), dq=np.zeros(2),
                                     tensions=np.zeros(4), tip=None)

    def dispatch(self, inbox: _Inbox, preparer: "_StartPreparer | None") -> None:
        """This cycle's share of the inbox, each command to the one place that takes it."""
        core, started = self.core, False
        for place, command in inbox.commands():
            if not core.obeys(command):  # (said in the status)
                continue
            if isinstance(command, Start) and preparer is not None:
                if (core.start_refusal(command) is None
                        and not preparer.submit(place, command, core.epoch)):
                    core.refuse("start refused: another Start is being prepared "
                                f"(for {preparer.busy_for():.1f} s)")
            elif isinstance(command, Start):
                if started:  # its checks cost milliseconds: one per cycle
                    core.refuse("start refused: another Start came in the same cycle")
                else:
                    started = True
                    core.apply(command)
            elif isinstance(command, SetLoad):
                self.set_load(command)
            elif isinstance(command, Reset):
                if place < inbox.last_estop:
                    core.refuse("reset refused: an emergency stop came after it")
                elif core.accepts_reset():
                    self.reset()
            elif not isinstance(command, EmergencyStop):  # (taken first, in serve)
                core.apply(command)

    def set_load(self, command: SetLoad) -> None:
        """The driver's, if it has one to switch."""
        if self.core.accepts_load(command, hasattr(self.driver, "set_load")):
            try:
                self.driver.set_load(command.grams * 1e-3, command.mode)
            except Exception as error:  # stay up and safe, say why
                self.core.refuse(f"load failed: {type(error).__name__}: {error}")

    def reset(self) -> None:
        core, driver = self.core, self.driver
        core.resetting()  # the console sees it before a rig's hold begins
        self.publish_status()
        self.reset_since_last = True
        try:
            self.frame, self.driver_ok = driver.reset(), True
            if core.removes_load_on_reset():  # (ControlCore says why)
                driver.set_load(0.0, "constant")
            self.late_seen = driver.late_cycles
            core.reset_driver()
        except Exception as error:  # any driver failure: stay safe, say why
            core.fault(f"driver reset failed: {type(error).__name__}: {error}")
            self.driver_ok = _close(driver)

    def step(self) -> None:
        """2. the controller's cycle, 3. the driver, 4. publish."""
        core = self.core
        tensions, state = core.cycle(self.frame)
        if self.driver_ok:
            try:
                self.frame = self.driver.step(tensions)
            except Exception as error:  # any driver failure: stay safe, say why
                core.fault(f"driver: {type(error).__name__}: {error}")
                self.driver_ok = _close(self.driver)
        if not self.driver_ok:  # keep the clock going on the last frame
            self.frame = msgspec.structs.replace(self.frame, t=self.frame.t + core.dt)
        self.bus.publish(self.state_key, encode(state))
        now = time.monotonic()
        if core.status_changed or now - self.last_status >= STATUS_PERIOD:
            self.publish_status()
            self.last_status = now
        self.cycles += 1

    def publish_status(self) -> None:
        for status in self.core.statuses():  # each message said since the last, once
            self.bus.publish(self.status_key, encode(status))
            if self.report is not None and (status.mode, status.message) != self.last_said:
                self.last_said = (status.mode, status.message)
                trouble = self.report(status)
                if trouble:  # (said in the next status)
                    self.core.refuse(trouble)


class _Pacer:
    """5. the deadlines (absolute: start + k dt, so the rate does not drift), how late each
    cycle started, and the stalls: a gap between two cycle starts longer than ``STALL`` is the
    core's own, said as such before anything else of the next cycle."""

    def __init__(self, core: ControlCore, pace: bool, stop: threading.Event,
                 emergency: threading.Event) -> None:
        self.core, self.pace, self.stop, self.emergency = core, pace, stop, emergency
        self.deadline = time.monotonic()
        self.lateness = math.nan  # how late this cycle started against its deadline (s)
        self.last_start: float | None = None

    def cycle_starts(self, loop: _Loop) -> None:
        core, now = self.core, time.monotonic()
        core.clock(now, self.lateness)
        self.lateness = math.nan  # (unless the pacing measures the next one)
        # not after the first cycle (the kernels' first calls) nor a driver's reset (a rig's
        # holds the arm for seconds): those take long on purpose
        gap = None if self.last_start is None or loop.reset_since_last else now - self.last_start
        if self.pace and loop.cycles > 1 and gap is not None and gap > STALL + core.dt:
            core.stalled(gap - core.dt)
        self.last_start, loop.reset_since_last = now, False

    def wait(self, loop: _Loop) -> None:
        core, driver = self.core, loop.driver
        if driver.paces and loop.driver_ok:  # a closed driver waits no more: the loop paces
            for _ in range(max(driver.late_cycles - loop.late_seen, 0)):
                core.late()
            loop.late_seen = driver.late_cycles
            self.deadline = time.monotonic()  # the loop's own schedule, should it close
            return
        if not self.pace:
            return
        if loop.cycles == 1:  # the first cycle loads the compiled kernels: the schedule starts
            self.deadline = time.monotonic()
        dt = core.dt
        self.deadline += dt
        now = time.monotonic()
        if now > self.deadline + dt:  # every period it missed counts, not the one event
            core.late(int((now - self.deadline) / dt))
            self.lateness, self.deadline = now - self.deadline, now
        elif self.deadline > now:
            _sleep_until(self.deadline, self.stop, self.emergency)
            self.lateness = time.monotonic() - self.deadline
        else:
            self.lateness = now - self.deadline


class _StartPreparer:
    """One thread that runs ``ControlCore.prepare_start`` off the loop's thread, one Start at a
    time: ``submit`` hands one over (False while another is under way), ``take`` returns the
    finished one (its arrival place and the prepared run or the refusal), else None."""

    def __init__(self, core: ControlCore) -> None:
        self._core = core
        self._work: queue.Queue = queue.Queue(maxsize=1)
        self._done: queue.SimpleQueue = queue.SimpleQueue()
        self._busy_since: float | None = None  # (only the loop's thread reads and writes it)
        self._thread = threading.Thread(target=self._run, name="start-preparer", daemon=True)
        self._thread.start()

    def submit(self, place: int, command: Start, epoch: int) -> bool:
        if self._busy_since is not None:
            return False
        self._busy_since = time.monotonic()
        self._work.put((place, command, epoch))
        return True

    def busy_for(self) -> float:
        """Seconds the Start under preparation has taken so far (0 if none)."""
        return 0.0 if self._busy_since is None else time.monotonic() - self._busy_since

    def take(self) -> tuple | None:
        try:
            ready = self._done.get_nowait()
        except queue.Empty:
            return None
        self._busy_since = None
        return ready

    def close(self) -> None:
        self._work.put(None)
        self._thread.join(timeout=5.0)

    def _run(self) -> None:
        ordinary_scheduling()  # milliseconds of Python per Start: not at the loop's priority
        while (item := self._work.get()) is not None:
            place, command, epoch = item
            try:
                prepared = self._core.prepare_start(command, epoch)
            except Exception as error:  # a bug must not end the thread: refuse, say why
                prepared = f"start refused: {type(error).__name__}: {error}"
            self._done.put((place, prepared))


def _close(driver: Driver) -> bool:
    """Close the driver (the plant is left without tension); False: do not step it again."""
    try:
        driver.close()
    except Exception:  # already failed: nothing more can be done from here
        pass
    return False


def _sleep_until(deadline: float, stop: threading.Event, emergency: threading.Event) -> None:
    """Sleep to ``deadline``, waking early for a stop or an emergency stop (at a low rate a
    period is long: the E-stop must not wait for it)."""
    while not emergency.is_set():
        left = deadline - time.monotonic()
        if left <= 0.0 or stop.wait(min(left, 0.05)):  # slices: an E-stop waits <= 50 ms
            return
