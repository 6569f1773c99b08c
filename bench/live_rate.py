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
import os
import socket
import subprocess
import sys
import tempfile
import time


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--controller", default="AFSMC")
    parser.add_argument("--scheduling", choices=("auto", "fifo", "normal"), default="auto")
    args = parser.parse_args()
    from app.wire.bus import ZenohBus
    from app.wire.messages import Mode, Start, Status, TakeControl, decode, encode, keys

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
        states, statuses = [0], []
        peer.subscribe(names["state"], lambda key, payload: states.__setitem__(0, states[0] + 1))
        peer.subscribe(names["status"], lambda key, payload: statuses.append(
            decode(payload, expect=Status)))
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
        time.sleep(2.0)  # the first statuses of the run
        start, states[0] = time.monotonic(), 0
        missed_before = statuses[-1].late_cycles
        time.sleep(args.seconds)
        elapsed = time.monotonic() - start
        last = statuses[-1]
        missed = last.late_cycles - missed_before
        load = os.getloadavg()
        p50, p99, latest = last.lateness_ms
        print(f"tdcr core {args.rate:g} Hz, {args.controller}, {elapsed:.0f} s of a run, "
              f"scheduling {args.scheduling}: {missed} control periods missed "
              f"({missed / (elapsed * last.rate_hz) * 100:.3f} %), "
              f"{states[0] / elapsed:.0f} states/s received; cycle start lateness since the "
              f"core started p50 {p50:.3f} ms, p99 {p99:.3f} ms, max {latest:.3f} ms; mode "
              f"{last.mode.value}; load average {load[0]:.2f} / {load[1]:.2f} (1 / 5 min) on "
              f"{os.cpu_count()} cores")
    finally:
        if peer is not None:
            peer.close()
        core.terminate()
        try:
            core.wait(timeout=30)
        except subprocess.TimeoutExpired:
            core.kill()


if __name__ == "__main__":
    main()
