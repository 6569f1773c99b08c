"""Does the live core keep its rate? ``tdcr core`` on the simulated rig, a long run under way, at
each of ``--rates``, optionally with a console attached (``--console``: ``tdcr console
--no-core`` on the core's bus, streaming to Rerun with ``--rerun``), a browser page of that
console (``--browser``: Debian's chromium, headless, through Playwright) and CPU hogs at
ordinary priority (``--hogs N``: other processes loading the machine).

For each rate it starts ``tdcr core`` on a free loopback port, the console and the page if
asked, joins the core's bus as a console of its own (its liveliness token, take control, start
``--controller`` on the circle for 20 periods that outlast the window) and for ``--seconds`` listens: the states
received per second, the control periods the core missed (``Status.late_cycles``) over that
time and their share, and the core's cycle-start lateness (p50 / p99 / max, since the core
started), with the machine's load average. Then a table of the rates. Everything it started is
stopped by PID after each rate.

    python bench/live_rate.py [--rates 60,1000] [--seconds 60] [--controller AFSMC]
                              [--scheduling auto|fifo|normal] [--console] [--rerun]
                              [--browser] [--hogs N] [--records DIR]

The figure docs quote (README, "The loop's timing"): ``--rates 60,1000 --seconds 180 --console
--rerun --browser`` on an otherwise idle machine, and again with ``--hogs 2``.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import ExitStack

from live_figures import (CHROMIUM_ARGS, Window, console_page, cpu_steal, free_port,
                          stop_with_children, thread_census, threads_of)

HOG = "while True: pass"  # one CPU's worth of ordinary-priority work


def measure_rate(args: argparse.Namespace, rate: float, stack: ExitStack) -> dict:
    """One rate: the core (and what else was asked for) started, measured, and stopped by
    ``stack``; the figures."""
    from app.wire.bus import ZenohBus
    from app.wire.messages import Mode, Start, TakeControl, encode, keys

    names, bus = keys(), f"tcp/127.0.0.1:{free_port()}"
    records = tempfile.mkdtemp(prefix="tdcr-bench-", dir=args.records)
    core = subprocess.Popen([sys.executable, "-m", "app.cli", "core", "--listen", bus,
                             "--rate", repr(rate), "--scheduling", args.scheduling,
                             "--record", records],
                            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    stack.callback(stop_with_children, core)
    peer = None
    deadline = time.monotonic() + 600.0  # (a first run compiles the kernels)
    while True:  # the core binds its port once its kernels are loaded
        try:
            peer = ZenohBus(connect=bus)
            break
        except Exception:
            if time.monotonic() > deadline or core.poll() is not None:
                raise
            time.sleep(0.5)
    stack.callback(peer.close)
    window = Window(peer, names["state"], names["status"])
    statuses = window.statuses

    def wait_for(condition, what: str, timeout: float = 120.0) -> None:
        end = time.monotonic() + timeout
        while not (statuses and condition(statuses[-1])):
            if time.monotonic() > end or core.poll() is not None:
                raise SystemExit(f"no {what}: last status {statuses[-1] if statuses else None}")
            time.sleep(0.05)

    wait_for(lambda s: True, "status", timeout=600.0)
    attached = []
    if args.console:
        page_port = free_port()
        console = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "console", "--no-core", "--bus", bus,
             "--port", str(page_port), "--record", records, "--rate", repr(rate),
             *(["--rerun-port", str(free_port())] if args.rerun else [])],
            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        stack.callback(stop_with_children, console)
        attached.append("a console" + (" streaming to Rerun" if args.rerun else ""))
        if args.browser:
            attached.append(open_page(page_port, stack))
    name = "bench"
    peer.declare_alive(f"{names['alive_console']}/{name}")
    while not (statuses and statuses[-1].operator == name):
        peer.publish(names["command"], encode(TakeControl(console=name)))
        time.sleep(0.5)
        wait_for(lambda s: True, "status")
    # 20 periods (a Start's most) that outlast the window: a run is under way, and recorded,
    # from its first second to its last (a 6 s period at least)
    period = max(6.0, (args.seconds + 15.0) / 20)
    peer.publish(names["command"], encode(Start(console=name, controller=args.controller,
                                                trajectory="circle", period=period, cycles=20)))
    wait_for(lambda s: s.mode == Mode.RUNNING, "run")
    for _ in range(args.hogs):
        hog = subprocess.Popen([sys.executable, "-c", HOG])
        stack.callback(stop_with_children, hog)
    if args.hogs:
        attached.append(f"{args.hogs} CPU hog{'s' if args.hogs > 1 else ''}")
    if args.zenoh_fifo:  # the experiment: the core's zenoh threads at the loop's priority
        for tid, (thread, _, _) in threads_of(core.pid).items():
            if thread.startswith(("tx-", "rx-")):
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(10))
        attached.append("the core's zenoh tx/rx threads SCHED_FIFO")
    threads, steal, start = threads_of(core.pid), cpu_steal(), time.monotonic()
    figures = window.figures(args.seconds)
    elapsed = time.monotonic() - start
    stolen = [b - a for a, b in zip(steal, cpu_steal())]
    figures["attached"] = ", ".join(attached) or "nothing else"
    figures["steal"] = stolen[0] / max(stolen[1], 1)
    figures["threads"] = thread_census(threads, threads_of(core.pid), elapsed)
    print(f"tdcr core {rate:g} Hz, {args.controller}, scheduling {args.scheduling}, with "
          f"{figures['attached']}, a run under way for {figures['words']}; CPU steal "
          f"{figures['steal'] * 100:.2f} %; the core's threads: {figures['threads']}", flush=True)
    return figures


def open_page(port: int, stack: ExitStack) -> str:
    """A headless chromium page of the console on ``port``, kept open by ``stack``."""
    chromium = shutil.which("chromium")
    if chromium is None:
        sys.exit("--browser needs Debian's chromium (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    playwright = stack.enter_context(sync_playwright())
    browser = playwright.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
    stack.callback(browser.close)
    page = console_page(browser, port)
    page.get_by_text(re.compile(r"^(IDLE|HOLD|APPROACH|RUNNING) - ")).first.wait_for(
        timeout=300_000)
    return "a browser page of it"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rates", default="60,1000", help="control rates (Hz), comma-separated")
    parser.add_argument("--rate", type=float, help="one rate (instead of --rates)")
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--controller", default="AFSMC")
    parser.add_argument("--scheduling", choices=("auto", "fifo", "normal"), default="auto")
    parser.add_argument("--console", action="store_true",
                        help="attach a console (tdcr console --no-core) to the core's bus")
    parser.add_argument("--rerun", action="store_true",
                        help="the console streams the states to Rerun (--rerun-port)")
    parser.add_argument("--browser", action="store_true",
                        help="open a headless chromium page of the console")
    parser.add_argument("--hogs", type=int, default=0,
                        help="CPU-bound processes at ordinary priority during the measurement")
    parser.add_argument("--records", default=None,
                        help="the folder the run logs go in (default: the system's temporary "
                             "one; /dev/shm: a run log that never waits for a disk)")
    parser.add_argument("--zenoh-fifo", action="store_true",
                        help="an experiment: give the core's zenoh tx/rx threads SCHED_FIFO "
                             "(as root) once the run is under way")
    args = parser.parse_args()
    if (args.rerun or args.browser) and not args.console:
        parser.error("--rerun and --browser need --console")
    rates = [args.rate] if args.rate else [float(r) for r in args.rates.split(",")]
    rows = []
    for rate in rates:
        with ExitStack() as stack:
            rows.append((rate, measure_rate(args, rate, stack)))
    print(f"\n{'rate':>6} {'missed':>7} {'share':>8} {'lateness p50':>13} {'p99':>8} "
          f"{'max (ms)':>9} {'states/s':>9}  load 1 / 5 min, with")
    for rate, f in rows:
        late = f["lateness_ms"] or (float("nan"),) * 3
        print(f"{rate:6g} {f['missed']:7d} {f['share'] * 100:7.3f}% {late[0]:13.3f} "
              f"{late[1]:8.3f} {late[2]:9.3f} {f['states_per_s']:9.1f}  {f['load'][0]:.2f} / "
              f"{f['load'][1]:.2f} on {os.cpu_count()} cores, {f['attached']}")


if __name__ == "__main__":
    main()
