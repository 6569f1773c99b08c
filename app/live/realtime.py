"""What the platform offers the control loop's thread, where it is allowed (issue: the loop keeps
its rate while browsers, a console and Rerun share the machine).

* ``SCHED_FIFO`` (Linux, with CAP_SYS_NICE or root): the loop's thread runs as soon as it is
  woken, ahead of every ordinary process, instead of waiting for the fair scheduler to give it a
  slice among a busy machine's runnable tasks. The loop sleeps most of each period, so it takes
  little; the kernel's real-time throttling (95 % of each second by default) still leaves the
  rest of the machine time should a cycle ever overrun for good. Threads started afterwards
  inherit it, and that is kept on purpose for zenoh's: its transmission and reception threads
  (``tx-*``, ``rx-*``) start when a link comes up, and starved on a busy machine they let the
  link's lease expire, so that the core would see the console in control as lost (and a console
  the core). The one thread of ours that computes for milliseconds, the Start preparer, makes
  itself ordinary (``ordinary_scheduling``).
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

FIFO_PRIORITY = 10  # of 1..99: above every ordinary task, below the kernel's own RT threads


def prioritise_this_thread(policy: str = "auto") -> str:
    """Raise the calling thread's scheduling as ``policy`` asks ("auto": SCHED_FIFO if allowed,
    else a nice of -10 if allowed, else unchanged; "fifo": SCHED_FIFO or an OSError; "normal":
    unchanged). Returns what it got, in words."""
    if policy == "normal":
        return "ordinary scheduling (--scheduling normal)"
    if policy not in ("auto", "fifo"):
        raise ValueError(f"scheduling policy must be auto, fifo or normal, got {policy[:32]!r}")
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


def ordinary_scheduling() -> None:
    """Give the calling thread the ordinary policy and nice 0 (a thread started by the loop's
    inherits the loop's raised scheduling); where that is not allowed, leave it."""
    try:
        if hasattr(os, "sched_setscheduler"):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.setpriority(os.PRIO_PROCESS, 0, max(os.getpriority(os.PRIO_PROCESS, 0), 0))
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
