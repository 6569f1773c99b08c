"""The bus protocol (app.wire.messages): one definition, versioned, refusing what it cannot read."""

import math

import msgspec
import pytest

from app.wire.messages import (VERSION, EmergencyStop, Jog, Mode, ProtocolError, Reset, Start, State,
                          Status, Stop, decode, encode, keys)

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
