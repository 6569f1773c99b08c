"""Real-time factor of the simulator in a full closed-loop AFSMC run, and the wall time of
``tdcr experiment all``.

    python bench/simulator.py            # RTF of AFSMC on the circle (2 cycles), both plants
    python bench/simulator.py --all      # also times `tdcr experiment all`

Target: at least 200x real time. The figure is the simulated time over the wall time of the
whole loop (controller, allocation, plant, sensors, logging), for both loops of
``run_closed_loop``: the compiled one the experiments use, and the step-by-step one (objects
called once per cycle, as a live loop does), with the share of its time spent in the plant.
The ratio of the two is the figure to compare across machines.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import tempfile
import time
from pathlib import Path

from app.loop.headless import run_closed_loop
from control_core import load_controller, load_robot, load_trajectory, make_controller
from drivers.simulator import Simulator, load_plant


def real_time_factor(plant_name: str, repeats: int, compiled: bool) -> tuple[float, float]:
    robot, params = load_robot("experiment"), load_controller("experiment")
    trajectory = load_trajectory("circle", robot, cycles=2)
    factors, plant_shares = [], []
    for _ in range(repeats):
        driver = Simulator(robot, load_plant(plant_name), rate=params.rate)
        plant_time = 0.0
        step = driver.step

        def timed_step(tensions, step=step):
            nonlocal plant_time
            start = time.perf_counter()
            frame = step(tensions)
            plant_time += time.perf_counter() - start
            return frame

        if not compiled:
            driver.step = timed_step
        start = time.perf_counter()
        run_closed_loop(robot, make_controller("AFSMC", robot, params), trajectory, driver,
                        compiled=compiled)
        wall = time.perf_counter() - start
        factors.append(trajectory.duration / wall)
        plant_shares.append(plant_time / wall)
    return statistics.median(factors), statistics.median(plant_shares)


def main() -> None:
    parser = argparse.ArgumentParser(description="Real-time factor of a closed-loop AFSMC run "
                                     "and the wall time of `tdcr experiment all`.")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--all", action="store_true", help="also time `tdcr experiment all`")
    args = parser.parse_args()
    for compiled in (True, False):  # compile / load the kernels outside the timing
        real_time_factor("ideal", 1, compiled)
    for plant in ("ideal", "rig"):
        fast, _ = real_time_factor(plant, args.repeats, compiled=True)
        slow, share = real_time_factor(plant, args.repeats, compiled=False)
        print(f"AFSMC, circle x2, experiment robot, plant {plant:<5}: compiled loop {fast:6.1f}x "
              f"real time; step by step {slow:6.1f}x (plant {share:.0%} of its wall time); "
              f"ratio {fast / slow:.1f}")
    if args.all:
        from app.studies.experiments import EXPERIMENTS, run_experiments
        with tempfile.TemporaryDirectory() as out:
            start, cpu = time.perf_counter(), _cpu_seconds()
            run_experiments(list(EXPERIMENTS), Path(out), progress=False)  # as the CLI does
            # the pool's workers are waited for when it shuts down: their time is the children's
            print(f"tdcr experiment all: {time.perf_counter() - start:.1f} s wall time, "
                  f"{_cpu_seconds() - cpu:.1f} s CPU (this process and its pool), load average "
                  f"{os.getloadavg()[0]:.2f}")


def _cpu_seconds() -> float:
    own, children = (resource.getrusage(who) for who in (resource.RUSAGE_SELF,
                                                          resource.RUSAGE_CHILDREN))
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


if __name__ == "__main__":
    main()
