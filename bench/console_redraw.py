"""Does a console redrawing for several browsers slow the control core? (issue: the loop keeps its
rate with the page open.)

Starts ``tdcr console`` with its own core on free loopback ports, opens ``--browsers`` pages of
it in Debian's chromium (Playwright), takes control from the first, starts a long run, and for
``--seconds`` listens on the bus as a further peer: it prints the states received per second and
the core's missed control periods (``Status.late_cycles``) over that time, with the machine's
load average. Run it on an otherwise idle machine for the figure that counts; everything it
started is stopped by PID at the end.

    python bench/console_redraw.py [--browsers 3] [--seconds 300] [--scheduling auto|normal]
                                   [--rate 1000] [--rerun]
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile

from live_figures import CHROMIUM_ARGS, Window, console_page, free_port, stop_with_children


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--browsers", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=300.0)
    parser.add_argument("--scheduling", choices=("auto", "fifo", "normal"), default="auto",
                        help="the core loop's scheduling (tdcr core --scheduling)")
    parser.add_argument("--rate", type=float, default=60.0, help="the control rate (Hz)")
    parser.add_argument("--rerun", action="store_true",
                        help="the console also streams every state to Rerun (--rerun-port)")
    args = parser.parse_args()
    chromium = shutil.which("chromium")
    if chromium is None:
        sys.exit("needs Debian's chromium (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    from app.wire.bus import ZenohBus

    port, bus = free_port(), f"tcp/127.0.0.1:{free_port()}"
    records = tempfile.mkdtemp(prefix="tdcr-bench-")
    console = subprocess.Popen([sys.executable, "-m", "app.cli", "console", "--port", str(port),
                                "--bus", bus, "--record", records,
                                "--scheduling", args.scheduling, "--rate", repr(args.rate),
                                *(["--rerun-port", str(free_port())] if args.rerun else [])],
                               stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    peer = None
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            pages = [console_page(browser, port) for _ in range(args.browsers)]
            first = pages[0]
            first.get_by_text(re.compile(r"^IDLE - ")).first.wait_for(timeout=300_000)
            first.get_by_role("button", name="Take control").click()
            first.get_by_text("this console is in control").wait_for(timeout=60_000)
            first.get_by_label("Cycles", exact=True).fill("20")
            first.get_by_role("button", name="Start").click()
            first.get_by_text(re.compile(r"^RUNNING - ")).first.wait_for(timeout=120_000)
            peer = ZenohBus(connect=bus)
            figures = Window(peer).measure(args.seconds)
            print(f"{args.rate:g} Hz, {args.browsers} browsers{', Rerun' if args.rerun else ''}, "
                  f"scheduling {args.scheduling}, {figures}")
            browser.close()
    finally:
        if peer is not None:
            peer.close()
        stop_with_children(console)  # and the core it started


if __name__ == "__main__":
    main()
