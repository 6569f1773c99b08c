"""The console's plots from the states on the bus (no browser: the viser handles' data)."""

import time

import numpy as np
import pytest

from app.bus import MemoryBus
from app.console import Console
from app.messages import State, Status, encode, keys
from control_core import load_robot
from control_core.kinematics import tip_position
from processes import free_port

ROBOT = load_robot("experiment")


def pair(values) -> tuple[float, float]:
    """The protocol takes Python floats."""
    return tuple(float(v) for v in values)


def plotted(console: Console, rows: int, timeout: float = 5.0):
    """The error plot's data once the redraw loop has drawn ``rows`` states."""
    deadline = time.monotonic() + timeout
    while len(console.error_plot.data[0]) < rows:
        assert time.monotonic() < deadline, "the console did not redraw"
        time.sleep(0.02)
    return console.error_plot.data


def test_the_error_plot_shows_the_model_tip_without_a_tracker_and_both_with_one():
    bus = MemoryBus()
    console = Console(ROBOT, bus, port=free_port())
    try:
        q = np.array([-2e-3, 1e-3])
        model = tip_position(ROBOT, q)
        desired = model + [3e-3, -4e-3]  # 5 mm from the model's tip
        states = [
            State(seq=0, t=0.0, q=pair(q), tip=None, tip_desired=pair(desired)),  # no tracker
            State(seq=1, t=1 / 60, q=pair(q), tip=pair(desired + [1e-3, 0.0]),
                  tip_desired=pair(desired)),  # tracked 1 mm off the reference
            State(seq=2, t=2 / 60, q=pair(q), tip=None, tip_desired=None),  # no reference
        ]
        for state in states:
            bus.publish(keys()["state"], encode(state))
        t, tracked, from_model = plotted(console, 3)
        assert t == pytest.approx([0.0, 1 / 60, 2 / 60])
        assert np.isnan(tracked[0]) and tracked[1] == pytest.approx(1.0)
        assert from_model[:2] == pytest.approx([5.0, 5.0])
        assert np.isnan(tracked[2]) and np.isnan(from_model[2])
    finally:
        console.close()


def test_the_status_says_when_no_state_has_come_for_a_while():
    bus = MemoryBus()
    console = Console(ROBOT, bus, port=free_port())
    try:
        bus.declare_alive(keys()["alive_core"] + "/1")
        bus.publish(keys()["status"], encode(Status(message="resetting rig: held straight")))
        bus.publish(keys()["state"], encode(State()))
        deadline = time.monotonic() + 5.0
        while "resetting rig" not in console.status_text.content:
            assert time.monotonic() < deadline
            time.sleep(0.02)
        assert "no state" not in console.status_text.content  # fresh
        while "no state for" not in console.status_text.content:  # the core publishes nothing (a rig's hold)
            assert time.monotonic() < deadline, console.status_text.content
            time.sleep(0.02)
        assert "the arm shown is the last one seen" in console.status_text.content
        bus.publish(keys()["state"], encode(State(seq=1, t=1 / 60)))
        while "no state for" in console.status_text.content:
            assert time.monotonic() < deadline, console.status_text.content
            time.sleep(0.02)
    finally:
        console.close()


def test_the_status_shows_the_run_time_of_a_running_state():
    bus = MemoryBus()
    console = Console(ROBOT, bus, port=free_port())
    try:
        bus.declare_alive(keys()["alive_core"] + "/1")
        bus.publish(keys()["status"], encode(Status(message="running circle with AFSMC for "
                                                            "43.0 s")))
        bus.publish(keys()["state"], encode(State(t=130.0, run_time=12.34)))
        deadline = time.monotonic() + 5.0
        while "run time 12.3 s" not in console.status_text.content:
            assert time.monotonic() < deadline, console.status_text.content
            time.sleep(0.02)
    finally:
        console.close()
