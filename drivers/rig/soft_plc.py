"""A soft PLC: the rig's ADS contract (docs/hardware.md) served on loopback by pyads' ADS test
server, with the simulator as the arm behind it. It is the PLC side written out: the setpoints
clamped to [0, setpoint_max], a latching heartbeat watchdog, and the counts and load cells of the
four drives. With it, a rig file, the real ADS transport and the console can be tried without
hardware (`tdcr soft-plc`, then `tdcr console --rig soft-plc`).

Its own cycle (``cycle``, 5 ms) runs in a thread:

1. read ``enable``, ``heartbeat`` and ``setpoints`` as the client last wrote them;
2. the watchdog: a heartbeat that has not changed for ``ads.timeout`` plus two of the loop's
   cycles while enabled trips it; the trip latches (``status`` = ``WATCHDOG_TRIPPED``) until ``enable`` goes FALSE and then
   TRUE again;
3. the plant integrates one cycle under the setpoints (no force if disabled or tripped);
4. the drives' counts (drive j follows tendon j: [q1, q2, -q1, -q2], CONVENTIONS.md), the load
   cells in the rig file's raw units and the status are published for the next read.

No tracker: the Polaris talks over a serial port, which this does not serve.

The simulated arm has almost no damping at the straight pose, where the capstan friction
vanishes (theta = 0), so after sagging it would swing for minutes and the driver's homing would
refuse it (rightly: the zero of a moving arm is wrong). A real arm comes to rest; the soft PLC
adds a backbone damping (``damping``, 10 N s/m: the arm then settles within the 3 s hold) to the
plant, an effect the model does not declare.
"""

from __future__ import annotations

import struct
import threading
import time

import numpy as np

from control_core import Robot

from ..simulator import PlantSpec, Simulator
from .config import RigSpec, Scaling

ADS_TCP_PORT = 48898  # fixed by ADS
ARM_DAMPING = 10.0  # N s/m added to the plant, so the arm comes to rest (the docstring)
WATCHDOG_TRIPPED = 1  # status: the heartbeat stalled; cleared by an enable edge


class SoftPlc:
    def __init__(self, rig: RigSpec, robot: Robot, plant: PlantSpec, *, cycle: float = 0.005,
                 damping: float = ARM_DAMPING, setpoint_max: float | None = None,
                 counts_offset: tuple[int, int, int, int] = (100_000,) * 4) -> None:
        from pyads import constants
        from pyads.testserver import AdsTestServer, AdvancedHandler, PLCVariable

        if rig.ads.ip_address != "127.0.0.1":
            raise ValueError(f"the soft PLC serves 127.0.0.1 only; the rig file {rig.path} "
                             f"names {rig.ads.ip_address}")
        # docs/hardware.md: longer than an ADS call may take, plus two of the loop's cycles
        self.rig, self.cycle, self.watchdog = rig, cycle, rig.ads.timeout + 2.0 / rig.rate
        self.setpoint_max = rig.safety.tension_max if setpoint_max is None else setpoint_max
        plant = plant.with_effects(backbone_damping=plant.effects.backbone_damping + damping)
        self.simulator = Simulator(robot, plant, rate=1.0 / cycle)
        self.counts_offset = np.array(counts_offset)
        s = rig.ads
        self.handler = AdvancedHandler()
        lreal4, dint4 = ("<4d", constants.ADST_REAL64, "ARRAY [1..4] OF LREAL"), \
            ("<4i", constants.ADST_INT32, "ARRAY [1..4] OF DINT")
        self._symbols = {s.setpoints: lreal4, s.forces: lreal4, s.counts: dint4,
                         s.enable: ("<?", constants.ADST_BIT, "BOOL"),
                         s.heartbeat: ("<I", constants.ADST_UINT32, "UDINT"),
                         s.status: ("<I", constants.ADST_UINT32, "UDINT")}
        if s.velocities:
            self._symbols[s.velocities] = lreal4
        for name, (fmt, ads_type, plc_type) in self._symbols.items():
            zeros = bytes(struct.calcsize(fmt))
            self.handler.add_variable(PLCVariable(name, zeros, ads_type, plc_type))
        try:
            self.server = AdsTestServer(handler=self.handler, ip_address="127.0.0.1",
                                        port=ADS_TCP_PORT, logging=False)
        except OSError as error:
            raise OSError(f"127.0.0.1:{ADS_TCP_PORT} (ADS) is taken ({error.strerror}): is a "
                          "soft PLC or an ADS router already running?") from None
        self.tripped = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="soft-plc", daemon=True)
        self._publish(self.simulator.reset(plant.seed), status=0)

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> "SoftPlc":
        self.server.start()
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.server.stop()
        self.server.join(timeout=5.0)

    # -- the PLC cycle -----------------------------------------------------------------------

    def _run(self) -> None:
        s = self.rig.ads
        last_beat, beat_changed_at, was_enabled = None, time.monotonic(), False
        deadline = last_cycle = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            enabled = self._get(s.enable)[0]
            beat = self._get(s.heartbeat)[0]
            # a real PLC runs on time; this thread may not (a loaded host): a gap in its own
            # cycles is not the client's, so the watchdog only counts time it was running
            if beat != last_beat or now - last_cycle > self.watchdog / 2:
                last_beat, beat_changed_at = beat, now
            last_cycle = now
            if enabled and not was_enabled:  # the rising edge re-arms a tripped watchdog
                self.tripped = False
            was_enabled = enabled
            if enabled and now - beat_changed_at > self.watchdog:
                self.tripped = True
            acting = enabled and not self.tripped
            setpoints = np.clip(self._get(s.setpoints), 0.0, self.setpoint_max) if acting \
                else np.zeros(4)
            frame = self.simulator.step(setpoints)
            self._publish(frame, status=WATCHDOG_TRIPPED if self.tripped else 0)
            deadline += self.cycle
            self._stop.wait(max(deadline - time.monotonic(), 0.0))

    def _publish(self, frame, *, status: int) -> None:
        s = self.rig.ads
        counts, forces, velocities = drive_readings(frame, self.rig.scaling, self.counts_offset)
        self._set(s.counts, counts.tolist())
        self._set(s.forces, forces.tolist())
        if s.velocities:
            self._set(s.velocities, velocities.tolist())
        self._set(s.status, [status])

    def _get(self, name: str) -> np.ndarray:
        fmt = self._symbols[name][0]
        return np.array(struct.unpack(fmt, self.handler.get_variable_by_name(name).value))

    def _set(self, name: str, values: list) -> None:
        fmt = self._symbols[name][0]
        self.handler.get_variable_by_name(name).value = struct.pack(fmt, *values)


def drive_readings(frame, scaling: Scaling, counts_offset: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the four drives of a rig read for a plant's frame, in the rig file's raw units: the
    inverse of ``RigDriver``'s conversions. Drive j follows tendon j, whose length changes by
    [q1, q2, -q1, -q2] (CONVENTIONS.md): counts, load-cell values, velocities in counts/s."""
    q, dq = frame.q, frame.dq
    scale = np.asarray(scaling.metres_per_count)
    lengths = np.array([q[0], q[1], -q[0], -q[1]])
    rates = np.array([dq[0], dq[1], -dq[0], -dq[1]])
    counts = np.round(lengths / scale).astype(np.int64) + counts_offset
    forces = frame.tensions / np.asarray(scaling.newtons_per_unit) + np.asarray(
        scaling.force_offset)
    return counts, forces, rates / scale
