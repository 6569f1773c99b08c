"""Screenshots of the console as a new operator sees it, in headless chromium: `tdcr console`
(its own core, the live simulator) on loopback, the page opened at a laptop's size, before and
while a run is on. Prints the PNGs' paths; look at them.

    python bench/console_screens.py --out /tmp/screens [--width 1400 --height 1500]
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from live_figures import CHROMIUM_ARGS, console_page, free_port, stop_with_children


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "screens")
    parser.add_argument("--width", type=int, default=1400)
    parser.add_argument("--height", type=int, default=1500)
    parser.add_argument("--run-seconds", type=float, default=8.0,
                        help="s of the run before its screenshot")
    args = parser.parse_args()
    from playwright.sync_api import expect, sync_playwright

    args.out.mkdir(parents=True, exist_ok=True)
    port, bus = free_port(), f"tcp/127.0.0.1:{free_port()}"
    with tempfile.TemporaryDirectory() as runs:
        console = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "console", "--port", str(port), "--bus", bus,
             "--record", runs], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path="/usr/bin/chromium",
                                            args=CHROMIUM_ARGS)
                try:
                    page = console_page(browser, port)
                    page.set_viewport_size({"width": args.width, "height": args.height})
                    page.get_by_text(re.compile(r"^IDLE - ")).first.wait_for(timeout=300_000)
                    shot(page, args.out / "idle.png")
                    page.get_by_role("button", name="Take control").click(timeout=300_000)
                    start = page.get_by_role("button", name="Start")
                    expect(start).to_be_enabled(timeout=300_000)
                    start.click(timeout=300_000)
                    page.get_by_text(re.compile(r"^RUNNING - ")).first.wait_for(
                        timeout=300_000)
                    time.sleep(args.run_seconds)
                    shot(page, args.out / "running.png")
                    page.get_by_role("button", name="EMERGENCY STOP").click(timeout=300_000)
                    page.get_by_text(re.compile(r"^RELAXED - ")).first.wait_for(
                        timeout=300_000)
                    time.sleep(args.run_seconds)  # the window full of RELAXED's zeros
                    shot(page, args.out / "relaxed.png")
                finally:
                    browser.close()
        finally:
            stop_with_children(console)
    return 0


def shot(page, path: Path) -> None:
    page.screenshot(path=str(path), timeout=180_000)
    print(path, flush=True)


if __name__ == "__main__":
    sys.exit(main())
