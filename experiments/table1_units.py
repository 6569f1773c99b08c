"""Which reading of Table 1's units reproduces the paper's SMC, in free space and under load?

Table 1 prints gamma diag(20, 20), K diag(4, 4), W diag(1, 1), Gamma 5e-4 and phi 2e-3 with no
units. CONVENTIONS.md reads them in SI on q in metres and F_d the generalized force of a pair
(Q_i = T_i+2 - T_i). With that reading our SMC errs 0.84 mm in free space (the paper: 1.336 mm)
but more than 130 mm under the 50 g and 100 g tip loads (the paper: 6.348 and 14.873 mm): a
steady load is about 5.8 N in tendon space, W = 1 N cannot hold it, and K = 4 N s/m lets s run
to about 1.2 m/s. Each reading below is converted to SI and run on the simulated rig (the
experiment robot, Table 2's and Table 4's setting, 60 Hz, two cycles of both paths), SMC and
AFSMC, over ``--seeds`` seeds:

* ``SI``: as the bundled file (CONVENTIONS.md);
* ``q in mm``: the law works on q, e, s in millimetres, forces in N: K 4 N s/mm = 4000 N s/m,
  W and gamma as printed, and the adaptive rates per mm: Gamma and phi / 1000 in m/N;
* ``K per mm``: only K in N s/mm (4000 N s/m), the rest SI;
* ``F_d per tendon``: each printed gain is a tendon's share of a push-pull pair, so the pair's
  generalized gains are twice the printed ones: K and W times 2, Gamma and phi / 2.

It prints each reading's RMSE (mean [95 % interval] over seeds) beside the paper's, and the
largest factor by which SMC misses the paper's three figures (free space, 50 g, 100 g): a
reading reproduces the paper only if its SMC is within ``AGREEMENT`` (x2) of all three at once.

    python experiments/table1_units.py [--seeds 10] [--jobs N]
"""

from __future__ import annotations

import argparse
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import numpy as np

from app.loop.headless import run_closed_loop
from control_core import load_controller, load_robot, load_trajectory, make_controller
from control_core.gains import ControllerParams
from control_core.metrics import rmse, seed_interval
from drivers.simulator import Simulator, load_plant

PAPER_SMC_MM = {0: 1.336, 50: 6.348, 100: 14.873}  # Tables 2 and 4, mean on two trajectories
PAPER_AFSMC_MM = {0: 0.618, 50: 2.176, 100: 3.870}


def reading(name: str, base: ControllerParams) -> ControllerParams:
    """The bundled (SI) set re-read under one interpretation of Table 1's units, in SI."""
    if name == "SI":
        return base
    if name == "q in mm":
        return replace(base, K=base.K * 1e3, Gamma=base.Gamma / 1e3, phi=base.phi / 1e3)
    if name == "K per mm":
        return replace(base, K=base.K * 1e3)
    if name == "F_d per tendon":
        return replace(base, K=base.K * 2, W=base.W * 2, Gamma=base.Gamma / 2, phi=base.phi / 2)
    raise ValueError(f"unknown reading {name!r}")


READINGS = ("SI", "q in mm", "K per mm", "F_d per tendon")
AGREEMENT = 2.0  # a reading reproduces the paper's SMC if it is within this factor everywhere


def run(job: tuple) -> float:
    """RMSE (mm) of one run: (reading, controller, load in g, path, seed)."""
    name, kind, grams, path_name, seed = job
    robot = load_robot("experiment")
    params = reading(name, load_controller("experiment"))
    plant = load_plant("rig")
    if grams:
        plant = plant.with_load(grams * 1e-3, "constant", start=0.0)
    path = load_trajectory(path_name, robot, period=20.0, cycles=2)
    try:
        log = run_closed_loop(robot, make_controller(kind, robot, params), path,
                              Simulator(robot, plant, rate=params.rate), seed=seed)
    except (RuntimeError, ValueError):  # the plant diverged: the reading is unstable at 60 Hz
        return float("inf")
    return rmse(log.true_tip, log.tip_desired) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    print(f"experiment robot, rig plant, 60 Hz, 2 cycles, {args.seeds} seeds; RMSE in mm, mean "
          "on both paths [95 % interval over seeds] (paper)")
    misses = {}
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for name in READINGS:
            cells, factors = [], []
            for kind, paper in (("SMC", PAPER_SMC_MM), ("AFSMC", PAPER_AFSMC_MM)):
                for grams in (0, 50, 100):
                    jobs = [(name, kind, grams, path, seed) for seed in range(args.seeds)
                            for path in ("circle", "compound")]
                    errors = np.array(list(pool.map(run, jobs))).reshape(args.seeds, 2)
                    if not np.all(np.isfinite(errors)):
                        cells.append(f"{kind} {grams:>3} g: diverged ({paper[grams]:g})")
                        factors.append(np.inf) if kind == "SMC" else None
                        continue
                    per_seed = errors.mean(axis=1)
                    interval = seed_interval(per_seed) if args.seeds > 1 else None
                    text = f"{per_seed.mean():8.3f}" + (
                        f" [{interval.low:.3f}, {interval.high:.3f}]" if interval else "")
                    cells.append(f"{kind} {grams:>3} g: {text} ({paper[grams]:g})")
                    if kind == "SMC":
                        ratio = per_seed.mean() / paper[grams]
                        factors.append(max(ratio, 1.0 / ratio))
            misses[name] = max(factors)
            print(f"{name:>15}:  " + "\n                  ".join(cells)
                  + f"\n                  SMC misses the paper by up to x{misses[name]:.2f}",
                  flush=True)
    best = min(misses, key=misses.get)
    if misses[best] <= AGREEMENT:
        print(f"the evidence picks {best!r}: its SMC is within x{misses[best]:.2f} of the "
              "paper's on all three")
    else:
        print(f"no reading's SMC comes within x{AGREEMENT:g} of the paper's on all three (the "
              f"closest, {best!r}, misses by x{misses[best]:.2f}): the evidence picks none, "
              "and the bundled files keep SI")


if __name__ == "__main__":
    main()
