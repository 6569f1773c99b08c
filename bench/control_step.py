"""Time per control step of AFSMC, on states of a real closed-loop run.

Prints the median and p99 of:
- the AFSMC step (model terms, both fuzzy systems with their adaptive update, the sliding-mode law
  of Eq. 21, the allocation of Eq. 12), i.e. the inner loop of Fig. 4b;
- the full cycle, adding the outer loop (Eq. 10 and the IK of p_r) in front;
- model_terms alone;
- the live core's preparation of a Start (trajectory, its checks over one cycle at 1 mm
  spacing, a fresh controller), which its own thread does while the loop runs
  (``core_process._StartPreparer``) and the loop takes up at a cycle's start: as a share of a
  60 Hz period, the CPU it takes beside the loop.
Target: AFSMC step median under 100 us, so the core could run at 1 kHz; a Start well inside
one period (a real rig's watchdog sees a longer gap as a stalled loop).

    python bench/control_step.py [--robot experiment] [--repeat 20000]
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from app.loop.headless import run_closed_loop
from control_core import allocate, load_controller, load_robot, make_controller, model_terms
from control_core.controllers import Observation
from control_core.trajectory_files import load_trajectory
from drivers.simulator import Simulator, load_plant


def percentiles(samples_ns: list[int]) -> tuple[float, float]:
    us = np.array(samples_ns) / 1e3
    return float(np.median(us)), float(np.percentile(us, 99))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="experiment")
    parser.add_argument("--repeat", type=int, default=20000)
    args = parser.parse_args()
    robot, params = load_robot(args.robot), load_controller(args.robot)
    trajectory = load_trajectory("circle", robot, cycles=1)
    # realistic states: one recorded closed-loop pass of the circle on the simulated rig
    run = run_closed_loop(robot, make_controller("AFSMC", robot, params), trajectory,
                          Simulator(robot, load_plant("rig"), rate=params.rate))
    states = [Observation(q=q, dq=dq, tip=None if np.isnan(tip[0]) else tip)
              for q, dq, tip in zip(run.q, run.dq, run.tip)]
    references = [trajectory.sample(t) for t in run.t]
    controller = make_controller("AFSMC", robot, params)
    joints = [controller.outer_loop(ref, obs.tip) for ref, obs in zip(references, states)]
    dt = params.period
    limits = robot.limits
    clock = time.perf_counter_ns

    def timed(body) -> tuple[float, float]:
        samples = []
        for k in range(args.repeat):
            i = k % len(states)
            start = clock()
            body(i)
            samples.append(clock() - start)
        return percentiles(samples)

    def afsmc_step(i: int) -> None:
        out = controller.control_law(states[i], joints[i], dt)
        allocate(out.force, limits.pretension, limits.tension_max)

    def full_cycle(i: int) -> None:
        out = controller.step(states[i], references[i], dt)
        allocate(out.force, limits.pretension, limits.tension_max)

    def model_only(i: int) -> None:
        model_terms(robot, states[i].q, states[i].dq)

    timed(afsmc_step)  # warm-up
    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}, "
          f"robot {robot.name}, {args.repeat} steps over {len(states)} recorded states")
    for label, body in (("AFSMC step (model, fuzzy + adapt, Eq. 21, Eq. 12)", afsmc_step),
                        ("full cycle (+ outer loop Eq. 10 and IK)", full_cycle),
                        ("model_terms alone", model_only)):
        median, p99 = timed(body)
        print(f"{label:<52} median {median:7.1f} us   p99 {p99:7.1f} us   "
              f"(max rate at median: {1e6 / median:,.0f} Hz)")
    start_times(robot, params)


def start_times(robot, params) -> None:
    """Wall time of ``ControlCore.handle(Start)`` for the largest Start the core accepts."""
    from app.live.core import ControlCore, CoreSettings
    from app.wire.messages import Start

    settings = CoreSettings()
    core = ControlCore(robot, params, driver_name="bench", settings=settings)
    for name in settings.trajectories:
        samples = []
        for _ in range(20):
            command = Start(controller="AFSMC", trajectory=name, period=settings.max_period,
                            cycles=settings.max_cycles)
            start = time.perf_counter()
            core.handle(command)
            samples.append(time.perf_counter() - start)
            core.reset_driver()
        median = float(np.median(samples[1:]))  # the first loads the kernels
        label = f"Start {name}, period {settings.max_period:g} s x {settings.max_cycles} cycles"
        print(f"{label:<52} median {median * 1e3:7.2f} ms   max {max(samples[1:]) * 1e3:5.2f} ms"
              f"   ({median * 60 * 100:.0f} % of a 60 Hz period)")


if __name__ == "__main__":
    main()
