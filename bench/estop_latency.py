"""How long an emergency stop takes to be obeyed: from its publication by a console to the first
state the core publishes in RELAXED, measured by that console (one machine, loopback Zenoh).

``tdcr core`` on the ideal plant, its output on a pty, with ``--hogs N`` CPU-bound processes at
ordinary priority beside it. Each scenario is repeated ``--repeats`` times (E-stop, Reset, take
control again):

* ``quiet``: nothing else going on;
* ``paused``: the core's terminal paused with Ctrl-S (XOFF) the whole time;
* ``flood``: 10 000 hostile commands (``tests/test_hostile_bus.py``'s classes) just before;
* ``paused+flood``: both.

Prints each scenario's p50 / max / every latency in ms, and the load average.

    python bench/estop_latency.py [--hogs 3] [--repeats 5] [--flood 10000]

The figures docs quote (docs/live-timing.md, "What may block the loop"): ``--hogs 3``.
"""

from __future__ import annotations

import argparse
import os
import pty
import sys
import tempfile
import threading
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from processes import cpu_hogs, start_core, stop  # noqa: E402
from test_faults import Operator  # noqa: E402

from app.wire.messages import Mode, Reset, TakeControl  # noqa: E402

SCENARIOS = ("quiet", "paused", "flood", "paused+flood")


def one_scenario(name: str, repeats: int, flood: int) -> list[float]:
    master, slave = pty.openpty()
    folder = Path(tempfile.mkdtemp(prefix="tdcr-estop-"))
    process, endpoint = start_core(folder, stdout=slave)
    os.close(slave)
    if "paused" in name:
        os.write(master, b"\x13")
    else:  # a terminal that takes every line
        threading.Thread(target=_drain, args=(master,), daemon=True).start()
    operator, latencies = None, []
    try:
        operator = Operator(endpoint, process)
        for _ in range(repeats):
            if "flood" in name:
                operator.flood(flood)
            latencies.append(operator.emergency_stop())
            operator.send(Reset())
            operator.wait(lambda: operator.statuses[-1].mode == Mode.IDLE, "the reset")
            operator.send(TakeControl())
    finally:
        if operator is not None:
            operator.close()
        stop(process)
        os.close(master)
    return latencies


def _drain(fd: int) -> None:
    try:
        while os.read(fd, 65536):
            pass
    except OSError:  # closed
        pass


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--hogs", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--flood", type=int, default=10_000)
    args = parser.parse_args()
    with cpu_hogs(args.hogs):
        print(f"{args.hogs} CPU hogs; E-stop publish -> first RELAXED state, ms")
        for name in SCENARIOS:
            ms = sorted(1e3 * x for x in one_scenario(name, args.repeats, args.flood))
            print(f"{name:<13} p50 {ms[len(ms) // 2]:7.1f}  max {ms[-1]:7.1f}  all "
                  f"{', '.join(f'{x:.1f}' for x in ms)}  (load {os.getloadavg()[0]:.1f})",
                  flush=True)


if __name__ == "__main__":
    main()
