"""Real-time factor of the MuJoCo plant under the live loop, at 60 Hz and 1 kHz.

    python bench/mujoco_plant.py [--links 10 20] [--seconds 10] [--paced]
    python bench/mujoco_plant.py --experiment-runs    # CPU seconds of experiment runs

The live loop is ``app.live.core_process.serve`` (the loop of `tdcr core --plant mujoco`): per cycle
the core's AFSMC-RA on the circle, the MuJoCo driver, the state published on a bus (an
in-process MemoryBus here, so the figure is the loop's and not the network's). Unpaced, the
cycles run back to back: the real-time factor is simulated over wall time, the headroom a paced
loop has (>= 1 keeps real time); the plant's share of the wall time is beside it, and the same
factor per CPU second the process got (on a shared machine the wall-time figure is the load's
as much as the loop's). --paced also runs the loop at real time and counts the periods missed.

--experiment-runs: the CPU seconds of one run of `tdcr experiment ... --plant mujoco` (AFSMC,
one circle of 20 s and its lead-in; at 60 Hz and at 1 kHz, and at 60 Hz with 50 g on the
pulley), the best of --repeats: what an experiment's time is made of.
"""

from __future__ import annotations

import argparse
import threading
import time
from dataclasses import replace

import numpy as np

from app.wire.bus import MemoryBus
from app.live.core import ControlCore, CoreSettings
from app.live.core_process import serve
from app.wire.messages import Start, TakeControl, encode
from control_core import load_controller, load_robot
from drivers.mujoco import load_mujoco_plant
from drivers.mujoco.driver import MujocoDriver


def live_loop(links: int, rate: float, seconds: float, paced: bool) -> dict[str, float]:
    robot = load_robot("experiment")
    params = replace(load_controller("experiment"), rate=rate)
    plant = load_mujoco_plant("mujoco").with_links(links)
    driver = MujocoDriver(robot, plant, rate=rate)
    core = ControlCore(robot, params, driver_name="MuJoCo", settings=CoreSettings())
    core.warm_up()
    hub = MemoryBus.Hub()
    console = MemoryBus(hub)
    console.declare_alive("tdcr/alive/console/bench")
    seen = {"n": 0}

    def on_state(key, payload):  # take control, then start the circle
        seen["n"] += 1
        if seen["n"] == 2:
            console.publish("tdcr/command", encode(TakeControl(console="bench")))
        if seen["n"] == 4:
            console.publish("tdcr/command", encode(Start(console="bench", period=20.0,
                                                         cycles=1)))
    console.subscribe("tdcr/state", on_state)
    plant_time = [0.0]
    step = driver.step

    def timed(tensions, step=step):
        start = time.perf_counter()
        frame = step(tensions)
        plant_time[0] += time.perf_counter() - start
        return frame
    driver.step = timed
    cycles = int(seconds * rate)
    start, cpu = time.perf_counter(), time.process_time()
    serve(core, driver, MemoryBus(hub), max_cycles=cycles, pace=paced,
          stop=threading.Event())
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    return {"rtf": cycles / rate / wall, "rtf_cpu": cycles / rate / cpu,
            "plant_share": plant_time[0] / wall,
            "late": float(core.late_cycles), "cycles": float(cycles),
            "mode": core.status().mode.value, "substeps": float(driver.substeps)}


def experiment_runs(repeats: int) -> None:
    from app.studies.experiments import RunSpec, execute

    cases = {"60 Hz": {}, "1 kHz": {"rate": 1000.0},
             "60 Hz, 50 g pulley": {"load_g": 50.0, "load_mode": "pulley"}}
    for name, extra in cases.items():
        spec = RunSpec(robot="experiment", plant="mujoco", controller="AFSMC",
                       trajectory="circle", cycles=1, **extra)
        execute(spec)  # the first run compiles and caches
        best = np.inf
        for _ in range(repeats):
            cpu = time.process_time()
            execute(spec)
            best = min(best, time.process_time() - cpu)
        print(f"experiment run on the MuJoCo plant, AFSMC, one circle ({name}): {best:.2f} s "
              f"CPU (best of {repeats})", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--links", type=int, nargs="+", default=[10, 20])
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated seconds a run")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--paced", action="store_true", help="also run paced, count late")
    parser.add_argument("--experiment-runs", action="store_true",
                        help="instead: the CPU seconds of experiment runs")
    args = parser.parse_args()
    if args.experiment_runs:
        experiment_runs(args.repeats)
        return
    for links in args.links:
        for rate in (60.0, 1000.0):
            runs = [live_loop(links, rate, args.seconds, paced=False)
                    for _ in range(args.repeats)]
            rtf = np.median([r["rtf"] for r in runs])
            share = np.median([r["plant_share"] for r in runs])
            cpu = np.median([r["rtf_cpu"] for r in runs])
            line = (f"MuJoCo plant, {links:>2} links, {rate:>6g} Hz ({runs[0]['substeps']:g} "
                    f"MuJoCo steps a cycle), live loop unpaced: {rtf:6.1f}x real time (median "
                    f"of {args.repeats}; plant {share:.0%} of the wall time; {cpu:.1f}x per "
                    f"CPU second, what an idle core would give), ends {runs[0]['mode']}")
            if args.paced:
                paced = live_loop(links, rate, args.seconds, paced=True)
                line += (f"; paced: {paced['late']:g} of {paced['cycles']:g} periods missed")
            print(line, flush=True)


if __name__ == "__main__":
    main()
