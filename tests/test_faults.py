"""Faults around a running ``tdcr core`` (a real process, over Zenoh on loopback), each followed
by what an operator needs then: its terminal paused (Ctrl-S on a pty) or a pipe nobody reads,
with and without a flood of commands, then an emergency stop; the reader of its output gone
(EPIPE); the whole process stopped for 3 s (SIGSTOP); a file-size limit that fills the run log's
"disk" mid-run. Each asserts the arm's safe state and what the operator is told; none waits on
a time budget (the E-stop's latency is measured by ``bench/estop_latency.py``, not here).
"""

import math
import os
import pty
import resource
import signal
import subprocess
import time

import msgspec
import pytest

from app.live.core import RELINK
from app.records.runlog import read_run
from app.studies.residual import MIN_ROWS
from app.wire.bus import ZenohBus
from app.wire.messages import EmergencyStop, Mode, Start, State, Status, TakeControl, decode, encode
from processes import start_core, stop, wait_for
from test_hostile_bus import hostile_payloads

SAFETY_NET = 300.0  # s: a failing wait's limit on a busy machine, not a budget


class Operator:
    """A console on the bus: its token, control, and everything the core publishes."""

    def __init__(self, endpoint: str, process: subprocess.Popen, name: str = "op") -> None:
        self.name, self.process = name, process
        self.bus = ZenohBus(connect=endpoint)
        self.states: list[State] = []
        self.statuses: list[Status] = []
        self.bus.subscribe("tdcr/state", lambda key, payload: self.states.append(
            decode(payload, expect=State)))
        self.bus.subscribe("tdcr/status", lambda key, payload: self.statuses.append(
            decode(payload, expect=Status)))
        self.bus.declare_alive(f"tdcr/alive/console/{name}")
        self.wait(lambda: self.states and self.statuses, "the core's states")
        self.send(TakeControl())
        self.wait(lambda: self.statuses[-1].operator == name, "control")

    def send(self, command) -> None:
        key = "tdcr/estop" if isinstance(command, EmergencyStop) else "tdcr/command"
        self.bus.publish(key, encode(msgspec.structs.replace(command, console=self.name)))

    def wait(self, condition, what: str) -> None:
        wait_for(condition, timeout=SAFETY_NET, what=what, process=self.process)

    def messages(self) -> list[str]:
        return [s.message for s in self.statuses]

    def emergency_stop(self) -> float:
        """Publish an E-stop, wait for the first RELAXED state: the seconds between."""
        sent = time.monotonic()
        self.send(EmergencyStop())
        self.wait(lambda: self.states[-1].mode == Mode.RELAXED, "the emergency stop")
        return time.monotonic() - sent

    def flood(self, count: int = 10_000) -> None:
        for payload in hostile_payloads(count, self.name):
            self.bus.publish("tdcr/command", payload)

    def assert_safe(self) -> None:
        for state in self.states:
            assert all(math.isfinite(t) and t >= 0.0 for t in state.command), state.command

    def close(self) -> None:
        self.bus.close()


def read_all(fd: int) -> str:
    """What a pty's master has to read now (non-blocking)."""
    os.set_blocking(fd, False)
    chunks = []
    while True:
        try:
            chunk = os.read(fd, 65536)
        except (BlockingIOError, OSError):  # (EIO: the slave side is closed)
            break
        if not chunk:
            break
        chunks.append(chunk)
    return b"".join(chunks).decode("utf-8", "replace")


@pytest.mark.parametrize("flood", [False, True], ids=["quiet", "after-a-flood"])
def test_an_emergency_stop_gets_through_a_terminal_paused_with_ctrl_s(tmp_path, flood):
    master, slave = pty.openpty()
    os.write(master, b"\x13")  # Ctrl-S: the terminal stops taking the core's output (XOFF)
    process, endpoint = start_core(tmp_path, stdout=slave)
    os.close(slave)
    operator = None
    try:
        operator = Operator(endpoint, process)  # (its statuses: the loop runs while paused)
        if flood:
            operator.flood()
        seq = operator.states[-1].seq
        operator.emergency_stop()  # obeyed while the terminal is still paused
        operator.wait(lambda: operator.states[-1].seq > seq + 60, "cycles after the stop")
        operator.assert_safe()
        os.write(master, b"\x11")  # Ctrl-Q: the terminal takes output again
        seen = []
        operator.wait(lambda: seen.append(read_all(master)) or "relaxed:" in "".join(seen),
                      "the terminal's lines after Ctrl-Q")
        output = "".join(seen)
        assert "Traceback" not in output, output[-2000:]
        if flood:  # more lines than the terminal's queue holds: said, with their count
            assert "terminal lines dropped: the terminal did not take them" in output
        assert process.poll() is None
    finally:
        if operator is not None:
            operator.close()
        stop(process)
        os.close(master)


def test_an_emergency_stop_gets_through_a_flood_whose_output_nobody_reads(tmp_path):
    process, endpoint = start_core(tmp_path)  # a 64 KiB pipe, read only at the end
    operator = Operator(endpoint, process)
    try:
        operator.flood()
        operator.emergency_stop()
        operator.assert_safe()
    finally:
        operator.close()
        stop(process)


def test_a_reader_that_went_away_ends_the_terminal_output_not_the_core(tmp_path):
    read_end, write_end = os.pipe()
    os.close(read_end)  # `tdcr core | head`, once head has exited: EPIPE on the first line
    process, endpoint = start_core(tmp_path, stdout=write_end)
    os.close(write_end)
    operator = Operator(endpoint, process)
    try:
        operator.wait(lambda: any(m.startswith("terminal output stopped (BrokenPipeError")
                                  for m in operator.messages()), "the core saying so on the bus")
        operator.emergency_stop()
        operator.assert_safe()
        assert process.poll() is None
    finally:
        operator.close()
        stop(process)


def test_a_stall_of_the_core_is_its_own_and_keeps_the_operator_in_control(tmp_path):
    with open(tmp_path / "core.out", "w") as out:
        process, endpoint = start_core(tmp_path, stdout=out)
    operator = Operator(endpoint, process)
    try:
        operator.send(Start(trajectory="circle", period=6.0, cycles=5))
        operator.wait(lambda: operator.statuses[-1].mode == Mode.RUNNING, "the run")
        os.kill(process.pid, signal.SIGSTOP)  # the whole process stands still, its links too
        time.sleep(3.0)  # (the fault itself: longer than the bus's 3 s lease)
        os.kill(process.pid, signal.SIGCONT)
        operator.wait(lambda: operator.statuses[-1].stall is not None, "the stall said")
        stalled, at = operator.statuses[-1].stall
        assert stalled >= 2.5
        # past the time the core gives its links to come back, the operator still holds a HOLD
        operator.wait(lambda: operator.states[-1].t > at + RELINK + 1.0, "the links' grace")
        status = operator.statuses[-1]
        assert status.mode == Mode.HOLD and status.operator == "op", status
        said = operator.messages()
        assert any(m.startswith("the control core stalled for ") and "run stopped, holding" in m
                   for m in said), said
        assert not any("lost" in m for m in said), said
        operator.assert_safe()
        operator.emergency_stop()  # and it is obeyed
    finally:
        operator.close()
        stop(process)


# bytes: above the compiled kernels' cache files (which the core may write), a run log at
# 250 Hz reaches it within seconds
FILE_LIMIT = 1_000_000


def limit_file_size() -> None:  # in the core's process, before it runs
    resource.setrlimit(resource.RLIMIT_FSIZE, (FILE_LIMIT, FILE_LIMIT))


def test_a_full_disk_cuts_the_run_short_at_a_row_and_says_why(tmp_path):
    process, endpoint = start_core(tmp_path, "--rate", "250", preexec_fn=limit_file_size)
    operator = Operator(endpoint, process)
    try:
        operator.send(Start(trajectory="circle", period=6.0, cycles=10))
        operator.wait(lambda: operator.statuses[-1].mode == Mode.RUNNING, "the run")
        operator.wait(lambda: any("recording failed, run stopped" in m
                                  for m in operator.messages()), "the disk's refusal")
        operator.wait(lambda: any(m.startswith("the run log ") and "is cut short" in m
                                  for m in operator.messages()), "the log's closing")
        seq = operator.states[-1].seq
        operator.wait(lambda: operator.states[-1].seq > seq + 60, "cycles after the refusal")
        assert operator.statuses[-1].mode == Mode.HOLD
        operator.assert_safe()
        operator.emergency_stop()
    finally:
        operator.close()
        stop(process)
    (path,) = (tmp_path / "runs").glob("*.csv")
    assert 0 < path.stat().st_size <= FILE_LIMIT
    run = read_run(path, min_rows=MIN_ROWS)  # every row up to the limit, as `tdcr residual` reads
    assert run.cut_short and "the disk refused a write" in run.cut_short, run.cut_short
    assert run.sidecar["rows"] == len(run)
    assert not list((tmp_path / "runs").glob(".*"))  # no temporary left
