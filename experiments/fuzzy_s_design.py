"""The Appendix B target against the choices the paper leaves open in Fuzzy_s, and the control rate.

Appendix B gives AFSMC 0.305 mm against SMC 1.288 mm (mean RMSE of the two paths). Our target
is AFSMC <= 0.305 mm, at most 30 % of SMC, and AFSMC better than SMC on each path. The paper
does not say at what rate its MATLAB simulation ran the controller, and gives the range of s
([-0.1, 0.1]) and a random start for W_hat only for the rig. This prints, for the simulation
robot on the ideal plant (the `appendix-b` setting, two cycles of each path), every combination
of the control rate, the half-width of the Fuzzy_s range and the start of W_hat (``random``:
the random centres; ``sign``: W sgn(centre) added, the term W_hat replaces), with SMC at the
same rate, and which of the three parts of the target hold. ``--rig`` prints the same grid
(60 Hz) for the experiment robot on the simulated rig (Table 2's setting).

``--long`` runs AFSMC for 12 cycles (about 4 min of simulated time) instead of the paper's two,
at 60 Hz with the bundled Fuzzy_s range, for both starts and each leakage of Eq. (19), on the
experiment robot (ideal plant and rig) and the simulation robot: the RMSE of the first two
cycles and of the last one, and the largest |W_hat|. A run whose last cycle errs far more than
its first two has burst: W_hat ratcheted up to its bound.

    python experiments/fuzzy_s_design.py [--rates 60 120 1000] [--widths 0.1 0.05 0.02 0.01]
    python experiments/fuzzy_s_design.py --rig
    python experiments/fuzzy_s_design.py --long [--leakages 0 0.1 0.3] [--cycles 12]
    python experiments/fuzzy_s_design.py --loads [--leakages 0 0.3]

``--loads`` prints what the leakage costs where W_hat must hold a steady term: AFSMC with the
constant 50 g and 100 g tip loads of Table 4 (experiment robot, rig, two cycles).
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from app.loop.headless import run_closed_loop
from control_core import load_controller, load_robot, load_trajectory, make_controller
from control_core.metrics import rmse
from drivers.simulator import Simulator, load_plant

PAPER_AFSMC_MM = 0.305


def path_errors(robot_name: str, plant_name: str, kind: str, params) -> list[float]:
    robot, plant = load_robot(robot_name), load_plant(plant_name)
    errors = []
    for name in ("circle", "compound"):
        log = run_closed_loop(robot, make_controller(kind, robot, params),
                              load_trajectory(name, robot, period=20.0, cycles=2),
                              Simulator(robot, plant, rate=params.rate), seed=0)
        errors.append(rmse(log.true_tip, log.tip_desired) * 1e3)
    return errors


def long_runs(leakages: list[float], cycles: int) -> None:
    print(f"AFSMC, 60 Hz, {cycles} cycles: RMSE of cycles 1-2 / of the last cycle (mm), "
          "max |W_hat| (N), max |s| in cycles 1-2 (mm/s), burst: first time |W_hat| > 5 N (s)")
    for robot_name, plant_name in (("experiment", "ideal"), ("experiment", "rig"),
                                   ("simulation", "ideal")):
        robot, plant, base = (load_robot(robot_name), load_plant(plant_name),
                              load_controller(robot_name))
        for leakage in leakages:
            for shape in ("random", "sign"):
                params = replace(base, fuzzy_s=replace(base.fuzzy_s, initial_shape=shape,
                                                       leakage=leakage))
                cells = []
                for name in ("circle", "compound"):
                    path = load_trajectory(name, robot, period=20.0, cycles=cycles)
                    log = run_closed_loop(robot, make_controller("AFSMC", robot, params), path,
                                          Simulator(robot, plant, rate=params.rate), seed=0)
                    on_path = log.t - path.lead_in
                    first = on_path < 2 * path.period
                    last = on_path >= (cycles - 1) * path.period
                    burst = np.nonzero(np.abs(log.switching).max(axis=1) > 5.0)[0]
                    onset = f"{log.t[burst[0]]:5.1f}" if burst.size else "    -"
                    cells.append(
                        f"{name} {rmse(log.true_tip[first], log.tip_desired[first]) * 1e3:6.3f}"
                        f" / {rmse(log.true_tip[last], log.tip_desired[last]) * 1e3:6.3f}"
                        f"  {np.abs(log.switching).max():5.2f}"
                        f"  {np.abs(log.s[first]).max() * 1e3:5.2f}  {onset}")
                print(f"{robot_name:>10} {plant_name:>5}  leakage {leakage:<4g} {shape:>6}:  "
                      + "   ".join(cells), flush=True)


def load_runs(leakages: list[float]) -> None:
    print("AFSMC, experiment robot, rig, constant tip load from t = 0: RMSE (mm) and mean "
          "|W_hat| over the second cycle (N), circle / compound")
    robot, base = load_robot("experiment"), load_controller("experiment")
    for leakage in leakages:
        params = replace(base, fuzzy_s=replace(base.fuzzy_s, leakage=leakage))
        for grams in (50, 100):
            plant = load_plant("rig").with_load(grams * 1e-3, "constant", start=0.0)
            errors, held = [], []
            for name in ("circle", "compound"):
                path = load_trajectory(name, robot, period=20.0, cycles=2)
                log = run_closed_loop(robot, make_controller("AFSMC", robot, params), path,
                                      Simulator(robot, plant, rate=params.rate), seed=0)
                errors.append(rmse(log.true_tip, log.tip_desired) * 1e3)
                second = log.t >= path.lead_in + path.period
                held.append(np.linalg.norm(log.switching[second], axis=1).mean())
            print(f"  leakage {leakage:<4g} {grams:>3} g: {errors[0]:7.3f} / {errors[1]:7.3f}"
                  f"   |W_hat| {held[0]:5.2f} / {held[1]:5.2f}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rates", type=float, nargs="+", default=[60.0, 120.0, 1000.0])
    parser.add_argument("--widths", type=float, nargs="+", default=[0.1, 0.05, 0.02, 0.01])
    parser.add_argument("--rig", action="store_true",
                        help="the experiment robot on the simulated rig at 60 Hz instead")
    parser.add_argument("--long", action="store_true", help="long runs instead (see above)")
    parser.add_argument("--loads", action="store_true", help="tip loads instead (see above)")
    parser.add_argument("--leakages", type=float, nargs="+", default=None)
    parser.add_argument("--cycles", type=int, default=12)
    args = parser.parse_args()
    if args.long:
        long_runs(args.leakages or [0.0, 0.1, 0.3], args.cycles)
        return
    if args.loads:
        load_runs(args.leakages or [0.0, 0.3])
        return
    robot_name, plant_name = ("experiment", "rig") if args.rig else ("simulation", "ideal")
    rates = [60.0] if args.rig else args.rates
    base = load_controller(robot_name)
    print(f"{robot_name} robot, {plant_name} plant; RMSE in mm (circle / compound / mean)")
    print(f"{'rate':>6} {'range':>7} {'start':>6}  {'AFSMC':^21}  {'SMC':^21}  {'ratio':>5}  "
          "<=0.305  <=30%  both paths")
    for rate in rates:
        smc = path_errors(robot_name, plant_name, "SMC", replace(base, rate=rate))
        for width in args.widths:
            for shape in ("random", "sign"):
                fuzzy_s = replace(base.fuzzy_s, surface_range=(-width, width),
                                  initial_shape=shape)
                afsmc = path_errors(robot_name, plant_name, "AFSMC",
                                    replace(base, rate=rate, fuzzy_s=fuzzy_s))
                ratio = np.mean(afsmc) / np.mean(smc)
                marks = ["yes" if ok else "no" for ok in (
                    np.mean(afsmc) <= PAPER_AFSMC_MM, ratio <= 0.30,
                    all(a < s for a, s in zip(afsmc, smc)))]
                if args.rig:  # the target is Appendix B's; on the rig only the ratio counts
                    marks[:2] = ["-", "-"]
                print(f"{rate:>6g} {width:>7g} {shape:>6}  {afsmc[0]:6.3f} {afsmc[1]:6.3f} "
                      f"{np.mean(afsmc):6.3f}  {smc[0]:6.3f} {smc[1]:6.3f} {np.mean(smc):6.3f}  "
                      f"{ratio:5.2f}  {marks[0]:>7}  {marks[1]:>4}  {marks[2]:>10}", flush=True)


if __name__ == "__main__":
    main()
