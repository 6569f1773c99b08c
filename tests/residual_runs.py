"""Simulated runs with an undeclared effect, recorded as tdcr-run/1, for the residual tests.

A run is simulated once per test process for each set of parameters and copied from that cache
into the folder a caller asks for (so a test may edit its copy): the simulator is deterministic
per seed, so the copy is the run the caller would have made.
"""

from __future__ import annotations

import atexit
import functools
import json
import math
import shutil
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from app.studies.experiments import run_log_columns
from app.loop.headless import run_closed_loop
from app.records.header import RunConfig, RunHeader, RunRequest
from app.records.runlog import read_run, write_run
from control_core import allocate, load_controller, load_robot, load_trajectory, make_controller
from drivers.simulator import Simulator, load_plant


_CACHE: dict[str, Path] = {}


def _cache_folder() -> Path:
    if "folder" not in _CACHE:
        folder = Path(tempfile.mkdtemp(prefix="tdcr-residual-runs-"))
        atexit.register(shutil.rmtree, folder, True)
        _CACHE["folder"] = folder
    return _CACHE["folder"]


def _cached(record):
    """``record(folder, name, **options)`` made once per distinct options, then copied."""
    @functools.wraps(record)
    def wrapper(folder: Path, name: str, **options):
        key = json.dumps([record.__name__, options], sort_keys=True, default=repr)
        if key not in _CACHE:
            stem = f"run-{len(_CACHE)}"
            record(_cache_folder(), stem, **options)
            _CACHE[key] = _cache_folder() / stem
        source = _CACHE[key]
        Path(folder).mkdir(parents=True, exist_ok=True)
        for suffix in (".csv", ".json"):
            shutil.copyfile(source.with_suffix(suffix), Path(folder) / f"{name}{suffix}")
        return read_run(Path(folder) / f"{name}.csv")
    return wrapper


@_cached
def recorded_run(folder: Path, name: str, *, effects: dict | None = None, ei_scale: float = 1.0,
                 seed: int = 0, period: float = 6.0, plant: str = "rig",
                 friction_mu: float | None = None, controller: str = "AFSMC",
                 r_scale: float = 1.0, load_g: float = 0.0, load_start: float = 0.0,
                 record_load: bool = True):
    """``controller`` (AFSMC) on the circle with ``effects`` in the simulated world (the true
    E I scaled by ``ei_scale``, the true tendon radius R by ``r_scale``, the true capstan mu
    replaced by ``friction_mu``), recorded with the *declared* (bundled) experiment robot in
    the sidecar. ``load_g`` hangs at the tip from ``load_start`` (s), switched as an operator
    does from a console, and recorded as a console's run log records it (sidecar
    ``switched_load_at_start``, ``load_changes``) unless ``record_load`` is False."""
    declared = load_robot("experiment")
    true_robot = declared.replace(E=declared.E * ei_scale, R=declared.R * r_scale)
    params = load_controller("experiment")
    spec = load_plant(plant).with_effects(**(effects or {}))
    if load_g:
        spec = spec.with_load(load_g * 1e-3, "constant", start=load_start)
    if friction_mu is not None:
        spec = replace(spec, friction=replace(spec.friction, mu=friction_mu))
    trajectory = load_trajectory("circle", declared, period=period, cycles=1)
    log = run_closed_loop(declared, make_controller(controller, declared, params), trajectory,
                          Simulator(true_robot, spec, rate=params.rate), seed=seed)
    stem = folder / name
    sidecar = header(declared, params, plant, controller=controller, trajectory="circle",
                     period_s=period, cycles=1, seed=seed)
    if load_g and record_load:
        switched = {"grams": load_g, "mode": "constant"}
        sidecar["switched_load_at_start"] = switched if load_start == 0.0 else None
        sidecar["load_changes"] = [] if load_start == 0.0 else [{"t": load_start, **switched}]
    write_run(stem, sidecar, run_log_columns(log))
    return read_run(stem.parent / f"{stem.name}.csv")


def header(declared, params, plant: str, **request) -> dict:
    """The sidecar an experiment's writer gives a run of ``params`` on ``plant`` (what the world
    adds beyond the plant file is the test's undeclared effect, in no header)."""
    config = RunConfig(robot=declared.name, controller_set=params.name, rate_hz=params.rate,
                       leakage=params.fuzzy_s.leakage,
                       outer_integral=params.outer_integral.enabled, driver="simulator",
                       plant=plant, damping_ratio=None)
    request = RunRequest(**{"smooth": None, "load_g": 0.0, "load_mode": "constant",
                            "allocation": "antagonistic", "mu": None, **request})
    return RunHeader(name=declared.name, model="declared", software="test", config=config,
                     request=request).sidecar(declared.sidecar())


def reversal_program(t: float, seed: int) -> np.ndarray:
    """An open-loop generalized force (N) whose motion reverses several times a second (2.3-
    4.1 Hz components around a bias), ramped in over 0.5 s; the phases depend on ``seed``."""
    phases = np.random.default_rng(seed).uniform(0.0, 2.0 * math.pi, 4)
    r = min(t / 0.5, 1.0)
    r = r * r * (3.0 - 2.0 * r)
    return r * np.array([
        -2.0 - 2.0 * math.sin(2 * math.pi * 2.3 * t + phases[0])
        - 1.0 * math.sin(2 * math.pi * 4.1 * t + phases[1]),
        -2.5 - 1.5 * math.sin(2 * math.pi * 3.1 * t + phases[2])
        + 1.0 * math.sin(2 * math.pi * 3.7 * t + phases[3])])


@_cached
def reversal_run(folder: Path, name: str, *, effects: dict | None = None, seed: int = 0,
                 duration: float = 6.0, plant: str = "rig", friction_mu: float | None = None,
                 friction_sigma: float | None = None, declared_mu: float | None = None):
    """The simulator (``plant``, with ``effects``) driven open loop by :func:`reversal_program`
    (1 N pretension), recorded as tdcr-run/1 with the declared experiment robot: a path with
    frequent reversals and no controller, its commanded tensions in the u columns.
    ``declared_mu`` replaces the capstan mu of the declared robot (and so of the simulated one,
    unless ``friction_mu`` sets the plant's own)."""
    declared = load_robot("experiment")
    if declared_mu is not None:
        declared = declared.replace(friction=replace(declared.friction, mu=declared_mu))
    spec = replace(load_plant(plant).with_effects(**(effects or {})), seed=seed)
    if friction_mu is not None or friction_sigma is not None:
        spec = replace(spec, friction=replace(
            spec.friction, **({"mu": friction_mu} if friction_mu is not None else {}),
            **({"sigma": friction_sigma} if friction_sigma is not None else {})))
    sim = Simulator(declared, spec, rate=60.0)
    frame = sim.reset()
    rows = []
    for _ in range(int(round(duration * 60.0))):
        command = allocate(reversal_program(frame.t, seed), 1.0, 20.0).tensions
        tip = np.full(2, np.nan) if frame.tip is None else frame.tip
        rows.append((frame.t, frame.q, frame.dq, frame.tensions, tip, command,
                     sim.truth.friction))
        frame = sim.step(command)
    t, q, dq, tensions, tip, command, true_friction = (np.array(c) for c in zip(*rows))
    columns = {"t": t, "q1": q[:, 0], "q2": q[:, 1], "dq1": dq[:, 0], "dq2": dq[:, 1],
               **{f"f{i + 1}": tensions[:, i] for i in range(4)},
               "x": tip[:, 0], "y": tip[:, 1], "xd": np.full(t.size, np.nan),
               "yd": np.full(t.size, np.nan), **{f"u{i + 1}": command[:, i] for i in range(4)},
               "true_friction1": true_friction[:, 0], "true_friction2": true_friction[:, 1]}
    stem = folder / name
    sidecar = {**declared.sidecar(), "name": declared.name, "seed": seed,
               "controller": "open-loop", "plant": plant}
    write_run(stem, sidecar, columns)
    return read_run(stem.parent / f"{stem.name}.csv")
