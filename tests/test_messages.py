"""The bus protocol (app.wire.messages): one definition, versioned, refusing what it cannot read."""

import math

import msgspec
import pytest

from app.wire import messages
from app.wire.messages import (CONTROLLERS, LOAD_MODES, MAX_NAME, VERSION, EmergencyStop, Jog,
                               Load, Mode, ProtocolError, Reset, SetLoad, Start, State, Status,
                               Stop, decode, encode, keys)
from control_core import CONTROLLER_KINDS

MESSAGES = [
    State(seq=7, t=1.5, mode=Mode.RUNNING, q=(-1e-3, 2e-3), dq=(0.0, 1e-3),
          tensions=(1.0, 0.0, 0.5, 2.0), command=(1.0, 0.0, 0.5, 2.0), tip=(0.01, -0.02),
          tip_desired=(0.011, -0.019), f_hat=(0.1, -0.2), switching=(0.3, 0.4), s=(1e-3, 0.0),
          run_time=0.5),
    State(),  # no tracker sample, no reference
    Status(mode=Mode.FAULT, robot="experiment", driver="simulator", controller="SMC",
           trajectory="circle", rate_hz=60.0, late_cycles=3, recording="runs/a.csv",
           message="fault: driver: lost"),
    Start(controller="SMC+Fuzzy_f", trajectory="compound", period=10.0, cycles=3),
    Stop(), Jog(dx=1e-3, dy=-2e-3), EmergencyStop(), Reset(),
]


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: type(m).__name__)
def test_every_message_round_trips(message):
    decoded = decode(encode(message), key="tdcr/x")
    assert decoded == message and type(decoded) is type(message)
    assert decoded.version == VERSION


def test_another_version_is_refused_by_name():
    raw = msgspec.msgpack.encode({"type": "start", "version": VERSION + 1})
    with pytest.raises(ProtocolError, match=rf"tdcr/command: protocol version {VERSION + 1}"):
        decode(raw, key="tdcr/command")


@pytest.mark.parametrize("payload, reason", [
    (b"\x93\x01\x02", f"not a tdcr-bus/{VERSION} message"),
    (msgspec.msgpack.encode({"type": "fly", "version": VERSION}),
     f"not a tdcr-bus/{VERSION} message"),
    (msgspec.msgpack.encode({"type": "jog", "version": VERSION, "dx": "far"}),
     f"not a tdcr-bus/{VERSION} message"),
    (msgspec.msgpack.encode({"type": "jog", "version": VERSION, "speed": 1.0}),
     f"not a tdcr-bus/{VERSION} message"),
    (encode(Jog(dx=math.nan)), r"Jog.dx is not finite"),
    (encode(Start(period=math.inf)), r"Start.period is not finite"),
])
def test_malformed_payloads_are_refused_with_the_reason(payload, reason):
    with pytest.raises(ProtocolError, match=reason):
        decode(payload, key="tdcr/command")


def test_a_message_of_the_wrong_kind_for_the_key_is_refused():
    with pytest.raises(ProtocolError, match="a State message is not expected here"):
        decode(encode(State()), key="tdcr/command", expect=(Start, Stop))


def test_keys_are_under_the_arm():
    assert set(keys("left").values()) == {"left/state", "left/status", "left/command",
                                          "left/estop", "left/alive/core",
                                          "left/alive/console"}


def test_a_state_may_report_a_sensor_nan_but_a_command_may_not():
    state = decode(encode(State(q=(math.nan, 0.0))), key="tdcr/state")
    assert math.isnan(state.q[0])
    with pytest.raises(ProtocolError, match="Jog.dy is not finite"):
        decode(encode(Jog(dy=-math.inf)), key="tdcr/command")


def test_the_protocols_controllers_are_those_the_core_makes():
    assert CONTROLLERS == CONTROLLER_KINDS and LOAD_MODES == ("constant", "pulley")
    assert Start().controller in CONTROLLERS and SetLoad().mode in LOAD_MODES


@pytest.mark.parametrize("message", [Start(controller=c) for c in CONTROLLERS]
                         + [SetLoad(grams=5.0, mode=m) for m in LOAD_MODES]
                         + [Status(load=Load(grams=5.0, mode=m)) for m in LOAD_MODES],
                         ids=repr)
def test_every_name_of_a_closed_set_round_trips(message):
    assert decode(encode(message), key="tdcr/x") == message


@pytest.mark.parametrize("tag, field, what, known", [
    ("start", "controller", "Start.controller: unknown controller", CONTROLLERS),
    ("load", "mode", "SetLoad.mode: unknown load mode", LOAD_MODES),
])
@pytest.mark.parametrize("name", ["PID", "afsmc", "", "z" * 60_000])
def test_a_name_outside_its_closed_set_is_refused_naming_the_field_bounded(tag, field, what,
                                                                          known, name):
    payload = msgspec.msgpack.encode({"type": tag, "version": VERSION, field: name})
    with pytest.raises(ProtocolError) as refused:
        decode(payload, key="tdcr/command")
    said = str(refused.value)
    shown = repr(name) if len(name) <= MAX_NAME else repr(name[:MAX_NAME]) + "..."
    assert said == f"tdcr/command: {what} {shown} (known: {', '.join(known)})"
    assert len(said) < 200


def test_a_name_that_is_not_a_string_is_refused_by_its_type():
    payload = msgspec.msgpack.encode({"type": "start", "version": VERSION,
                                      "controller": ["SMC"] * 10_000})
    with pytest.raises(ProtocolError, match=r"^tdcr/command: Start.controller: a list, not a "
                                            r"name$"):
        decode(payload, key="tdcr/command")


def test_the_key_table_names_every_key():
    # the module's table of keys (its docstring) lists each key that ``keys`` gives
    for key in keys("ARM").values():
        assert f"``{key}" in messages.__doc__, key
