"""Simulated runs with an undeclared effect, recorded as tdcr-run/1, for the residual tests."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from app.experiments import run_log_columns
from app.headless import run_closed_loop
from app.runlog import read_run, write_run
from control_core import load_controller, load_robot, load_trajectory, make_controller
from drivers.simulator import Simulator, load_plant


def recorded_run(folder: Path, name: str, *, effects: dict | None = None, ei_scale: float = 1.0,
                 seed: int = 0, period: float = 6.0, plant: str = "rig",
                 friction_mu: float | None = None):
    """AFSMC on the circle with ``effects`` in the simulated world (the true E I scaled by
    ``ei_scale``, the true capstan mu replaced by ``friction_mu``), recorded with the *declared*
    (bundled) experiment robot in the sidecar."""
    declared = load_robot("experiment")
    true_robot = declared.replace(E=declared.E * ei_scale)
    params = load_controller("experiment")
    spec = load_plant(plant).with_effects(**(effects or {}))
    if friction_mu is not None:
        spec = replace(spec, friction=replace(spec.friction, mu=friction_mu))
    trajectory = load_trajectory("circle", declared, period=period, cycles=1)
    log = run_closed_loop(declared, make_controller("AFSMC", declared, params), trajectory,
                          Simulator(true_robot, spec, rate=params.rate), seed=seed)
    stem = folder / name
    sidecar = {**declared.sidecar(), "name": declared.name, "seed": seed, "controller": "AFSMC",
               "controller_set": params.name, "trajectory": "circle", "period_s": period,
               "cycles": 1, "plant": plant}
    write_run(stem, sidecar, run_log_columns(log))
    return read_run(stem.parent / f"{stem.name}.csv")
