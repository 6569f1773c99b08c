"""Does the live core keep its rate? ``tdcr core`` at ``--rate`` on the simulated rig, a long
run under way, no browser (``bench/console_redraw.py`` adds the console and its pages).

Starts ``tdcr core`` on a free loopback port, joins its bus as a console (its liveliness token,
take control, start ``--controller`` on the circle for 20 periods), and for ``--seconds``
listens: it prints the states received per second, the control periods the core missed
(``Status.late_cycles``) over that time and their share, and the core's cycle-start lateness
(p50 / p99 / max, since the core started), with the machine's load average. Everything it
started is stopped by PID at the end.

    python bench/live_rate.py [--rate 1000] [--seconds 60] [--controller AFSMC]
                              [--scheduling auto|fifo|normal]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time

from live_figures import Window, free_port, stop_with_children


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--controller", default="AFSMC")
    parser.add_argument("--scheduling", choices=("auto", "fifo", "normal"), default="auto")
    args = parser.parse_args()
    from app.wire.bus import ZenohBus
    from app.wire.messages import Mode, Start, TakeControl, encode, keys

    names, bus = keys(), f"tcp/127.0.0.1:{free_port()}"
    core = subprocess.Popen([sys.executable, "-m", "app.cli", "core", "--listen", bus,
                             "--rate", repr(args.rate), "--scheduling", args.scheduling,
                             "--record", tempfile.mkdtemp(prefix="tdcr-bench-")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    peer = None
    try:
        deadline = time.monotonic() + 600.0  # (a first run compiles the kernels)
        while True:  # the core binds its port once its kernels are loaded
            try:
                peer = ZenohBus(connect=bus)
                break
            except Exception:
                if time.monotonic() > deadline or core.poll() is not None:
                    raise
                time.sleep(0.5)
        window = Window(peer, names["state"], names["status"])
        statuses = window.statuses
        console = "bench"
        peer.declare_alive(f"{names['alive_console']}/{console}")

        def wait_for(condition, what: str, timeout: float = 120.0) -> None:
            end = time.monotonic() + timeout
            while not (statuses and condition(statuses[-1])):
                if time.monotonic() > end or core.poll() is not None:
                    raise SystemExit(f"no {what}: last status "
                                     f"{statuses[-1] if statuses else None}")
                time.sleep(0.05)

        wait_for(lambda s: True, "status", timeout=600.0)
        while not (statuses and statuses[-1].operator == console):
            peer.publish(names["command"], encode(TakeControl(console=console)))
            time.sleep(0.5)
            wait_for(lambda s: True, "status")
        peer.publish(names["command"], encode(Start(console=console, controller=args.controller,
                                                    trajectory="circle", period=6.0,
                                                    cycles=20)))
        wait_for(lambda s: s.mode == Mode.RUNNING, "run")
        figures = window.measure(args.seconds)
        print(f"tdcr core {args.rate:g} Hz, {args.controller}, scheduling {args.scheduling}, "
              f"a run under way for {figures}")
    finally:
        if peer is not None:
            peer.close()
        stop_with_children(core)


if __name__ == "__main__":
    main()
