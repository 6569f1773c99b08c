"""Closed-loop runs of the control core on the simulator, for the tests."""

from app.loop.headless import run_closed_loop as _run
from drivers.simulator import Simulator, load_plant


def run_closed_loop(robot, controller, trajectory, *, plant="ideal", rate=60.0, duration=None,
                    allocator=None):
    spec = load_plant(plant) if isinstance(plant, str) else plant
    driver = Simulator(robot, spec, rate=rate)
    return _run(robot, controller, trajectory, driver, duration=duration, allocator=allocator)
