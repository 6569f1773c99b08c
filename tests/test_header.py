"""The run header (``app.records.header``): every writer writes it, a log reads back into the
config and the request that made it, a rerun from it is the same run, and logs written before
it still read."""

from __future__ import annotations

import numpy as np
import pytest

from app.records.header import (HEADER_VERSION, HeaderError, RunConfig, RunRequest, legacy_header,
                                read_header)
from app.records.runlog import RunLogError, read_run, write_run
from app.studies.experiments import execute, run_log_columns, run_setup
from app.studies.runs import RunSpec
from control_core import load_robot

SPEC = RunSpec(robot="experiment", plant="rig", controller="AFSMC", trajectory="circle",
               period=6.0, cycles=1, load_g=50.0, seed=3, mu=0.3)


def _recorded(tmp_path, spec: RunSpec):
    result = execute(spec)
    write_run(tmp_path / "run", result.sidecar, run_log_columns(result.log))
    return result, read_run(tmp_path / "run.csv")


def test_an_experiment_s_log_reads_back_into_its_config_and_request_and_reruns_alike(tmp_path):
    result, run = _recorded(tmp_path, SPEC)
    config, request = run_setup(SPEC)
    assert run.header.config == config and run.header.request == request
    assert run.header.header == HEADER_VERSION and run.header.model == "declared"
    assert (request.load_g, request.mu, config.damping_ratio) == (50.0, 0.3, None)
    # the header is the whole set-up: a spec made from it gives the same run, bit for bit
    again = execute(RunSpec(robot=config.robot, plant=config.plant,
                            controller=request.controller, trajectory=request.trajectory,
                            period=request.period_s, cycles=request.cycles,
                            load_g=request.load_g, load_mode=request.load_mode,
                            allocation=request.allocation, seed=request.seed, mu=request.mu))
    np.testing.assert_array_equal(again.log.true_tip, result.log.true_tip)
    assert result.rate_hz == config.rate_hz == 60.0


def test_a_header_of_another_version_or_shape_is_refused_naming_what(tmp_path):
    result, run = _recorded(tmp_path, RunSpec(robot="experiment", plant="rig",
                                              controller="SMC", trajectory="circle",
                                              period=6.0, cycles=1))
    sidecar = dict(result.sidecar)
    with pytest.raises(HeaderError, match="header version 9; this reads 2"):
        read_header({**sidecar, "header": 9}, "x.json")
    bad = {**sidecar, "request": {**sidecar["request"], "cycles": "two"}}
    with pytest.raises(RunLogError, match=r"header.*Expected `int`, got `str` - at "
                                          r"`\$.request.cycles`"):
        write_run(tmp_path / "bad", bad, run_log_columns(result.log))
    assert not (tmp_path / "bad.json").exists() and not (tmp_path / "bad.csv").exists()
    with pytest.raises(RunLogError, match="Object contains unknown field `rate`"):
        write_run(tmp_path / "bad", {**sidecar, "config": {**sidecar["config"], "rate": 60.0}},
                  run_log_columns(result.log))


# what the two writers wrote before the header (the live core's and an experiment's, as of
# tdcr-bus/4): the keys, not the values, are what matters here
_ROBOT = load_robot("experiment").sidecar()
_LIVE_BEFORE = {**_ROBOT, "name": "experiment", "model": "declared", "controller": "AFSMC-RA",
                "controller_set": "experiment", "fuzzy_s_leakage": 0.1, "trajectory": "circle",
                "smooth": True, "period_s": 8.0, "cycles": 2, "rate_hz": 120.0,
                "driver": "simulator (rig plant, structural damping 29.8 N s/m, undeclared)",
                "plant": "rig", "plant_damping_ratio": 0.25, "seed": 0,
                "started": "2026-12-21T10:00:00+00:00", "software": "tdcr-console 0.9",
                "switched_load_at_start": None, "sensor_noise": [2.5e-4, 0.02],
                "config": {"version": 1, "robot": "experiment", "plant": "rig",
                           "outer_integral": False, "rate": 120.0, "leakage": 0.1}}
_EXPERIMENT_BEFORE = {**_ROBOT, "name": "experiment", "controller": "SMC",
                      "controller_set": "experiment", "trajectory": "compound",
                      "period_s": 10.0, "cycles": 3, "plant": "mujoco", "load_g": 100.0,
                      "load_mode": "pulley", "allocation": "antagonistic", "seed": 7,
                      "rate_hz": 60.0, "software": "tdcr-console 0.9"}


def test_logs_written_before_the_header_still_read(tmp_path):
    live = legacy_header(_LIVE_BEFORE, "live.json")
    assert live.header == 1 and live.config == RunConfig(
        robot="experiment", controller_set="experiment", rate_hz=120.0, leakage=0.1,
        outer_integral=False, driver="simulator", plant="rig", damping_ratio=0.25)
    assert live.request == RunRequest(controller="AFSMC-RA", trajectory="circle", period_s=8.0,
                                      cycles=2, smooth=True, seed=0, load_g=0.0,
                                      load_mode="constant", allocation="antagonistic", mu=None)
    old = legacy_header(_EXPERIMENT_BEFORE, "experiment.json")
    assert (old.config.driver, old.config.plant, old.config.damping_ratio) == ("mujoco",
                                                                              "mujoco", None)
    assert (old.request.load_g, old.request.load_mode, old.request.smooth) == (100.0, "pulley",
                                                                               None)
    # a whole log of then, read from disk: its header is the one above
    stem = tmp_path / "before"
    write_run(stem, _LIVE_BEFORE, {"t": np.arange(12) / 60.0,
                                   **{k: np.zeros(12) for k in ("q1", "q2", "dq1", "dq2", "f1",
                                                               "f2", "f3", "f4", "x", "y",
                                                               "xd", "yd")}})
    assert read_run(tmp_path / "before.csv").header == live


def test_a_log_from_before_that_lacks_what_its_writer_wrote_says_which_keys():
    lacking = {k: v for k, v in _LIVE_BEFORE.items() if k not in ("fuzzy_s_leakage", "cycles")}
    with pytest.raises(HeaderError, match="lacks cycles, fuzzy_s_leakage: the run cannot be set "
                                          "up again"):
        legacy_header(lacking, "live.json")
    foreign = {**_ROBOT, "name": "somebody's"}
    with pytest.raises(HeaderError, match="lacks allocation, controller, controller_set"):
        read_header(foreign, "foreign.json")


def test_the_live_header_names_the_driver_it_ran_on(tmp_path):
    from app.live.setup import CoreConfig

    assert CoreConfig(plant="mujoco").run_config(60.0).driver == "mujoco"
    replay = CoreConfig(replay=str(tmp_path / "r.csv")).run_config(60.0)
    assert (replay.driver, replay.plant, replay.damping_ratio, replay.robot) == (
        "replay", None, None, str(tmp_path / "r.csv"))
    rig = CoreConfig(rig="my-rig.toml").run_config(250.0)
    assert (rig.driver, rig.plant, rig.rate_hz) == ("rig", None, 250.0)
