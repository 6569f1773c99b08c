"""The bus on Zenoh (loopback, no scouting) and the control-core process behind it.

Every process a test starts is stopped by its PID; nothing here leaves the loopback.
"""

import signal
import subprocess
import sys
import threading
import time

import pytest

from app.wire.bus import MemoryBus, ZenohBus, _matches
from app.wire.messages import Mode, Start, Status, Stop, decode
from app.records.runlog import read_run
from processes import free_endpoint, operator, start_core, stop, wait_for


@pytest.mark.parametrize("pattern, key, match", [
    ("a/b", "a/b", True), ("a/*", "a/b", True), ("a/*", "a/b/c", False),
    ("a/**", "a/b/c", True), ("a/**", "a", True), ("a/*/c", "a/x/c", True), ("b/*", "a/b", False)])
def test_memory_bus_matches_keys_as_zenoh_does(pattern, key, match):
    assert _matches(pattern, key) is match


def test_memory_bus_liveliness_includes_existing_tokens():
    hub = MemoryBus.Hub()
    first, second = MemoryBus(hub), MemoryBus(hub)
    first.declare_alive("arm/alive/console/a")
    seen = []
    second.watch_alive("arm/alive/console/*", lambda key, alive: seen.append((key, alive)))
    first.close()
    assert seen == [("arm/alive/console/a", True), ("arm/alive/console/a", False)]


def test_zenoh_payloads_and_liveliness_on_loopback():
    endpoint = free_endpoint()
    server, client = ZenohBus(listen=endpoint), ZenohBus(connect=endpoint)
    try:
        received, alive = [], {}
        server.subscribe("arm/command", lambda key, payload: received.append((key, payload)))
        server.watch_alive("arm/alive/console/*", lambda key, up: alive.__setitem__(key, up))
        client.declare_alive("arm/alive/console/c1")
        wait_for(lambda: alive.get("arm/alive/console/c1") is True, what="the token")
        wait_for(lambda: (client.publish("arm/command", b"ping"), received)[1],
                 what="a payload")  # resent until the route is up
        assert received[0] == ("arm/command", b"ping")
    finally:
        client.close()
    wait_for(lambda: alive.get("arm/alive/console/c1") is False, what="the token to go")
    server.close()


def test_zenoh_bus_refuses_no_endpoint():
    with pytest.raises(ValueError, match="needs an endpoint"):
        ZenohBus()


@pytest.fixture
def core_process(tmp_path):
    """``tdcr core`` on the ideal plant, on a free loopback port; stopped by PID afterwards."""
    process, endpoint = start_core(tmp_path)
    try:
        yield process, endpoint, tmp_path / "runs"
    finally:
        stop(process)


def test_core_process_runs_a_trajectory_for_a_console_and_stops_cleanly(core_process):
    process, endpoint, runs = core_process
    console = ZenohBus(connect=endpoint)
    states, statuses, core_alive = [], [], threading.Event()
    console.subscribe("tdcr/state", lambda key, payload: states.append(decode(payload)))
    console.subscribe("tdcr/status", lambda key, payload: statuses.append(decode(payload)))
    console.watch_alive("tdcr/alive/core/*", lambda key, up: core_alive.set() if up else None)
    console.declare_alive("tdcr/alive/console/test")
    try:
        # events, not budgets: the timeouts are safety nets for a busy 2-core machine, and a
        # core that dies fails the wait at once
        for condition, what in (
                (core_alive.is_set, "the core's liveliness token"), (lambda: states, "states")):
            wait_for(condition, timeout=300.0, what=what, process=process)
        send = operator(console)
        send(Start(trajectory="circle", period=6.0, cycles=1))
        wait_for(lambda: states[-1].mode == Mode.RUNNING, timeout=300.0, what="the run",
                 process=process)
        wait_for(lambda: (states[-1].run_time or 0.0) > 1.0, timeout=300.0,
                 what="a second of the run", process=process)
        send(Stop())
        wait_for(lambda: states[-1].mode == Mode.HOLD, timeout=300.0, what="the hold",
                 process=process)
        assert all(min(s.command) >= 0.0 for s in states)
        assert any(isinstance(s, Status) and s.rate_hz == 60.0 for s in statuses)
        # the loop is paced to its rate (not a benchmark: unpaced it would run at kHz; a busy
        # machine may only slow it, so only the upper side is asserted)
        count, start = len(states), time.monotonic()
        wait_for(lambda: len(states) > count + 30, timeout=300.0, what="30 more states",
                 process=process)
        rate = (len(states) - count) / (time.monotonic() - start)
        assert rate < 90.0, rate
    finally:
        console.close()
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=10) == 0
    (log,) = runs.glob("*.csv")
    assert len(read_run(log)) > 60  # what was recorded is there, the file closed cleanly


def test_a_core_whose_parent_has_gone_stops_by_itself(tmp_path):
    parent = subprocess.Popen([sys.executable, "-c", "pass"])
    parent.wait()  # gone before the core even looks
    core = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "core", "--listen", free_endpoint(), "--plant", "ideal",
         "--record", str(tmp_path / "runs"), "--parent-pid", str(parent.pid)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert core.wait(timeout=60) == 0
    finally:
        stop(core)


def listening(endpoint: str) -> bool:
    import socket

    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    with socket.socket() as probe:
        return probe.connect_ex((host, int(port))) == 0


def test_a_console_whose_core_cannot_listen_says_so_and_exits(core_process, tmp_path):
    process, endpoint, _ = core_process  # a core already holds the endpoint
    wait_for(lambda: listening(endpoint), timeout=300.0, what="the core", process=process)
    console = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "console", "--bus", endpoint, "--port",
         str(free_endpoint().rsplit(":", 1)[1]), "--record", str(tmp_path / "other")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert console.wait(timeout=120) == 2
        output = console.stdout.read()
        # said before the page is served, with what to do instead
        assert f"the bus endpoint {endpoint} is taken" in output
        assert f"tdcr console --no-core --bus {endpoint}" in output and "--bus tcp/" in output
        assert "viser" not in output and "http://" not in output
        assert process.poll() is None  # the first core was not disturbed
    finally:
        stop(console)


def test_a_core_whose_endpoint_is_taken_says_so_without_rust_paths(core_process):
    process, endpoint, _ = core_process
    wait_for(lambda: listening(endpoint), timeout=300.0, what="the core", process=process)
    with pytest.raises(OSError) as raised:
        ZenohBus(listen=endpoint)
    message = str(raised.value)
    assert f"Zenoh could not open a session on {endpoint}" in message
    assert "Address already in use" in message and ".rs:" not in message
    assert f"tdcr console --no-core --bus {endpoint}" in message and len(message) < 600
