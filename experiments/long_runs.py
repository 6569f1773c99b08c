"""Long runs over seeds: how often, and how soon, Fuzzy_s ratchets up ("bursts") at the control rate.

The paper's runs last two cycles (43 s); a console run lasts as long as the operator lets it. In
a sampled loop Eq. (19) can ratchet: a disturbance in s reaches the outer rules of Fuzzy_s,
Eq. (19) raises them, the steeper W_hat chatters at the control rate, which raises them further
(docs/reproduction.md, item 8). Whether and when that happens in one run depends on the seed
(the random initial rule centres and the sensor noise) and, for one seed, on floating-point
details: a single run is no evidence either way. This runs every (robot, plant, path) with
``--seeds`` seeds and prints, per controller setting:

* burst: how many seeds' runs had |W_hat| pass ``5 W`` (five times the SMC switching gain the
  term replaces), with the Wilson 95 % interval of that proportion;
* onset: the time |W_hat| first passed it (median, and the earliest and latest over seeds);
* last / first: the RMSE of the last cycle over that of the first, mean and 95 % t-interval over
  seeds (paired by seed: one ratio per run);
* max |W_hat| (N): mean over seeds, and the largest.

Errors are of the simulator's true tip. Seeds run in parallel across the machine's cores.

    python experiments/long_runs.py [--seeds 10] [--cycles 30] [--leakages 0 0.3]
        [--kinds AFSMC AFSMC-RA] [--robots experiment simulation] [--plants ideal rig] [--jobs N]
"""

from __future__ import annotations

import argparse
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from app.studies.long_runs import BURST_FACTOR, LongRun, long_run
from control_core.metrics import proportion_interval, seed_interval


def _run(job: tuple) -> LongRun:
    return long_run(*job)


def summary_line(runs: list[LongRun]) -> str:
    """The figures of one setting over its seeds, as printed."""
    n = len(runs)
    onsets = sorted(r.onset for r in runs if r.onset is not None)
    low, high = proportion_interval(len(onsets), n)
    onset = (f"onset {np.median(onsets):5.0f} s [{onsets[0]:.0f}, {onsets[-1]:.0f}]"
             if onsets else f"onset {'-':>5}        {'':>10}")
    ratio = seed_interval([r.last_rmse / r.first_rmse for r in runs])
    peaks = [r.max_switching for r in runs]
    return (f"burst {len(onsets):2d}/{n} [{low:.2f}, {high:.2f}]  {onset}  "
            f"last/first {ratio}  max|W| {np.mean(peaks):5.2f} (max {max(peaks):5.2f})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--cycles", type=int, default=30)
    parser.add_argument("--leakages", type=float, nargs="+", default=[0.0, 0.3])
    parser.add_argument("--kinds", nargs="+", default=["AFSMC", "AFSMC-RA"])
    parser.add_argument("--robots", nargs="+", default=["experiment", "simulation"])
    parser.add_argument("--plants", nargs="+", default=["ideal", "rig"])
    parser.add_argument("--paths", nargs="+", default=["circle", "compound"])
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    if args.seeds < 2:
        parser.error("--seeds needs at least 2 for an interval")
    print(f"{args.cycles} cycles of 20 s, {args.seeds} seeds each; burst: |W_hat| > "
          f"{BURST_FACTOR:g} W; intervals 95 %")
    settings = [(robot, plant, path, kind, leakage) for robot in args.robots
                for plant in args.plants for path in args.paths for kind in args.kinds
                for leakage in args.leakages]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for setting in settings:
            jobs = [(*setting, args.cycles, seed) for seed in range(args.seeds)]
            runs = list(pool.map(_run, jobs))
            robot, plant, path, kind, leakage = setting
            print(f"{robot:>10} {plant:>5} {path:>8} {kind:>6} leakage {leakage:<4g} "
                  + summary_line(runs), flush=True)


if __name__ == "__main__":
    main()
