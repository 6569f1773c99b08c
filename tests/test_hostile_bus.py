"""The control-core process under a hostile bus peer (over real Zenoh, on loopback): 10 000
messages of every class a review threw at it - bytes that are not msgpack, msgpack that is not
a message, deep nesting, another protocol version, non-finite and out-of-range fields,
path-like and huge names, and floods of well-formed Starts, Stops and Jogs from the console in
control and from one that is not. The core stays alive and in control of its loop (its cycle
counter keeps the rate within a stated bound), every refusal it says is size-bounded, no
traceback is logged, and no tension is ever negative or non-finite.
"""

import math
import time

import msgspec
import pytest

from app.wire.bus import ZenohBus
from app.wire.messages import (VERSION, EmergencyStop, Jog, Mode, Start, State, Status, Stop,
                               TakeControl, decode, encode)
from processes import start_core, stop, wait_for

RATE = 60.0


def hostile_payloads(count: int, console: str) -> list[bytes]:
    """``count`` payloads, the classes in turn."""
    def mine(command):
        return encode(msgspec.structs.replace(command, console=console))
    classes = [
        b"\x00\xffnot msgpack",
        b"\x91" * 3000 + b"\xc0",  # nested 3000 deep
        msgspec.msgpack.encode({"type": "start", "version": 99}),
        msgspec.msgpack.encode([1, 2, {"a": None}]),
        msgspec.msgpack.encode({"type": "jog", "version": VERSION, "dx": math.nan, "dy": 0.0}),
        msgspec.msgpack.encode({"type": "start", "version": VERSION, "trajectory": "x" * 200_000}),
        mine(Start(trajectory="../../etc/passwd")),
        mine(Start(controller="y" * 60_000)),
        mine(Start(trajectory="circle", period=1e300, cycles=10**9)),
        mine(Jog(dx=1e308, dy=-1e308)),
        mine(Start(trajectory="circle", period=20.0, cycles=1)),
        mine(Stop()),
        mine(Jog(dx=1e-3, dy=0.0)),
        encode(msgspec.structs.replace(Start(trajectory="circle"), console="stray")),
    ]
    return [classes[k % len(classes)] for k in range(count)]


@pytest.fixture
def core(tmp_path):
    process, endpoint = start_core(tmp_path)
    try:
        yield process, endpoint
    finally:
        stop(process)


def test_a_10k_hostile_flood_leaves_the_core_alive_on_rate_and_bounded(core):
    process, endpoint = core
    peer = ZenohBus(connect=endpoint)
    states, statuses = [], []
    try:
        peer.subscribe("tdcr/state", lambda key, payload: states.append(
            decode(payload, expect=State)))
        peer.subscribe("tdcr/status", lambda key, payload: statuses.append(
            decode(payload, expect=Status)))
        peer.declare_alive("tdcr/alive/console/flooder")
        wait_for(lambda: states and statuses, timeout=300.0, what="the core's states",
                 process=process)
        peer.publish("tdcr/command", encode(msgspec.structs.replace(TakeControl(),
                                                                    console="flooder")))
        wait_for(lambda: statuses[-1].operator == "flooder", timeout=300.0,
                 what="control", process=process)
        first_seq, started = states[-1].seq, time.monotonic()
        for payload in hostile_payloads(10_000, "flooder"):
            peer.publish("tdcr/command", payload)  # (BLOCK: every one reaches the core)
        flooded = time.monotonic() - started
        # after the flood the core still obeys: an emergency stop, then it is RELAXED
        peer.publish("tdcr/estop", encode(msgspec.structs.replace(EmergencyStop(),
                                                                  console="flooder")))
        wait_for(lambda: states[-1].mode == Mode.RELAXED, timeout=300.0,
                 what="the emergency stop after the flood", process=process)
        span_seq, span = states[-1].seq - first_seq, time.monotonic() - started
    finally:
        peer.close()
    assert process.poll() is None  # alive
    # the core's own cycle count over the flood and after: at least half its rate (a bound
    # for a busy machine; a loop held up by the flood would fall far below it)
    assert span_seq >= 0.5 * RATE * span, (span_seq, span, flooded)
    for state in states:
        assert all(math.isfinite(t) and t >= 0.0 for t in state.command), state.command
    messages = {s.message for s in statuses}
    assert all(len(m) < 400 for m in messages), max(messages, key=len)[:200]
    # (a cycle's status says its last refusal: which one that is depends on the arrival order)
    assert any("refused" in m or "dropped" in m for m in messages), messages
    process.terminate()
    output = process.communicate(timeout=60)[0]
    assert "Traceback" not in output, output[-2000:]
    assert max(len(line) for line in output.splitlines()) < 1000
