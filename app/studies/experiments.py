"""The paper's experiments, headless, on the simulator (``tdcr experiment NAME --out DIR``).

Each experiment is a list of runs (robot set, plant, controller, trajectory, period, load); each
run is one closed loop at the controller's rate, scored on the simulator's *true* tip (the
tracker's own noise is not a tracking error), recorded as a ``tdcr-run/1`` log, and summarised in
the paper's table layout beside the paper's own numbers (``app/studies/report.py``).
"""

from __future__ import annotations

from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Callable

import numpy as np

from app import software_version
from app.loop.allocators import antagonistic, single_tendon
from app.loop.headless import RunLog, run_closed_loop
from app.records.header import (RunConfig, RunHeader, RunRequest, config_params,
                                controller_params, simulated_plant)
from app.records.runlog import INTERNAL_COLUMNS
from app.records.shape_columns import shape_columns, shape_sidecar
from app.studies.runs import (LOADS_G, MAX_RATE, PERIODS, REFERENCE_RATE, TRAJECTORIES,
                              RunResult, RunSpec)
from control_core import load_robot, load_trajectory, make_controller
from control_core.metrics import error_sd, fermse, rmse, shape_error, tracking_errors
from control_core.paths import Arc
from drivers.plants import load_any_plant, make_driver

def circle_center(trajectory: object) -> np.ndarray | None:
    """The centre of a path that is one full circle (so Eq. 22, SE, applies), else None."""
    path = getattr(getattr(trajectory, "base", trajectory), "path", None)
    segments = getattr(path, "segments", ())
    full_turn = 2.0 * np.pi - 1e-9
    if len(segments) == 1 and isinstance(segments[0], Arc) and abs(segments[0].sweep) >= full_turn:
        return np.asarray(segments[0].center, dtype=float)
    return None


def run_setup(spec: RunSpec) -> tuple[RunConfig, RunRequest]:
    """The run header's config and request of ``spec``: the controller set named as its robot
    at its rate, the plant file as it is (no damping added), the load hung from the start."""
    params = controller_params(spec.robot, rate=spec.rate)  # the set file's leakage, integral
    config = RunConfig(robot=spec.robot, controller_set=spec.robot, rate_hz=params.rate,
                       leakage=params.fuzzy_s.leakage,
                       outer_integral=params.outer_integral.enabled,
                       driver="mujoco" if spec.plant == "mujoco" else "simulator",
                       plant=spec.plant, damping_ratio=None)
    request = RunRequest(controller=spec.controller, trajectory=spec.trajectory,
                         period_s=spec.period, cycles=spec.cycles, smooth=None, seed=spec.seed,
                         load_g=spec.load_g, load_mode=spec.load_mode,
                         allocation=spec.allocation, mu=spec.mu)
    return config, request


def execute(spec: RunSpec) -> RunResult:
    """One closed-loop run of ``spec``, scored; built from its run header (``run_setup``)."""
    config, request = run_setup(spec)
    robot = load_robot(config.robot)
    params = config_params(config)
    plant = simulated_plant(config, request, robot)
    trajectory = load_trajectory(request.trajectory, robot, period=request.period_s,
                                 cycles=request.cycles, smooth=request.smooth)
    # a run without Eq. (12) shows the pushes it commands: every plant makes them slack
    driver = make_driver(robot, plant, params.rate, allow_push=spec.allocation == "single")
    if hasattr(driver, "keep_shapes"):  # a plant with its own shape (MuJoCo): record it
        driver.keep_shapes()
    allocator = single_tendon if spec.allocation == "single" else antagonistic(robot)
    log = run_closed_loop(robot, make_controller(spec.controller, robot, params), trajectory,
                          driver, allocator=allocator, seed=spec.seed)
    errors = tracking_errors(log.true_tip, log.tip_desired)
    center = circle_center(trajectory)
    on_path = log.t >= getattr(trajectory, "lead_in", 0.0)
    has_estimate = "Fuzzy_f" in spec.controller or spec.controller.startswith("AFSMC")
    friction_error = fermse(log.f_hat, log.true_friction) if has_estimate else None
    metrics = {
        "rmse_mm": rmse(log.true_tip, log.tip_desired) * 1e3,
        "sd_mm": error_sd(log.true_tip, log.tip_desired) * 1e3,
        "se_mm": None if center is None else shape_error(log.true_tip[on_path], center) * 1e3,
        "rmse_rel_pct": rmse(log.true_tip, log.tip_desired) / robot.L * 100.0,
        "sd_rel_pct": error_sd(log.true_tip, log.tip_desired) / robot.L * 100.0,
        "fermse_N": None if friction_error is None else [float(x) for x in friction_error],
        "dynamic_term_N": float(np.mean(np.linalg.norm(log.dynamic, axis=1))),
        "min_tension_N": float(log.tensions.min()),
        "max_tension_N": float(log.tensions.max()),
        "rmse_tracker_mm": _tracker_rmse(log) * 1e3,
    }
    header = RunHeader(name=robot.name, model="declared", software=software_version(),
                       config=config, request=request)
    sidecar = header.sidecar(robot.sidecar())
    # the frames the log's rows saw: the reset's, then every step's but the last
    shape = driver.kept_shapes()[:len(log.t)] if hasattr(driver, "kept_shapes") else None
    if shape is not None:
        sidecar["shape"] = shape_sidecar(shape.shape[1])
    return RunResult(spec=spec, log=log, errors=errors, metrics=metrics,
                     slack_commands=driver.slack_count, sidecar=sidecar, shape=shape)


def _tracker_rmse(log: RunLog) -> float:
    seen = np.all(np.isfinite(log.tip), axis=1)
    return rmse(log.tip[seen], log.tip_desired[seen]) if np.count_nonzero(seen) > 1 else np.nan


# -- the experiments --------------------------------------------------------------------------

def _pairs(robot: str, plant: str, controllers: tuple[str, ...], **kw) -> list[RunSpec]:
    return [RunSpec(robot=robot, plant=plant, controller=c, trajectory=t, **kw)
            for t in TRAJECTORIES for c in controllers]


# the paper's pair, and beside it AFSMC-RA (beyond the paper: control_core/rate_aware.py)
COMPARED = ("SMC", "AFSMC", "AFSMC-RA")


def appendix_b() -> list[RunSpec]:
    """Fig. B.1 and Fig. 6: simulation robot (Table B.1), Dahl friction, SMC vs AFSMC."""
    return _pairs("simulation", "ideal", COMPARED)


def free_space() -> list[RunSpec]:
    """Table 2: experiment robot on the simulated rig, SMC vs AFSMC; plus one AFSMC run without
    the antagonistic allocation, to show what Eq. (12) prevents (slack)."""
    runs = _pairs("experiment", "rig", COMPARED)
    runs.append(RunSpec(robot="experiment", plant="rig", controller="AFSMC", trajectory="circle",
                        allocation="single"))
    return runs


def ablation() -> list[RunSpec]:
    """Table 3: AFSMC, SMC+Fuzzy_f, SMC+Fuzzy_s, SMC."""
    return _pairs("experiment", "rig", ("AFSMC", "SMC+Fuzzy_f", "SMC+Fuzzy_s", "SMC"))


def load_constant() -> list[RunSpec]:
    """Table 4: 50 g and 100 g at the tip from the start."""
    return [spec for grams in LOADS_G
            for spec in _pairs("experiment", "rig", COMPARED, load_g=grams)]


def load_variable() -> list[RunSpec]:
    """Table 5: 50 g and 100 g through a sideways fixed pulley (Fig. 10)."""
    return [spec for grams in LOADS_G
            for spec in _pairs("experiment", "rig", COMPARED, load_g=grams,
                               load_mode="pulley")]


def speeds() -> list[RunSpec]:
    """Tables 6 and 7: periods 20, 10, 6 s (Exp. D1-D3), RMRC vs AFSMC."""
    return [spec for period in PERIODS.values()
            for spec in _pairs("experiment", "rig", ("RMRC", "AFSMC", "AFSMC-RA"),
                               period=period)]


EXPERIMENTS: dict[str, Callable[[], list[RunSpec]]] = {
    "appendix-b": appendix_b, "free-space": free_space, "ablation": ablation,
    "load-constant": load_constant, "load-variable": load_variable, "speeds": speeds,
}


def run_experiment(name: str, out: Path, *, progress: bool = True,
                   cycles: int | None = None, rate: float | None = None, seeds: int = 1,
                   jobs: int | None = None,
                   reference_rate: float | None = REFERENCE_RATE,
                   plant: str | None = None, cluster: str | None = None) -> Path:
    """Run every run of experiment ``name`` and write ``out/name/``; returns that folder.
    ``cycles`` and ``rate`` (Hz) override the paper's two cycles and the controller file's
    rate for every run. ``seeds``: every run with seeds 0..seeds-1 (the random initial rule
    centres and the sensor noise), ``jobs`` processes at once (default: one per core), so
    that every table gives its seed spread. ``reference_rate``: every run also at this rate,
    reported in a column of its own (None or 0: not; nor when it is ``rate``). ``plant``: every
    run on this plant (e.g. ``mujoco``) instead of the experiment's own; the report's folder is
    ``name-PLANT``. ``cluster``: the address of a Dask ``distributed`` scheduler whose workers
    run the runs instead of a local pool (the same reports; ``ClusterPool``)."""
    return run_experiments([name], out, progress=progress, cycles=cycles, rate=rate,
                           seeds=seeds, jobs=jobs, reference_rate=reference_rate,
                           plant=plant, cluster=cluster)[0]


def run_experiments(names: list[str], out: Path, *, progress: bool = True,
                    cycles: int | None = None, rate: float | None = None, seeds: int = 1,
                    jobs: int | None = None,
                    reference_rate: float | None = REFERENCE_RATE,
                    plant: str | None = None, cluster: str | None = None) -> list[Path]:
    """:func:`run_experiment` for each of ``names`` (same options), on one process pool: every
    run of every experiment is queued at once, and an experiment's report (its figures drawn
    in the pool) is written as soon as its runs are done, while the later experiments' runs go
    on; so the pool starts once and no core waits at an experiment's end. Returns the folders,
    in the order of ``names``."""
    import threading

    from app.studies.report import write_report  # matplotlib is only needed here

    plans = [(name, *_plan(name, out, cycles=cycles, rate=rate, seeds=seeds,
                           reference_rate=reference_rate, plant=plant)) for name in names]
    runs = sum(len(specs) for _, _, specs in plans)
    with (_executor(runs, jobs) if cluster is None else ClusterPool(cluster)) as pool:
        if pool is None:  # a few runs: here, one after the other
            for name, folder, specs in plans:
                write_report(name, _collect(name, map(partial(
                    execute_and_record, runs=folder / "runs"), specs), len(specs), progress),
                    folder)
            return [folder for _, folder, _ in plans]
        # each run's log is written where it ran: its text (every number, some 60 million at
        # the 1 kHz column) costs more than its simulation, and one process alone wrote them
        queued = [[pool.submit_run(spec, folder / "runs") if cluster else
                   pool.submit(execute_and_record, spec, folder / "runs") for spec in specs]
                  for _, folder, specs in plans]
        reports: list[threading.Thread] = []
        failed: list[BaseException] = []

        def report(name: str, results: list[RunResult], folder: Path) -> None:
            try:  # a cluster's workers may not see this machine's folders: figures here
                write_report(name, results, folder, None if cluster else pool)
            except BaseException as exc:  # raised again below, in the caller's thread
                failed.append(exc)

        try:
            for index, (name, folder, specs) in enumerate(plans):
                results = _collect(name, (f.result() for f in queued[index]), len(specs),
                                   progress)
                queued[index] = []  # the results live as long as their report, no longer
                # its figures are queued behind the runs still to come: the cores stay busy
                reports.append(threading.Thread(target=report, args=(name, results, folder),
                                                name=f"report {name}"))
                reports[-1].start()
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)  # a failed run: the rest is not run
            raise
        finally:
            for thread in reports:
                thread.join()
        if failed:
            raise failed[0]
    return [folder for _, folder, _ in plans]


def _plan(name: str, out: Path, *, cycles: int | None, rate: float | None, seeds: int,
          reference_rate: float | None, plant: str | None) -> tuple[Path, list[RunSpec]]:
    """The folder and the runs of experiment ``name`` with run_experiment's options."""
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r} (known: {', '.join(EXPERIMENTS)}, all)")
    specs = EXPERIMENTS[name]()
    if plant is not None:
        load_any_plant(plant)  # a plant that is not there says so before any run
        specs = [replace(spec, plant=str(plant)) for spec in specs]
    if cycles is not None:
        specs = [replace(spec, cycles=cycles) for spec in specs]
    if rate is not None:
        if not 0.0 < rate <= MAX_RATE:
            raise ValueError(f"the control rate must be in (0, {MAX_RATE:g}] Hz, got {rate:g}")
        specs = [replace(spec, rate=rate) for spec in specs]
    if not (isinstance(seeds, int) and 1 <= seeds <= MAX_SEEDS):
        raise ValueError(f"seeds must be a whole number in [1, {MAX_SEEDS}], got {seeds}")
    specs = [replace(spec, seed=seed) for seed in range(seeds) for spec in specs]
    if reference_rate:
        if not 0.0 < reference_rate <= MAX_RATE:
            raise ValueError(f"the reference rate must be in (0, {MAX_RATE:g}] Hz, got "
                             f"{reference_rate:g}")
        if reference_rate != rate:
            specs += [replace(spec, rate=reference_rate, reference=True) for spec in specs]
    folder = Path(out) / (name if plant is None else f"{name}-{Path(str(plant)).stem}")
    (folder / "runs").mkdir(parents=True, exist_ok=True)
    return folder, specs


def _collect(name: str, results, total: int, progress: bool) -> list[RunResult]:
    if progress:
        from tqdm import tqdm
        results = tqdm(results, total=total, desc=name, unit="run", leave=True)
    return list(results)


def execute_and_record(spec: RunSpec, runs: Path) -> RunResult:
    """``execute``, then the run's log written into the folder ``runs``. A reference run comes
    back without its log (the report reads its metrics only; the log is on disk)."""
    from app.records.runlog import write_run

    result = execute(spec)
    write_run(runs / spec.name, result.sidecar, run_log_columns(result.log, result.shape))
    if spec.reference:  # not sent back through the pool: some 10 MB a run at 1 kHz
        result = replace(result, log=None, shape=None)
    return result


MAX_SEEDS = 1000


def _executor(runs: int, jobs: int | None):
    """A process pool for more than a handful of runs (each run is independent and seeded, so
    the results do not depend on where it ran), else none: a pool's start costs more."""
    import contextlib
    import os
    from concurrent.futures import ProcessPoolExecutor

    jobs = jobs or os.cpu_count() or 1
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    if jobs == 1 or runs < 4 * jobs:
        return contextlib.nullcontext(None)
    return ProcessPoolExecutor(max_workers=jobs)


class ClusterPool:
    """The runs on a Dask ``distributed`` cluster (``tdcr experiment --cluster ADDRESS``): each
    run is ``execute`` on a worker (the same seeded, deterministic function the local pool
    runs, so the same results), and its log is written here, where the report is, since a
    worker on another machine does not see this folder. Its futures are ``distributed``'s:
    ``result()`` and ``cancel()``, as the local pool's."""

    def __init__(self, address: str) -> None:
        try:
            from distributed import Client
        except ImportError:
            raise RuntimeError("--cluster needs Dask's distributed: pip install -e "
                               "'.[cluster]'") from None
        self.client = Client(address, set_as_default=False)
        self.futures: list = []

    def __enter__(self) -> "ClusterPool":
        return self

    def __exit__(self, *exc: object) -> None:
        self.client.close()

    def submit_run(self, spec: RunSpec, runs: Path) -> "_Recorded":
        future = self.client.submit(execute, spec, pure=False)
        self.futures.append(future)
        return _Recorded(future, runs)

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        if cancel_futures:
            self.client.cancel(self.futures)


class _Recorded:
    """A cluster run's future whose result is recorded here, as ``execute_and_record`` does."""

    def __init__(self, future: object, runs: Path) -> None:
        self.future, self.runs = future, runs

    def result(self) -> RunResult:
        from app.records.runlog import write_run

        result = self.future.result()
        write_run(self.runs / result.spec.name, result.sidecar,
                  run_log_columns(result.log, result.shape))
        return replace(result, log=None, shape=None) if result.spec.reference else result


def run_log_columns(log: RunLog, shape: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The ``tdcr-run/1`` columns of a run, with the simulator's truth as extra columns, and
    ``shape`` (the plant's own backbone, app/records/shape_columns.py) where there is one."""
    columns = {"t": log.t, "q1": log.q[:, 0], "q2": log.q[:, 1], "dq1": log.dq[:, 0],
               "dq2": log.dq[:, 1]}
    for i in range(4):
        columns[f"f{i + 1}"] = log.tensions[:, i]
    columns.update({"x": log.tip[:, 0], "y": log.tip[:, 1], "xd": log.tip_desired[:, 0],
                    "yd": log.tip_desired[:, 1]})
    for i in range(4):  # what reached the actuators: a push command is recorded as slack (0 N)
        columns[f"u{i + 1}"] = np.maximum(log.command[:, i], 0.0)
    internal = np.column_stack([log.true_tip, log.true_friction, log.f_hat, log.switching,
                                log.s, log.force])
    columns.update(zip(INTERNAL_COLUMNS, internal.T))
    if shape is not None:
        columns.update(shape_columns(log.t, shape))
    return columns
