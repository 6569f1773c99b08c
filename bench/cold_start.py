"""A cold start's first run: `tdcr core` with an empty numba cache (as after `pip install -e .`:
every kernel compiles), then, as a console on its bus, Take control and a Start; prints how long
the core took to come up and the periods its loop missed, in the first run (its sidecar's
``late_cycles``) and since the core started.

    python bench/cold_start.py [--warm] [--period 10] [--python PATH]

``--warm`` keeps numba's own cache (the second start); ``--python`` runs the core with another
interpreter (a fresh venv's). Numba's cache goes to a new temporary folder (NUMBA_CACHE_DIR)
unless --warm.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from live_figures import free_port


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--warm", action="store_true", help="keep numba's cache")
    parser.add_argument("--period", type=float, default=10.0, help="s, one cycle of the circle")
    parser.add_argument("--python", default=sys.executable, help="the core's interpreter")
    args = parser.parse_args()
    from app.wire.bus import ZenohBus
    from app.wire.messages import Mode, Start, Status, TakeControl, decode, encode

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with tempfile.TemporaryDirectory() as folder:
        env = dict(os.environ)
        if not args.warm:
            env["NUMBA_CACHE_DIR"] = str(Path(folder) / "numba-cache")  # empty: all compile
        began = time.monotonic()
        core = subprocess.Popen([args.python, "-m", "app.cli", "core", "--listen", endpoint,
                                 "--record", str(Path(folder) / "runs")], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        lines: list[str] = []
        threading.Thread(target=lambda: lines.extend(core.stdout), daemon=True).start()
        up, statuses = threading.Event(), []
        try:
            peer = _connect(ZenohBus, endpoint, core)
            peer.watch_alive("tdcr/alive/core/*", lambda key, alive: alive and up.set())
            peer.subscribe("tdcr/status", lambda key, p: statuses.append(decode(p, expect=Status)))
            peer.declare_alive("tdcr/alive/console/cold-start")
            if not up.wait(600.0):
                raise SystemExit(f"the core did not come up: {''.join(lines)[-2000:]}")
            came_up = time.monotonic() - began
            peer.publish("tdcr/command", encode(TakeControl(console="cold-start")))
            _until(lambda: any(s.operator == "cold-start" for s in statuses), "control")
            peer.publish("tdcr/command", encode(Start(console="cold-start", period=args.period,
                                                      cycles=1)))
            _until(lambda: any(s.mode == Mode.HOLD for s in statuses), "the run's end", 600.0)
            last = statuses[-1]
            peer.close()
        finally:
            core.terminate()
            core.wait(timeout=30)
        (sidecar,) = [json.loads(p.read_text()) for p in (Path(folder) / "runs").glob("*.json")]
    cache = "warm numba cache" if args.warm else "empty numba cache (every kernel compiles)"
    lateness = sidecar.get("lateness_ms") or {}
    print(f"cold start, {cache}, core {args.python}: up on the bus after {came_up:.1f} s")
    print(f"first run ({sidecar.get('rows')} rows, circle at {args.period:g} s): "
          f"{sidecar.get('late_cycles')} missed cycles, start lateness p99 "
          f"{lateness.get('p99')} ms, max {lateness.get('max')} ms")
    print(f"since the core started: {last.late_cycles} missed cycles; load average "
          f"{os.getloadavg()[0]:.1f}")
    print("".join(line for line in lines if line.startswith("control core:")), end="")
    return 0


def _connect(bus_class, endpoint: str, core: subprocess.Popen):
    """A peer on the core's endpoint once it listens (the core opens it before the warm-up)."""
    deadline = time.monotonic() + 120.0
    while True:
        try:
            return bus_class(connect=endpoint)
        except OSError:
            if core.poll() is not None or time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def _until(condition, what: str, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise SystemExit(f"timed out waiting for {what}")
        time.sleep(0.05)


if __name__ == "__main__":
    sys.exit(main())
