"""The runs behind the project's design choices and documented limits (numbers quoted in
docs/reproduction.md, docs/residual-analysis.md and the controller files).

1. Projection of the fuzzy rule centres: AFSMC, experiment robot, ideal plant, circle x2, with the
   laws as printed (bound = inf) and with the bundled bounds.
2. Fuzzy_s set count: AFSMC vs SMC on the simulation robot's compound path, r = 7 vs r = 21.
3. SMC+Fuzzy_f on the frictionless model at 60 Hz and 240 Hz (experiment robot, circle x1).
4. The residual analysis of a clean SMC run (chattering, free-space setting): its answer, the
   number of encoder reversals, and the declared friction's error against the true one.

    python experiments/design_choices.py [--only 1 2 3 4]
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

import numpy as np

from app.loop.headless import run_closed_loop
from control_core import load_controller, load_robot, load_trajectory, make_controller
from control_core.metrics import rmse
from drivers.simulator import Simulator, load_plant


def closed_loop(robot_name, kind, trajectory, *, plant="ideal", cycles=2, params=None, rate=None,
                friction=True):
    robot = load_robot(robot_name)
    params = params or load_controller(robot_name)
    if rate is not None:
        params = replace(params, rate=float(rate))
    spec = load_plant(plant)
    if not friction:
        spec = replace(spec, friction=replace(spec.friction, enabled=False))
    path = load_trajectory(trajectory, robot, cycles=cycles)
    log = run_closed_loop(robot, make_controller(kind, robot, params), path,
                          Simulator(robot, spec, rate=params.rate), seed=0)
    return log, path


def projection() -> None:
    params = load_controller("experiment")
    for label, p in (("bound = inf (Eqs. 16, 19 as printed)",
                      replace(params, fuzzy_f=replace(params.fuzzy_f, bound=math.inf),
                              fuzzy_s=replace(params.fuzzy_s, bound=math.inf))),
                     ("bundled bounds (1 N, 30 N)", params)):
        log, path = closed_loop("experiment", "AFSMC", "circle", params=p)
        error = np.linalg.norm(log.true_tip - log.tip_desired, axis=1)
        second = log.t >= path.lead_in + path.period
        print(f"1. {label}: RMSE {rmse(log.true_tip, log.tip_desired) * 1e3:.3f} mm, max |f_hat| "
              f"{np.abs(log.f_hat).max():.2f} N, max error in the 2nd cycle "
              f"{error[second].max() * 1e3:.2f} mm")


def set_count() -> None:
    params = load_controller("simulation")
    smc, _ = closed_loop("simulation", "SMC", "compound", cycles=1)
    print(f"2. SMC, compound, simulation robot: {rmse(smc.true_tip, smc.tip_desired) * 1e3:.3f} mm")
    for sets in (7, 21):
        p = replace(params, fuzzy_s=replace(params.fuzzy_s, sets=sets))
        log, _ = closed_loop("simulation", "AFSMC", "compound", cycles=1, params=p)
        print(f"2. AFSMC with r = {sets}: {rmse(log.true_tip, log.tip_desired) * 1e3:.3f} mm")


def rate_stability() -> None:
    for rate in (60, 240):
        log, _ = closed_loop("experiment", "SMC+Fuzzy_f", "circle", cycles=1, rate=rate,
                             friction=False)
        error = np.linalg.norm(log.true_tip - log.tip_desired, axis=1)
        print(f"3. SMC+Fuzzy_f, frictionless, {rate} Hz: RMSE "
              f"{rmse(log.true_tip, log.tip_desired) * 1e3:.3f} mm, max error "
              f"{error.max() * 1e3:.2f} mm, max |f_hat| {np.abs(log.f_hat).max():.2f} N")


def chattering_residual() -> None:
    import tempfile
    from pathlib import Path

    from app.studies.experiments import RunSpec, execute, run_log_columns
    from app.records.runlog import read_run, write_run
    from control_core.residuals.attribution import RunData, attribute
    from control_core.residuals.model_residuals import declared_friction

    for kind in ("SMC", "AFSMC"):
        result = execute(RunSpec("experiment", "rig", kind, "circle"))
        with tempfile.TemporaryDirectory() as folder:
            write_run(Path(folder) / "run", result.sidecar, run_log_columns(result.log))
            run = read_run(Path(folder) / "run.csv")
        reversals = int(np.sum(np.diff(np.sign(np.diff(run.q, axis=0)), axis=0) != 0))
        row_rate = declared_friction(run.robot, run.q, run.tensions)
        between = declared_friction(run.robot, run.q, run.tensions, t=run.t, dq=run.dq)
        true = np.column_stack([run.extras["true_friction1"], run.extras["true_friction2"]])
        answer = attribute([RunData(run.t, run.q, run.tensions, run.tip, run.command,
                                    run.robot, dq=run.dq)]).effect
        print(f"4. clean {kind} run (free-space setting, circle x2): answer {answer!r}, "
              f"{reversals} encoder reversals, declared friction "
              f"{np.sqrt(np.mean((row_rate - true) ** 2)):.4f} N RMS off the true one "
              f"integrated once per row, {np.sqrt(np.mean((between - true) ** 2)):.4f} N "
              "between the rows (the residual analysis's)")


def main() -> None:
    parser = argparse.ArgumentParser(description="Runs behind the design choices and limits.")
    parser.add_argument("--only", nargs="*", type=int, default=[1, 2, 3, 4])
    args = parser.parse_args()
    for number, study in ((1, projection), (2, set_count), (3, rate_stability),
                          (4, chattering_residual)):
        if number in args.only:
            study()


if __name__ == "__main__":
    main()
