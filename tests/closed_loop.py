"""Closed-loop runs of the control core on the nominal plant, for the tests."""

from app.headless import run_closed_loop as _run
from drivers.nominal import NominalPlant


def run_closed_loop(robot, controller, trajectory, *, friction=None, rate=60.0, duration=None):
    plant = NominalPlant(robot, friction=friction)
    return _run(robot, controller, trajectory, plant, rate=rate, duration=duration)
