"""Ten-minute runs over seeds (app/studies/long_runs.py, experiments/long_runs.py): the live core's
default controller keeps its switching term bounded; the paper's Eq. (19) at 60 Hz does not.

Each claim is over ten seeds (the random initial rule centres and the sensor noise): whether one
run bursts, and when, depends on its seed and on floating-point details, so no single run is
asserted. The figures these bounds come from: ``python experiments/long_runs.py``.
"""

from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from app.studies.long_runs import BURST_FACTOR, long_run
from control_core import load_controller
from control_core.metrics import proportion_interval, seed_interval

SEEDS = range(10)
CYCLES = 30  # 10 min of 20 s cycles


def _long_run(job):
    return long_run(*job)


@pytest.fixture(scope="module")
def pool():
    with ProcessPoolExecutor(max_workers=2) as executor:
        yield executor


@pytest.fixture(scope="module")
def live_defaults():
    """The controller and Fuzzy_s leakage `tdcr core` starts a run with when told nothing."""
    from app.cli import build_parser
    from app.wire.messages import Start

    args = build_parser().parse_args(["core"])
    return Start().controller, args.leakage


@pytest.mark.parametrize("robot, plant", [("experiment", "ideal"), ("experiment", "rig"),
                                          ("simulation", "ideal"), ("simulation", "rig")])
def test_the_live_default_stays_bounded_for_ten_minutes_over_seeds(pool, live_defaults, robot,
                                                                   plant):
    kind, leakage = live_defaults
    W = float(np.max(load_controller(robot).W))
    for path in ("circle", "compound"):
        runs = list(pool.map(_long_run, [(robot, plant, path, kind, leakage, CYCLES, seed)
                                         for seed in SEEDS]))
        assert all(r.onset is None for r in runs), [r.onset for r in runs]  # no seed bursts
        assert max(r.max_switching for r in runs) < 2.0 * W
        ratio = seed_interval([r.last_rmse / r.first_rmse for r in runs])
        assert ratio.high < 1.5, (path, str(ratio))  # the last cycle as good as the first


@pytest.mark.parametrize("plant", ["ideal", "rig"])
def test_the_paper_law_bursts_within_ten_minutes_on_the_experiment_robot(pool, plant):
    """Eq. (19) as printed at 60 Hz: what AFSMC-RA's slope bound is there for. A leakage of
    0.3 1/s (the live core's default before AFSMC-RA) delays the burst (docs/reproduction.md
    item 8: it does not stop it within 10 min in most seeds, which this does not assert)."""
    printed = list(pool.map(_long_run, [("experiment", plant, "circle", "AFSMC", 0.0, CYCLES,
                                          seed) for seed in SEEDS]))
    burst = [r for r in printed if r.onset is not None]
    low, _ = proportion_interval(len(burst), len(printed))
    assert low > 0.5, len(burst)  # most seeds burst, with 95 % confidence
    assert np.median([r.last_rmse / r.first_rmse for r in burst]) > 10.0
    assert max(r.max_switching for r in burst) > BURST_FACTOR * 1.0
    median_onset = np.median([r.onset for r in burst])
    # the leakage only delays it: no seed bursts before the median seed of the law as printed
    # (a seed that does not burst within the run counts as later still)
    leaked = pool.map(_long_run, [("experiment", plant, "circle", "AFSMC", 0.3, CYCLES, seed)
                                  for seed in SEEDS])
    assert all(r.onset is None or r.onset > median_onset for r in leaked)
