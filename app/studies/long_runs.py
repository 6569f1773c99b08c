"""Long runs of a controller at its control rate: does its switching term stay bounded?

One run is a closed loop of many cycles of a bundled path on the simulator; the figures are the
first and last cycles' RMSE (of the true tip), the largest |W_hat| and when it first passed
``BURST_FACTOR`` times the switching gain W it replaces. A single run says little (the outcome
depends on the seed and, for one seed, on floating point): ``experiments/long_runs.py`` runs
many seeds, ``tests/test_long_runs.py`` asserts what holds across them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.loop.headless import run_closed_loop
from app.records.header import controller_params
from control_core import load_robot, load_trajectory, make_controller
from control_core.metrics import rmse
from drivers.simulator import Simulator, load_plant

BURST_FACTOR = 5.0  # |W_hat| beyond 5 W: far above the switching term it replaces


@dataclass(frozen=True)
class LongRun:
    """One long run's figures."""

    first_rmse: float  # m, first cycle on the path
    last_rmse: float  # m, last cycle
    max_switching: float  # N, max |W_hat| (or |W sgn s|) over the run
    onset: float | None  # s, first time |W_hat| passed BURST_FACTOR W; None if never


def long_run(robot_name: str, plant_name: str, path_name: str, kind: str, leakage: float,
             cycles: int, seed: int, period: float = 20.0) -> LongRun:
    """One run of ``cycles`` cycles of a bundled path at the controller set's rate."""
    robot, plant = load_robot(robot_name), load_plant(plant_name)
    params = controller_params(robot_name, leakage=leakage)
    path = load_trajectory(path_name, robot, period=period, cycles=cycles)
    log = run_closed_loop(robot, make_controller(kind, robot, params), path,
                          Simulator(robot, plant, rate=params.rate), seed=seed)
    on_path = log.t - path.lead_in
    first = (on_path >= 0.0) & (on_path < path.period)
    last = on_path >= (cycles - 1) * path.period
    switching = np.abs(log.switching).max(axis=1)
    burst = np.nonzero(switching > BURST_FACTOR * float(np.max(params.W)))[0]
    return LongRun(first_rmse=rmse(log.true_tip[first], log.tip_desired[first]),
                   last_rmse=rmse(log.true_tip[last], log.tip_desired[last]),
                   max_switching=float(switching.max()),
                   onset=float(log.t[burst[0]]) if burst.size else None)
