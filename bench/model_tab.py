"""How long the console's Model tab takes to answer, as an operator sees it, in headless
Chromium on ``tdcr console --plant mujoco``: from the page saying RUNNING to the health's
verdict "kinematic residual ... beyond noise", and from pressing "Analyse run" to the answer in
the page. Prints both, the load average, and the nice level the analysis ran at. Everything is
stopped by PID.

    python bench/model_tab.py [--hogs N] [--period 8]

The figures docs quote (docs/console.md, "The Model tab").
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from app.console.analysis import NICE  # noqa: E402
from processes import cpu_hogs, stop_with_children  # noqa: E402
from test_model_panel_browser import (NET, operator_page, start_console,  # noqa: E402
                                      start_on_the_model_tab)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--hogs", type=int, default=0)
    parser.add_argument("--period", type=float, default=8.0)
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="tdcr-model-tab-"))
    with cpu_hogs(args.hogs):
        measure(args, folder)


def measure(args: argparse.Namespace, folder: Path) -> None:
    """The Model tab on a MuJoCo run, timed as an operator sees it."""
    process, url, runs = start_console(folder, "mujoco")
    try:
        with operator_page(url) as page:
            start_on_the_model_tab(page, period=args.period, cycles=1)
            running = time.monotonic()
            page.get_by_text(re.compile(r"kinematic residual \d\.\d\d mm, steady: beyond "
                                        r"noise")).first.wait_for(timeout=NET)
            verdict = time.monotonic() - running
            page.get_by_text(re.compile(r"^HOLD - ")).first.wait_for(timeout=NET)
            page.get_by_role("button", name="Refresh the list").click(timeout=NET)
            pressed = time.monotonic()
            page.get_by_role("button", name="Analyse run").click(timeout=NET)
            page.get_by_text(re.compile(r"^answer: ")).first.wait_for(timeout=NET)
            answer = time.monotonic() - pressed
        print(f"{args.hogs} hogs, a {args.period:g} s circle on MuJoCo: the health's verdict "
              f"{verdict:.1f} s after the page said RUNNING; the analysis (nice {NICE:+d}) "
              f"answered in the page {answer:.1f} s after the press; load "
              f"{os.getloadavg()[0]:.1f}")
    finally:
        stop_with_children(process)


if __name__ == "__main__":
    main()
