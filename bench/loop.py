"""Per-cycle cost of the live core's path, the objects' against the compiled one, beside the
compiled headless loop's (issue 12: "the live path should cost close to the compiled loop").

For each path, on the simulated rig at ``--rate`` with AFSMC (or ``--controller``) running the
circle: the median and p99 per cycle of ``ControlCore.cycle`` (reference, jog, controller,
allocation, the state to publish), of ``Simulator.step``, of both (the cycle of the loop
contract, steps 2-3), and of encoding the state (step 4's share before the bus). The objects'
path is ``ControlCore(compiled=False)`` on a simulator stepped in Python; the compiled one is
the default. Then ``ControlCore.cycle`` again with the run recorded (a row of the run log a
cycle, as a console's runs are; ``--record`` records every row above instead), the compiled
headless loop (``run_closed_loop``) per cycle, and the machine's load average: on a shared
machine, read the ratios.

    python bench/loop.py [--rate 1000] [--cycles 20000] [--controller AFSMC] [--record]
"""

from __future__ import annotations

import argparse
import gc
import os
import platform
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from app.live.core import ControlCore, recorder_in
from app.loop.headless import run_closed_loop
from app.wire.messages import Mode, Start, encode
from control_core import load_controller, load_robot, make_controller
from control_core.trajectory_files import load_trajectory
from drivers.simulator import Simulator, load_plant


def percentiles(samples_ns: np.ndarray) -> tuple[float, float]:
    us = samples_ns / 1e3
    return float(np.median(us)), float(np.percentile(us, 99))


def live_path(robot, params, controller: str, cycles: int, compiled: bool,
              folder: Path | None) -> dict[str, np.ndarray]:
    """Per-cycle times (ns) of one path, over ``cycles`` cycles of a run under way."""
    core = ControlCore(robot, params, driver_name="bench", compiled=compiled,
                       recorder=None if folder is None else recorder_in(folder))
    driver = Simulator(robot, load_plant("rig"), rate=params.rate)
    if not compiled:
        driver._compiled_step = False  # the Python steps
    core.warm_up()
    core.operator = "bench"  # (the console in control, whose Start it is)
    core.begin(core.prepare_start(Start(console="bench", controller=controller,
                                        trajectory="circle", period=6.0, cycles=20),
                                  core.epoch))
    frame = driver.reset()
    while core.mode != Mode.RUNNING:  # the approach, untimed
        tensions, _ = core.cycle(frame)
        frame = driver.step(tensions)
    clock = time.perf_counter_ns
    times = {name: np.empty(cycles, dtype=np.int64) for name in ("core", "driver", "encode")}
    collections: list[int] = []  # ns, each garbage collection during the timed cycles

    def collected(phase: str, info: dict) -> None:
        if phase == "start":
            collected.started = clock()
        else:
            collections.append(clock() - collected.started)

    gc.freeze()  # as tdcr core does after its warm-up (app.live.realtime.freeze_heap)
    gc.callbacks.append(collected)
    for k in range(cycles):
        start = clock()
        tensions, state = core.cycle(frame)
        middle = clock()
        frame = driver.step(tensions)
        end = clock()
        encode(state)
        times["core"][k], times["driver"][k] = middle - start, end - middle
        times["encode"][k] = clock() - end
    gc.callbacks.remove(collected)
    gc.unfreeze()
    assert core.mode == Mode.RUNNING, core.message
    times["cycle"] = times["core"] + times["driver"]
    times["gc"] = np.array(collections, dtype=np.int64)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="experiment")
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--cycles", type=int, default=20000)
    parser.add_argument("--controller", default="AFSMC")
    parser.add_argument("--record", action="store_true", help="the run is recorded (a CSV row "
                        "a cycle), as a console's runs are")
    args = parser.parse_args()
    robot = load_robot(args.robot)
    params = replace(load_controller(args.robot), rate=args.rate)
    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}, "
          f"robot {robot.name}, {args.controller} on the rig at {args.rate:g} Hz, "
          f"{args.cycles} cycles of the circle per path{', recorded' if args.record else ''}")
    results = {}
    with tempfile.TemporaryDirectory(prefix="tdcr-bench-") as folder:
        for compiled in (False, True, False, True):  # twice, interleaved: the load drifts
            label = "compiled" if compiled else "objects"
            times = live_path(robot, params, args.controller, args.cycles, compiled,
                              Path(folder) / label if args.record else None)
            results.setdefault(label, []).append(times)
    print(f"{'per cycle (us)':<44}{'objects: median':>16}{'p99':>8}{'compiled: median':>18}"
          f"{'p99':>8}{'ratio':>7}")
    for name, label in (("core", "ControlCore.cycle"), ("driver", "Simulator.step"),
                        ("cycle", "both (steps 2-3 of the loop)"),
                        ("encode", "encode(state) (step 4, before the bus)")):
        row = {}
        for path, runs in results.items():
            row[path] = percentiles(np.concatenate([times[name] for times in runs]))
        print(f"{label:<44}{row['objects'][0]:16.1f}{row['objects'][1]:8.1f}"
              f"{row['compiled'][0]:18.1f}{row['compiled'][1]:8.1f}"
              f"{row['objects'][0] / row['compiled'][0]:6.1f}x")
    if not args.record:  # a console's runs are recorded: a CSV row a cycle, on top
        with tempfile.TemporaryDirectory(prefix="tdcr-bench-") as folder:
            recorded = {path: live_path(robot, params, args.controller, args.cycles,
                                        path == "compiled", Path(folder) / path)
                        for path in ("objects", "compiled")}
        row = {path: percentiles(times["core"]) for path, times in recorded.items()}
        print(f"{'ControlCore.cycle, the run recorded':<44}{row['objects'][0]:16.1f}"
              f"{row['objects'][1]:8.1f}{row['compiled'][0]:18.1f}{row['compiled'][1]:8.1f}"
              f"{row['objects'][0] / row['compiled'][0]:6.1f}x")
        pauses = recorded["compiled"]["gc"] / 1e3
        print(f"garbage collections over the {args.cycles} recorded compiled cycles (heap "
              f"frozen as tdcr core freezes it): {len(pauses)}"
              + (f", the longest {pauses.max():.0f} us" if len(pauses) else ""))
    trajectory = load_trajectory("circle", robot)
    walls = []
    for _ in range(3):
        driver = Simulator(robot, load_plant("rig"), rate=args.rate)
        controller = make_controller(args.controller, robot, params)
        start = time.perf_counter()
        log = run_closed_loop(robot, controller, trajectory, driver, compiled=True)
        walls.append((time.perf_counter() - start) / len(log.t) * 1e6)
    print(f"{'compiled headless loop (run_closed_loop)':<44}{'':16}{'':8}{min(walls):18.1f}"
          f"{'':8}   (best of 3, per cycle, sampling included)")
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} (1 / 5 / 15 min) on "
          f"{os.cpu_count()} cores")


if __name__ == "__main__":
    main()
