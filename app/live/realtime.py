"""What the platform offers the control loop's thread, where it is allowed (issue: the loop keeps
its rate while browsers, a console and Rerun share the machine).

* ``SCHED_FIFO`` (Linux, with CAP_SYS_NICE or root): the loop's thread runs as soon as it is
  woken, ahead of every ordinary process, instead of waiting for the fair scheduler to give it a
  slice among a busy machine's runnable tasks. The loop sleeps most of each period, so it takes
  little; the kernel's real-time throttling (95 % of each second by default) still leaves the
  rest of the machine time should a cycle ever overrun for good. Threads the loop's thread
  starts afterwards inherit it; the one of ours that computes for milliseconds, the Start
  preparer, makes itself ordinary (``ordinary_scheduling``).
* zenoh's transmission and reception threads (``tx-*``, ``rx-*``) at the loop's priority
  (``BusThreads``). They start when a link comes up, from zenoh's own runtime threads, so they
  do not inherit the loop's policy (``bench/live_rate.py`` lists them: SCHED_OTHER). The loop's
  ``put`` of each state hands it to the ``tx`` thread; an ordinary ``tx`` thread preempted on a
  busy machine held the loop up with it: at 1 kHz with a console, Rerun and a browser page at a
  load of 8-10, 1.1 % and 0.8 % of the periods missed, and 0.11 % with both at SCHED_FIFO
  (``bench/live_rate.py --zenoh-fifo``, docs/live-timing.md). Starved, they also let a link's
  lease expire (the core would see the console in control as lost), and ``rx`` carries the
  emergency stop. Their Python work per message is bounded (a decode, a queue put; a flood is
  dropped at the inbox), and the kernel's throttling still leaves the machine 5 %.
* Otherwise a lower nice value where allowed (inherited the same way), else nothing (said so).
* a short interpreter switch interval, so that the loop gets the GIL soon while a Start is
  prepared on another thread;
* ``gc.freeze()`` after the kernels have loaded: everything allocated so far moves to the
  permanent generation, so the collector's full passes no longer walk the warm-up's objects
  inside a cycle.

``bench/console_redraw.py --scheduling`` measures what they buy (docs: README, "The loop's
timing").
"""

from __future__ import annotations

import gc
import os
import sys
import threading

FIFO_PRIORITY = 10  # of 1..99: above every ordinary task, below the kernel's own RT threads


def prioritise_this_thread(policy: str = "auto") -> str:
    """Raise the calling thread's scheduling as ``policy`` asks ("auto": SCHED_FIFO if allowed,
    else a nice of -10 if allowed, else unchanged; "fifo": SCHED_FIFO or an OSError; "normal":
    unchanged). Returns what it got, in words."""
    if policy == "normal":
        return "ordinary scheduling (--scheduling normal)"
    if policy not in ("auto", "fifo"):
        raise ValueError(f"scheduling policy must be auto, fifo or normal, got {policy[:32]!r}")
    global _ordinary_nice
    _ordinary_nice = os.getpriority(os.PRIO_PROCESS, 0)  # what ``ordinary_scheduling`` restores
    fifo = getattr(os, "SCHED_FIFO", None)
    if fifo is not None:
        try:
            os.sched_setscheduler(0, fifo, os.sched_param(FIFO_PRIORITY))
            return f"SCHED_FIFO priority {FIFO_PRIORITY} for the loop's thread"
        except OSError as error:
            if policy == "fifo":
                raise OSError(f"SCHED_FIFO for the control loop was refused ({error.strerror}): "
                              "run with CAP_SYS_NICE, or --scheduling auto") from None
    elif policy == "fifo":
        raise OSError("SCHED_FIFO is not offered on this platform: use --scheduling auto")
    try:
        os.setpriority(os.PRIO_PROCESS, 0, -10)
        return "nice -10 (SCHED_FIFO not allowed)"
    except (OSError, AttributeError):
        return "ordinary scheduling (neither SCHED_FIFO nor a lower nice value is allowed)"


_ordinary_nice = 0  # the loop's thread's nice before it was raised (the process's own)


def ordinary_scheduling() -> None:
    """Give the calling thread the ordinary policy and the nice the loop's thread had before it
    was raised (0 if it never was; a thread started by the loop's inherits the loop's raised
    scheduling), never a higher priority than it has; where that is not allowed, leave it."""
    try:
        if hasattr(os, "sched_setscheduler"):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.setpriority(os.PRIO_PROCESS, 0, max(os.getpriority(os.PRIO_PROCESS, 0),
                                               _ordinary_nice))
    except (OSError, AttributeError):  # (lowering one's own priority is always allowed on Linux)
        pass


def switch_threads_often(interval: float = 0.5e-3) -> None:
    """Let a thread that wants the interpreter (the loop) have it within ``interval`` s of
    asking, instead of the default 5 ms, while another thread (a Start being prepared) computes
    in Python: at 1 kHz, 5 ms is five missed cycles."""
    sys.setswitchinterval(interval)


def freeze_heap() -> None:
    """Move every object allocated so far out of the collector's way (``gc.freeze``)."""
    gc.collect()
    gc.freeze()


BUS_THREADS = ("tx-", "rx-")  # zenoh's transmission and reception threads, by name
FOLLOW_PERIOD = 1.0  # s between two looks for new bus threads (a link comes up: new ones)


class BusThreads:
    """Gives this process's zenoh ``tx-*`` / ``rx-*`` threads SCHED_FIFO at the loop's priority,
    now and, on a thread of its own (ordinary scheduling), every ``FOLLOW_PERIOD`` s for those a
    new link starts, until :meth:`close`. ``raised`` counts the threads raised so far."""

    def __init__(self, priority: int = FIFO_PRIORITY, period: float = FOLLOW_PERIOD) -> None:
        self.priority, self.raised = priority, 0
        self._done: set[int] = set()
        self._stop = threading.Event()
        self.raise_new()
        self._thread = threading.Thread(target=self._follow, args=(period,),
                                        name="bus-thread-priority", daemon=True)
        self._thread.start()

    def raise_new(self) -> int:
        """Raise the bus threads not raised yet; how many it raised now."""
        count = 0
        for tid in bus_threads():
            if tid in self._done:
                continue
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(self.priority))
            except OSError:  # it ended meanwhile (or it is not allowed: then none is)
                continue
            self._done.add(tid)
            count += 1
        self.raised += count
        return count

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def _follow(self, period: float) -> None:
        ordinary_scheduling()  # (started by the loop's thread: it would inherit the loop's)
        while not self._stop.wait(period):
            self.raise_new()


def bus_threads() -> list[int]:
    """The ids of this process's threads whose names are zenoh's ``tx-*`` and ``rx-*``."""
    found = []
    try:
        tasks = os.listdir("/proc/self/task")
    except OSError:  # not Linux
        return found
    for task in tasks:
        try:
            with open(f"/proc/self/task/{task}/comm") as f:
                name = f.read().strip()
        except OSError:  # it ended meanwhile
            continue
        if name.startswith(BUS_THREADS):
            found.append(int(task))
    return found


def follow_bus_threads() -> BusThreads | None:
    """``BusThreads`` at the calling thread's priority where it runs SCHED_FIFO, else None (an
    ordinary loop has no priority to share)."""
    if not hasattr(os, "sched_getscheduler") or os.sched_getscheduler(0) != os.SCHED_FIFO:
        return None
    return BusThreads(os.sched_getparam(0).sched_priority)
