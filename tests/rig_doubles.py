"""A rig made of the simulator behind the mock transports, and a clock that only moves when the
driver sleeps: the rig driver's whole chain (hold and homing, scaling, pair sources,
registration, pacing) runs in a test against a plant whose truth is known.

The simulated plant follows the fake clock: at each write and each read it is first integrated
up to now under the command in force (zero-order hold, whole cycles of its rate), so the
driver's hold at reset acts on it as on the real arm, and two writes in a row do not."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from drivers.rig import RigDriver, load_rig
from drivers.rig.soft_plc import ARM_DAMPING, drive_readings
from drivers.simulator import load_plant
from drivers.rig.mock import MockActuators, MockTracker
from drivers.rig.transports import ActuatorSample, ToolPose


def resting_plant(name: str = "ideal"):
    """The plant with the soft PLC's backbone damping: the simulated arm has almost none at the
    straight pose and would swing for minutes after a sag, which the homing rightly refuses; a
    real arm comes to rest (drivers/rig/soft_plc.py)."""
    plant = load_plant(name)
    return plant.with_effects(backbone_damping=plant.effects.backbone_damping + ARM_DAMPING)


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

    def __init__(self, simulator, rig, clock: FakeClock,
                 counts_offset=(1000, -2000, 3000, 500)) -> None:
        self.simulator, self.rig, self.clock = simulator, rig, clock
        self.counts_offset = np.array(counts_offset)
        self.frame = simulator.reset(0)
        self.tracker_frame = 0
        self.acting = np.zeros(4)  # what the amplifiers produce (nothing until enabled)
        self.synced = clock.now

    def _advance(self) -> None:
        period = 1.0 / self.simulator.rate
        cycles = int(round((self.clock.now - self.synced) / period))
        for _ in range(cycles):
            self.frame = self.simulator.step(self.acting)
        self.synced += cycles * period

    def actuators(self) -> MockActuators:
        transport = MockActuators(self._sample)
        write = transport.write

        def write_and_act(command):  # the command acts from now on
            self._advance()
            write(command)
            self.acting = command.setpoints.copy() if command.enable else np.zeros(4)

        transport.write = write_and_act
        return transport

    def tracker(self) -> MockTracker:
        return MockTracker(self._pose)

    def _sample(self, command) -> ActuatorSample:
        self._advance()
        counts, forces, velocities = drive_readings(self.frame, self.rig.scaling,
                                                    self.counts_offset)
        return ActuatorSample(counts=counts, forces=forces, status=0, velocities=velocities)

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

    def driver(self) -> RigDriver:
        return RigDriver(self.rig, self.simulator.robot, self.actuators, self.tracker,
                         clock=self.clock, sleep=self.clock.sleep)
