"""The set-up contract: one CoreConfig from the command line, handed whole to a core, kept in its
run logs and read back from them."""

import msgspec
import pytest

from app.cli import build_parser
from app.live.core_process import build_core, serve
from app.live.setup import CoreConfig
from app.records.runlog import read_run
from app.wire.bus import MemoryBus
from app.wire.messages import Start, TakeControl, decode, encode


def test_the_console_hands_its_core_the_config_the_same_options_give_tdcr_core():
    shared = ["--robot", "simulation", "--plant", "ideal", "--rate", "120", "--leakage", "0.2",
              "--damping-ratio", "0.1", "--record", "elsewhere", "--arm", "arm2",
              "--scheduling", "normal"]
    core = CoreConfig.from_args(build_parser().parse_args(
        ["core", *shared, "--listen", "tcp/127.0.0.1:17000"]))
    console = CoreConfig.from_args(build_parser().parse_args(
        ["console", *shared, "--bus", "tcp/127.0.0.1:17000"]))
    assert console == core
    assert (core.robot, core.rate, core.leakage, core.damping_ratio, core.record, core.arm) == \
        ("simulation", 120.0, 0.2, 0.1, "elsewhere", "arm2")
    assert CoreConfig.from_json(core.to_json()) == core  # what crosses to the core's process


@pytest.mark.parametrize("text, fragment", [
    ("{not json", "core config: not JSON"),
    ('{"rate": "fast"}', "core config: Expected `float | null`, got `str` - at `$.rate`"),
    ('{"scheduling": "rt"}', "core config: Invalid enum value 'rt' - at `$.scheduling`"),
    ('{"colour": 1}', "core config: Object contains unknown field `colour`"),
    ('{"version": 9}', "core config: version 9, this core reads 1"),
])
def test_a_config_that_is_not_one_is_refused_naming_what_is_wrong(text, fragment):
    with pytest.raises(ValueError) as error:
        CoreConfig.from_json(text)
    assert str(error.value).startswith(fragment), str(error.value)


def test_a_run_log_reads_back_into_the_config_that_set_its_core_up(tmp_path):
    config = CoreConfig(plant="ideal", record=str(tmp_path / "runs"), rate=120.0, leakage=0.1,
                        damping_ratio=0.0)
    core, driver = build_core(config)
    assert (core.dt, core.params.fuzzy_s.leakage) == (1 / 120.0, 0.1)
    hub = MemoryBus.Hub()
    console = MemoryBus(hub)
    console.declare_alive("tdcr/alive/console/test")
    script = {1: TakeControl(), 5: Start(controller="SMC", trajectory="circle", period=6.0,
                                         cycles=1)}

    def on_state(key, payload):  # (a command sent before the core listens is lost)
        command = script.pop(decode(payload).seq, None)
        if command is not None:
            console.publish("tdcr/command", encode(msgspec.structs.replace(command,
                                                                           console="test")))
    console.subscribe("tdcr/state", on_state)
    serve(core, driver, MemoryBus(hub), max_cycles=1800, pace=False)
    (log,) = (tmp_path / "runs").glob("*.csv")
    run = read_run(log)
    assert CoreConfig.from_sidecar(run.sidecar) == config
    # the run header: the world it resolves to, what a retrack and an experiment build from
    assert run.header.config == config.run_config(120.0)
    assert (run.header.config.plant, run.header.config.damping_ratio) == ("ideal", 0.0)
    assert run.header.request.controller == "SMC" and run.header.config.leakage == 0.1


def test_a_log_without_a_config_reads_as_none():
    assert CoreConfig.from_sidecar({"robot": {}}) is None
    with pytest.raises(msgspec.ValidationError):
        CoreConfig.from_sidecar({"config": {"rate": "fast"}})


def test_tdcr_core_refuses_a_bad_config_in_one_line(capsys):
    from app.cli import main

    assert main(["core", "--config", '{"plant": 3}']) == 2
    err = capsys.readouterr().err
    assert err.startswith("tdcr: error: core config: Expected `str`, got `int` - at `$.plant`")
    assert len(err.splitlines()) == 1


@pytest.mark.parametrize("plant, noise", [("rig", (0.15e-3, 0.05)), ("ideal", (0.0, 0.0))])
def test_the_status_states_the_sensors_noise_of_the_plant_file(tmp_path, plant, noise):
    core, driver = build_core(CoreConfig(plant=plant, record=str(tmp_path)))
    assert core.status().sensor_noise == pytest.approx(noise)  # (assets/plants/PLANT.toml)


def test_the_outer_integral_switch_reaches_the_core_through_the_config(tmp_path):
    args = build_parser().parse_args(["console", "--no-outer-integral", "--record", str(tmp_path)])
    config = CoreConfig.from_args(args)
    assert config.outer_integral is False
    core, _ = build_core(config)
    assert core.params.outer_integral.enabled is False
    assert "outer-loop integral off" in core.message
    on, _ = build_core(CoreConfig(record=str(tmp_path)))
    assert on.params.outer_integral.enabled is True
