"""A rig made of the simulator behind the mock transports, and a clock that only moves when the
driver sleeps: the rig driver's whole chain (hold and homing, scaling, pair sources,
registration, pacing) runs in a test against a plant whose truth is known.

The simulated plant advances one control cycle under each command written (a zero-order hold
from the write on), and a read returns its latest frame: the driver's hold at reset acts on it
as on the real arm."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from drivers.rig import RigDriver, load_rig
from drivers.rig.mock import MockActuators, MockTracker
from drivers.rig.transports import ActuatorSample, ToolPose


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        assert seconds >= 0.0
        self.now += seconds


def rig_spec(**safety):
    """The bundled example rig, with a registration that is not the identity (a rotation of
    90 deg about z and an offset) and a tool tip offset."""
    rig = load_rig("paper-rig")
    registration = np.eye(4)
    registration[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    registration[:3, 3] = [0.1, -0.2, 0.3]
    tracker = replace(rig.tracker, registration=registration,
                      tool_tip=np.array([0.0, 0.0, 0.012]))
    return replace(rig, tracker=tracker, safety=replace(rig.safety, **safety))


class SimulatedRig:
    """The simulator seen through raw counts, load-cell units and a tracked tool's pose."""

    def __init__(self, simulator, rig, counts_offset=(1000, -2000, 3000, 500)) -> None:
        self.simulator, self.rig = simulator, rig
        self.counts_offset = np.array(counts_offset)
        self.frame = simulator.reset(0)
        self.tracker_frame = 0

    def actuators(self) -> MockActuators:
        transport = MockActuators(self._sample)
        write = transport.write

        def write_and_run(command):  # the command acts for one cycle from now
            write(command)
            setpoints = command.setpoints if command.enable else np.zeros(4)
            self.frame = self.simulator.step(setpoints)

        transport.write = write_and_run
        return transport

    def tracker(self) -> MockTracker:
        return MockTracker(self._pose)

    def _sample(self, command) -> ActuatorSample:
        q, dq = self.frame.q, self.frame.dq
        lengths = np.array([q[0], q[1], -q[0], -q[1]])  # CONVENTIONS: tendon i+2 changes by -q_i
        rates = np.array([dq[0], dq[1], -dq[0], -dq[1]])
        scale = np.array(self.rig.scaling.metres_per_count)
        newtons = np.array(self.rig.scaling.newtons_per_unit)
        return ActuatorSample(
            counts=np.round(lengths / scale).astype(np.int64) + self.counts_offset,
            forces=self.frame.tensions / newtons + np.array(self.rig.scaling.force_offset),
            status=0, velocities=rates / scale)

    def _pose(self) -> ToolPose:
        if self.frame is None or self.frame.tip is None:
            return ToolPose(frame=self.tracker_frame, pose=None)
        self.tracker_frame += 1
        x, y = self.frame.tip
        tip_base = np.array([x, y, 0.1, 1.0])  # any z: the driver keeps [x, y]
        tip_tracker = np.linalg.inv(self.rig.tracker.registration) @ tip_base
        pose = np.eye(4)  # a tool whose frame is the tracker's, shifted so its tip is there
        pose[:3, 3] = tip_tracker[:3] - self.rig.tracker.tool_tip
        return ToolPose(frame=self.tracker_frame, pose=pose)

    def driver(self, clock: FakeClock) -> RigDriver:
        return RigDriver(self.rig, self.simulator.robot, self.actuators, self.tracker,
                         clock=clock, sleep=clock.sleep)
