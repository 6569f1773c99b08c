"""Does the console's "Analyse run" touch the core's timing? ``tdcr core`` on the simulated rig,
a run recorded, then the core's missed periods (``Status.late_cycles``) and start lateness
counted over two windows of the same length: the core holding with nothing else, and the core
holding while that run's residual analysis runs as the console runs it
(``app.console.analysis.AnalysisJob``: ``tdcr residual`` in a process of its own, at ``--nice``).
Prints both, the analysis's wall time and the load average. Everything is stopped by PID.

    python bench/analysis_load.py [--rate 60] [--hogs N] [--nice N]

The figures docs quote (docs/live-timing.md, "The analysis beside the loop").
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from processes import cpu_hogs, start_core, stop  # noqa: E402
from test_faults import Operator  # noqa: E402

from app.console.analysis import NICE, AnalysisJob  # noqa: E402
from app.wire.messages import Mode, Start  # noqa: E402

def missed_over(operator: Operator, seconds: float | None, busy=None) -> tuple[int, float]:
    """Periods the core missed while ``busy()`` is true (or for ``seconds``), and the time."""
    first, began = operator.statuses[-1].late_cycles, time.monotonic()
    while (busy() if busy is not None else time.monotonic() - began < seconds):
        time.sleep(0.1)
    return operator.statuses[-1].late_cycles - first, time.monotonic() - began


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rate", type=float, default=60.0)
    parser.add_argument("--hogs", type=int, default=0)
    parser.add_argument("--nice", type=int, default=NICE, help="the analysis's (the console's: "
                        f"{NICE})")
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="tdcr-analysis-load-"))
    with cpu_hogs(args.hogs):
        measure(args, folder)


def measure(args: argparse.Namespace, folder: Path) -> None:
    """A run recorded and analysed beside the core, its missed periods counted."""
    process, endpoint = start_core(folder, "--plant", "rig", "--rate", repr(args.rate),
                                   stdout=subprocess.DEVNULL)
    operator = None
    try:
        operator = Operator(endpoint, process)
        operator.send(Start(trajectory="circle", period=20.0, cycles=2))
        operator.wait(lambda: operator.statuses[-1].mode == Mode.RUNNING, "the run")
        operator.wait(lambda: operator.statuses[-1].mode == Mode.HOLD, "its end")
        (run,) = (folder / "runs").glob("*.csv")
        job = AnalysisJob(run, folder / "analysis", nice=args.nice)
        job.start()
        with_analysis, took = missed_over(operator, None, lambda: job.snapshot().running)
        without, _ = missed_over(operator, took)
        answer = job.snapshot()
        print(f"core at {args.rate:g} Hz, {args.hogs} hogs; the analysis (nice {args.nice:+d}) of a "
              f"{run.stat().st_size / 1e6:.1f} MB run took {took:.1f} s "
              f"({'answer ' + str(answer.report['effect']) if answer.report else answer.error})")
        print(f"missed periods: {with_analysis} while it ran, {without} over as long without "
              f"it; lateness p50/p99/max ms {operator.statuses[-1].lateness_ms}; load "
              f"{os.getloadavg()[0]:.1f}")
    finally:
        if operator is not None:
            operator.close()
        stop(process)


if __name__ == "__main__":
    main()
