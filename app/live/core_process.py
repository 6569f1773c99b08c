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
from typing import Callable

import msgspec
import numpy as np

from drivers.base import Driver, SensorFrame

from app.live.core import ControlCore
from app.live.realtime import ordinary_scheduling
from app.wire.bus import Bus
from app.wire.messages import (CONSOLE_NAME, EmergencyStop, Jog, ProtocolError, ReleaseControl,
                               Reset, SetLoad, Start, Status, Stop, TakeControl, decode, encode,
                               keys)

COMMANDS = (Start, Stop, Jog, EmergencyStop, Reset, TakeControl, ReleaseControl, SetLoad)
STATUS_PERIOD = 1.0  # s
COMMANDS_PER_CYCLE = 16  # inbox items handled per cycle, at most (one Start among them)
INBOX_LIMIT = 256  # items waiting, at most: beyond, an arrival is dropped and counted


def serve(core: ControlCore, driver: Driver, bus: Bus, *, arm: str = "tdcr",
          stop: threading.Event | None = None, max_cycles: int | None = None,
          pace: bool = True, report: Callable[[Status], None] | None = None,
          prepare_apart: bool | None = None) -> None:
    """Run until ``stop`` is set (or ``max_cycles`` have run); always leaves the driver closed
    and the run log closed. ``pace=False`` runs the cycles back to back (simulation tests).
    ``report`` also gets every status whose mode or message changed (the terminal's log).
    ``prepare_apart``: prepare a Start on its own thread (default: when paced; unpaced, in
    the cycle, so that a simulation test's cycles are deterministic)."""
    prepare_apart = pace if prepare_apart is None else prepare_apart
    stop = stop or threading.Event()
    names = keys(arm)
    inbox: queue.Queue = queue.Queue(maxsize=INBOX_LIMIT)
    # consoles' liveliness apart: never dropped (one event per token change), all taken each
    # cycle, so a flood cannot hide that the console in control went
    alive_events: queue.SimpleQueue = queue.SimpleQueue()
    arrivals = itertools.count(1)  # every command's place in line (the bus threads number them)
    last_estop = [0]  # the place of the latest emergency stop
    dropped = [0]  # arrivals the full inbox refused, since the last status said so
    ignored = [0]  # commands from consoles not in control, dropped on arrival
    dropped_lock = threading.Lock()
    last_said = None

    def deliver(item: tuple) -> None:  # on the bus's thread: never blocks, never grows
        try:
            inbox.put_nowait(item)
        except queue.Full:
            with dropped_lock:
                dropped[0] += 1

    def publish_status() -> None:
        nonlocal last_said
        for status in core.statuses():  # each message said since the last, once
            bus.publish(names["status"], encode(status))
            if report is not None and (status.mode, status.message) != last_said:
                last_said = (status.mode, status.message)
                report(status)
    emergency = threading.Event()  # seen on arrival: it also ends a driver's long reset

    def on_command(key: str, payload: bytes) -> None:  # decoded once, here, on arrival
        on_estop = key == names["estop"]
        try:
            command = decode(payload, key=key, expect=(EmergencyStop,) if on_estop
                             else COMMANDS)
        except ProtocolError as error:
            if on_estop:  # the key means "stop" whatever came with it: fail safe, say what
                command = EmergencyStop(console="(undecodable emergency stop)")
            deliver(("refused", key, error))
            if not on_estop:
                return
        if key != names["command"] and not on_estop and not isinstance(command, EmergencyStop):
            # A put on a wildcard (ARM/*, ARM/**) reaches these subscribers with its own key,
            # and the bus's access control, which denies a watcher's put on the exact key only,
            # lets it through: commands are taken on the exact key alone (an E-stop from any).
            deliver(("refused", key, ProtocolError(
                f"{key[:64]!r}: commands are taken on {names['command']!r} only")))
            return
        place = next(arrivals)
        if isinstance(command, EmergencyStop):
            last_estop[0] = max(last_estop[0], place)  # a Reset sent before it must not undo it
            emergency.set()  # taken first in the next cycle, even when the inbox is full
        elif not core.may_command(command):  # a watching console's flood never queues
            with dropped_lock:
                ignored[0] += 1
            return
        deliver(("command", place, command))

    preparer = _StartPreparer(core) if prepare_apart else None
    bus.subscribe(names["command"], on_command)
    bus.subscribe(names["estop"], on_command)  # (its own key: see messages.keys)
    console_token = re.compile(re.escape(names["alive_console"]) + r"/" + CONSOLE_NAME)

    def on_alive(key: str, alive: bool) -> None:  # a wildcard token names no console
        if console_token.fullmatch(key):
            alive_events.put((key, alive))

    bus.watch_alive(names["alive_console"] + "/*", on_alive)
    bus.declare_alive(f"{names['alive_core']}/{os.getpid()}")  # who started it can tell
    dt = core.dt
    driver_ok = True
    last_status = -float("inf")
    cycles = 0
    late_seen = 0
    # a rig's reset holds the arm for seconds: a stop or an emergency stop ends that too
    driver.interrupt_with(lambda: stop.is_set() or emergency.is_set())
    core.load_switchable = hasattr(driver, "set_load")  # (the status says the load in force)
    try:
        if driver.paces:  # a real plant's reset holds the arm for seconds first: say so
            core.resetting()
            publish_status()
        try:
            frame = driver.reset()
            if driver.paces:
                core.reset_driver()
        except Exception as error:  # e.g. the rig is off: come up in FAULT, a Reset retries
            core.fault(f"driver reset failed: {type(error).__name__}: {error}")
            driver_ok = _close(driver)
            frame = SensorFrame(t=0.0, q=np.zeros(2), dq=np.zeros(2), tensions=np.zeros(4),
                                tip=None)
        deadline = time.monotonic()
        lateness = math.nan  # how late this cycle started against its deadline (s)
        while not stop.is_set() and (max_cycles is None or cycles < max_cycles):
            core.clock(time.monotonic(), lateness)
            lateness = math.nan  # (unless the pacing below measures the next one)
            # 1. what arrived: an emergency stop before anything else, then a bounded share
            while True:  # every liveliness change first: who may command is known
                try:
                    key, alive = alive_events.get_nowait()
                except queue.Empty:
                    break
                core.console_seen(key.rsplit("/", 1)[-1], alive)
            if emergency.is_set():
                emergency.clear()
                core.handle(EmergencyStop(console="(first in line)"))
            started = False
            if preparer is not None:  # a Start prepared meanwhile: now, at a cycle boundary
                ready = preparer.take()
                if ready is not None:
                    place, prepared = ready
                    if place < last_estop[0]:
                        core.refuse("start refused: an emergency stop came after it")
                    else:
                        core.begin(prepared)
            for _ in range(COMMANDS_PER_CYCLE):
                try:
                    kind, key, value = inbox.get_nowait()
                except queue.Empty:
                    break
                if kind == "refused":
                    core.refuse(f"command refused: {value}")
                    continue
                command = value
                if not core.obeys(command):  # (said in the status)
                    continue
                if isinstance(command, Start) and preparer is not None:
                    if (core.start_refusal(command) is None
                            and not preparer.submit(key, command, core.epoch)):
                        core.refuse("start refused: another Start is being prepared "
                                    f"(for {preparer.busy_for():.1f} s)")
                    continue
                if isinstance(command, Start):
                    if started:  # its checks cost milliseconds: one per cycle
                        core.refuse("start refused: another Start came in the same cycle")
                        continue
                    started = True
                if isinstance(command, SetLoad):  # the driver's, if it has one to switch
                    if core.accepts_load(command, hasattr(driver, "set_load")):
                        try:
                            driver.set_load(command.grams * 1e-3, command.mode)
                        except Exception as error:  # stay up and safe, say why
                            core.refuse(f"load failed: {type(error).__name__}: {error}")
                    continue
                if isinstance(command, Reset) and key < last_estop[0]:
                    core.refuse("reset refused: an emergency stop came after it")
                    continue
                if isinstance(command, Reset):
                    if core.accepts_reset():
                        core.resetting()  # the console sees it before a rig's hold begins
                        publish_status()
                        try:
                            frame, driver_ok = driver.reset(), True
                            if core.removes_load_on_reset():  # (ControlCore says why)
                                driver.set_load(0.0, "constant")
                            late_seen = driver.late_cycles
                            core.reset_driver()
                        except Exception as error:  # any driver failure: stay safe, say why
                            core.fault(f"driver reset failed: {type(error).__name__}: {error}")
                            driver_ok = _close(driver)
                elif not isinstance(command, EmergencyStop):  # (taken first, above)
                    core.handle(command)
            with dropped_lock:
                count, dropped[0] = dropped[0], 0
                others, ignored[0] = ignored[0], 0
            if others:
                core.refuse(f"{others} command{'s' if others > 1 else ''} from consoles not in "
                            f"control ignored ({core.operator or 'none'} is)")
            if count:  # said last, so that it is what this cycle's status says
                core.refuse(f"{count} command{'s' if count > 1 else ''} dropped: more than "
                            f"{INBOX_LIMIT} were waiting (a flood?)")
            # 2. the controller's cycle
            tensions, state = core.cycle(frame)
            # 3. the driver
            if driver_ok:
                try:
                    frame = driver.step(tensions)
                except Exception as error:  # any driver failure: stay safe, say why
                    core.fault(f"driver: {type(error).__name__}: {error}")
                    driver_ok = _close(driver)
            if not driver_ok:  # keep the clock going on the last frame
                frame = msgspec.structs.replace(frame, t=frame.t + dt)
            # 4. publish
            bus.publish(names["state"], encode(state))
            now = time.monotonic()
            if core.status_changed or now - last_status >= STATUS_PERIOD:
                publish_status()
                last_status = now
            cycles += 1
            # 5. pace
            if driver.paces and driver_ok:  # a closed driver waits no more: the loop paces
                for _ in range(max(driver.late_cycles - late_seen, 0)):
                    core.late()
                late_seen = driver.late_cycles
                deadline = time.monotonic()  # the loop's own schedule, should the driver close
                continue
            if not pace:
                continue
            if cycles == 1:  # the first cycle loads the compiled kernels: the schedule starts now
                deadline = time.monotonic()
            deadline += dt
            now = time.monotonic()
            if now > deadline + dt:  # every period it missed counts, not the one event
                core.late(int((now - deadline) / dt), now - deadline)
                lateness, deadline = now - deadline, now
            elif deadline > now:
                _sleep_until(deadline, stop, emergency)
                lateness = time.monotonic() - deadline
            else:
                lateness = now - deadline
    finally:
        if driver_ok:  # first: whatever else fails below, the plant is left without tension
            _close(driver)
        if preparer is not None:
            preparer.close()
        core.shutdown()
        try:
            bus.publish(names["status"], encode(msgspec.structs.replace(
                core.status(), message="control core stopped")))
        finally:
            bus.close()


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
