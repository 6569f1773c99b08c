"""The rig driver (drivers/rig): its file, its policy on mock transports, and a closed loop through
it on the simulator (tests/rig_doubles.py). The ADS transport itself: tests/test_rig_ads.py."""

from dataclasses import replace

import numpy as np
import pytest

from app.loop.headless import run_closed_loop
from control_core import (load_controller, load_robot, load_trajectory, make_controller,
                          model_terms)
from control_core.config import ConfigError
from control_core.metrics import rmse
from drivers.base import CommandError
from drivers.rig import (PlcFault, RigDriver, RigError, SensorError, TendonError, load_rig,
                         open_rig)
from drivers.rig.mock import MockActuators, MockTracker
from drivers.rig.transports import ActuatorSample, ToolPose
from drivers.simulator import Simulator

from rig_doubles import FakeClock, SimulatedRig, resting_plant, rig_spec

RIG_FILE = load_rig("paper-rig")


def _write_rig(tmp_path, replace_text=()):
    text = _bundled().read_text(encoding="utf-8")
    for old, new in replace_text:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "rig.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _bundled():
    from control_core.config import resolve
    return resolve("paper-rig", "rigs")


# -- the rig file ---------------------------------------------------------------------------

def test_bundled_rig_file_reads_in_si():
    rig = RIG_FILE
    assert rig.rate == 60.0
    assert rig.scaling.metres_per_count == pytest.approx((2e-3 / 4096,) * 4)
    assert rig.ads.timeout == pytest.approx(0.05)
    assert rig.ads.setpoints == "GVL_Tdcr.aSetpoint"
    np.testing.assert_array_equal(rig.tracker.registration, np.eye(4))
    assert rig.tracker.rom_file.endswith("rigs/tip-tool.rom")  # beside the rig file
    # the noise the model health's bands come from, in SI
    assert (rig.tracker.noise, rig.scaling.force_noise) == pytest.approx((0.25e-3, 0.05))


def test_a_rig_states_its_noise_only_where_its_file_does():
    def stated(rig):
        return RigDriver(rig, ROBOT, lambda: None, lambda: None).stated_noise()

    rig = rig_spec()
    assert stated(rig) == pytest.approx((0.25e-3, 0.05))  # the file's tracker and load cells
    unstated = replace(rig, tracker=replace(rig.tracker, noise=None))
    assert stated(unstated) is None  # a tracker whose noise is unstated: no band at all
    assert stated(replace(unstated, tracker=replace(unstated.tracker, kind="none"))) == (
        0.0, 0.05)  # no tracker: the load cells' alone
    assert stated(replace(rig, scaling=replace(rig.scaling, force_noise=None))) is None


@pytest.mark.parametrize("old, new, key", [
    ("rotation = [1.0, 0.0, 0.0,", "rotation = [2.0, 0.0, 0.0,", "tracker.registration.rotation"),
    ("rotation = [1.0, 0.0, 0.0,\n            0.0, 1.0, 0.0,",
     "rotation = [0.0, 1.0, 0.0,\n            1.0, 0.0, 0.0,", "tracker.registration.rotation"),
    ('metres_per_count = ["0.48828125 um"', 'metres_per_count = ["0 um"',
     "scaling.metres_per_count[0]"),
    ('hold_tension = "0.5 N"', 'hold_tension = "40 N"', "safety.hold_tension"),
    ('counts = "GVL_Tdcr.aEncoderCounts"', 'counts = " "', "ads.symbols.counts"),
    ('rate = "60 Hz"', 'rate = "60 mm"', "rig.rate"),
    ('kind = "polaris"', 'kind = "optotrak"', "tracker.kind"),
    ('ams_net_id = "5.80.201.232.1.1"', 'ams_net_id = "5.80.201.232"', "ads.ams_net_id"),
    ('ip_address = "192.168.0.10"', 'ip_address = "192.168.0.300"', "ads.ip_address"),
    ('settle_time = "3 s"', 'settle_time = "30 s"', "safety.settle_time"),
    ('2 = "amplifier fault"', 'x = "amplifier fault"', "ads.fault_codes.x"),
    ('follow_time = "0.25 s"', 'follow_time = "0.03 s"', "safety.follow_time"),  # < 2 cycles
    ('follow_tolerance = "1 N"', 'follow_tolerance = "30 N"', "safety.follow_tolerance"),
    ('noise = "0.25 mm"', 'noise = "25 mm"', "tracker.noise"),
    ('force_noise = "0.05 N"', 'force_noise = "-1 N"', "scaling.force_noise"),
    ('marker_error_max = "1 mm"', 'marker_error_max = "0 mm"', "tracker.marker_error_max"),
])
def test_a_malformed_rig_file_is_refused_naming_the_key(tmp_path, old, new, key):
    path = _write_rig(tmp_path, [(old, new)])
    with pytest.raises(ConfigError) as error:
        load_rig(path)
    assert error.value.key == key
    assert str(path) in str(error.value)


def test_a_polaris_needs_its_rom_file(tmp_path):
    path = _write_rig(tmp_path, [('rom_file = "tip-tool.rom"', 'rom_file = ""')])
    with pytest.raises(ConfigError, match="tracker.rom_file"):
        load_rig(path)
    rig = load_rig(_write_rig(tmp_path, []))  # names tip-tool.rom, beside it: not there yet
    with pytest.raises(ConfigError, match="tracker.rom_file.*tip-tool.rom: no such file"):
        open_rig(rig, ROBOT)  # before anything connects, not at the first reset
    (tmp_path / "tip-tool.rom").write_bytes(b"")
    assert open_rig(rig, ROBOT).actuators is None  # built; nothing connected


# -- the policy on mock transports -------------------------------------------------------------

class Plc:
    """A PLC image: what a read returns, editable by the test."""

    def __init__(self):
        self.counts = np.array([1000, 2000, 3000, 4000])
        self.forces = None  # None: the amplifiers produce the command (1 N per unit)
        self.status = 0
        self.velocities = np.zeros(4)

    def respond(self, command):
        if self.forces is not None:
            forces = self.forces.copy()
        elif command is not None and command.enable:
            forces = command.setpoints.copy()
        else:
            forces = np.zeros(4)
        return ActuatorSample(counts=self.counts.copy(), forces=forces,
                              status=self.status,
                              velocities=None if self.velocities is None
                              else self.velocities.copy())


STEP = 2e-3 / 4096  # m per count of the example rig
ROBOT = load_robot("experiment")


def on_axis(rig) -> np.ndarray:
    """A tool pose whose registered tip is the straight arm's, [0, 0]."""
    shift = np.eye(4)
    shift[:3, 3] = -rig.tracker.tool_tip
    return np.linalg.inv(rig.tracker.registration) @ shift


@pytest.fixture
def bench():
    """A driver on a PLC image and a tool pose (unseen until a test shows it), fake clock."""
    plc, clock = Plc(), FakeClock()
    rig = rig_spec(settle_time=0.1)
    pose = {"frame": 0, "pose": on_axis(rig)}  # the straight arm's tip, in view

    def tool():
        return ToolPose(frame=pose["frame"], pose=pose["pose"])

    transports = {}

    def actuators():
        transports["actuators"] = MockActuators(plc.respond)
        return transports["actuators"]

    def tracker():
        transports["tracker"] = MockTracker(tool)
        return transports["tracker"]

    driver = RigDriver(rig, ROBOT, actuators, tracker, clock=clock, sleep=clock.sleep)
    return driver, plc, clock, pose, transports


def test_reset_holds_the_straight_arm_against_gravity_with_a_live_heartbeat(bench):
    driver, plc, clock, _, transports = bench
    start = clock.now
    frame = driver.reset()
    disable, *writes = transports["actuators"].commands
    assert not disable.enable and not disable.setpoints.any()  # the edge that re-arms the PLC
    assert clock.now - start == pytest.approx(1 / 60 + 0.1)  # the disable's cycle, the hold
    assert len(writes) >= 0.1 * 60  # a write every cycle while holding: the watchdog is fed
    _, _, straight = model_terms(ROBOT, np.zeros(2), np.zeros(2))  # N(0): gravity, here
    for write in writes:
        assert write.enable and min(write.setpoints) == pytest.approx(0.5)
        assert write.setpoints[2:] - write.setpoints[:2] == pytest.approx(straight)  # Q = N(0)
    assert [w.heartbeat for w in writes] == list(range(2, len(writes) + 2))
    assert frame.t == 0.0
    np.testing.assert_array_equal(frame.q, [0.0, 0.0])


def test_the_zero_is_taken_once_and_checked_at_every_reset(bench):
    driver, plc, _, _, _ = bench
    driver.reset()
    plc.counts = plc.counts + [100, 100, 0, 0]  # 0.02 mm off: friction, within the tolerance
    assert driver.reset().q == pytest.approx([50 * STEP] * 2)  # all taut: each pair's mean
    plc.counts = plc.counts + [2000, 2000, -2000, -2000]  # 1 mm off: a drive that restarted
    with pytest.raises(SensorError, match="no longer holds"):
        driver.reset()
    assert not driver.actuators  # and the driver is closed


def test_an_arm_still_moving_after_the_hold_is_not_homed(bench):
    driver, plc, _, _, _ = bench
    plc.velocities = np.array([0.0, 4096.0, 0.0, 0.0])  # 2 mm/s on drive 2
    with pytest.raises(SensorError, match="drive 2 still moves at 2.00 mm/s"):
        driver.reset()
    assert driver.zero is None
    plc.velocities = None  # without the velocity symbol: the counts over the last hold cycle
    moving = iter(range(0, 10**6, 40))
    plc.respond = lambda command: replace(Plc.respond(plc, command),
                                          counts=plc.counts + next(moving))
    with pytest.raises(SensorError, match="still moves at"):
        driver.reset()


def test_a_stale_zero_cannot_make_the_held_arm_pull(bench):
    """A PLC restart resets its counts: the driver must fault, not report a bend."""
    driver, plc, _, _, transports = bench
    driver.reset()
    plc.counts = driver.zero + [40000, 0, -40000, 0]  # the counts jumped by 19.5 mm
    with pytest.raises(SensorError, match="q1 = 19.53 mm is beyond the stroke"):
        driver.step(np.ones(4))


def test_the_held_tip_must_be_on_the_axis(bench):
    driver, _, _, pose, _ = bench
    pose["frame"], pose["pose"] = 1, np.eye(4)  # registered: 0.22 m from the axis
    with pytest.raises(SensorError, match="tip is tracked at .* from the axis"):
        driver.reset()
    assert driver.zero is None  # a homing that failed its check keeps no zero


def test_a_plc_fault_during_the_hold_stops_it_at_once_and_disables(bench):
    driver, plc, _, _, transports = bench
    plc.status = 17
    with pytest.raises(PlcFault, match="fault code 17"):
        driver.reset()
    writes = transports["actuators"].commands
    assert [w.enable for w in writes] == [False, True, False]  # one hold cycle, then disabled
    assert not writes[-1].setpoints.any()


def test_a_stop_request_ends_the_hold_and_disables(bench):
    driver, plc, _, _, _ = bench
    reads = []
    actuators = MockActuators(lambda command: (reads.append(command), plc.respond(command))[1])
    driver._connect_actuators = lambda: actuators
    driver.interrupt_with(lambda: len(reads) >= 3)  # asked to stop after three hold cycles
    with pytest.raises(RigError, match="reset interrupted"):
        driver.reset()
    assert len(reads) == 3
    assert [c.enable for c in actuators.commands] == [False] + [True] * 3 + [False]
    assert actuators.closed


def test_a_step_writes_at_once_then_returns_the_next_cycles_frame(bench):
    driver, plc, clock, _, transports = bench
    driver.reset()
    t0 = clock.now
    frame = driver.step(np.array([3.0, 0.0, 0.0, 2.0]))
    written = transports["actuators"].commands[-1]
    np.testing.assert_array_equal(written.setpoints, [3.0, 0.0, 0.0, 2.0])
    assert written.enable
    assert clock.now - t0 == pytest.approx(1 / 60)
    assert frame.t == pytest.approx(1 / 60)
    frames = [driver.step(np.ones(4)) for _ in range(5)]
    assert [f.t for f in frames] == pytest.approx(np.arange(2, 7) / 60)  # absolute deadlines
    assert driver.late_cycles == 0


def test_a_late_cycle_is_counted_and_the_schedule_restarts(bench):
    driver, _, clock, _, _ = bench
    driver.reset()
    driver.step(np.ones(4))
    clock.now += 0.1  # the loop stalled for six periods
    before = clock.now
    driver.step(np.ones(4))
    assert driver.late_cycles == 1
    assert clock.now == before  # no sleep: it is already late
    driver.step(np.ones(4))
    assert clock.now == pytest.approx(before + 1 / 60)  # one period, not a catch-up burst


@pytest.mark.parametrize("tensions, match", [
    ([1.0, -0.1, 0.0, 0.0], "T2 = -0.1 N would push"),
    ([1.0, 0.0, np.nan, 0.0], "T3 is not finite"),
    ([1.0, 0.0, 0.0, 31.0], "T4 = 31 N exceeds the rig's limit of 30 N"),
])
def test_a_command_it_must_not_apply_is_refused_and_not_written(bench, tensions, match):
    driver, _, _, _, transports = bench
    driver.reset()
    written = len(transports["actuators"].commands)
    with pytest.raises(CommandError, match=match):
        driver.step(np.array(tensions))
    assert len(transports["actuators"].commands) == written


def test_q_comes_from_the_drives_whose_tendons_are_taut(bench):
    driver, plc, _, _, _ = bench
    driver.reset()
    plc.counts = np.array([1000 - 40, 2000 + 10, 3000 + 30, 4000 - 20])
    plc.forces = np.array([5.0, 5.0, 5.0, 5.0])  # all taut: each pair's mean
    assert driver.step(np.ones(4)).q == pytest.approx([-35 * STEP, 15 * STEP])
    plc.forces = np.array([5.0, 0.0, 0.0, 5.0])  # tendons 1 and 4 taut
    assert driver.step(np.ones(4)).q == pytest.approx([-40 * STEP, 20 * STEP])  # x1, -x4
    plc.forces = np.array([0.1, 0.15, 0.05, 0.0])  # none taut (switching): still x1, -x4,
    assert driver.step(np.ones(4)).q == pytest.approx([-40 * STEP, 20 * STEP])  # not noise
    plc.forces = np.array([0.0, 5.0, 5.0, 0.0])  # tendons 3 and 2 taut
    assert driver.step(np.ones(4)).q == pytest.approx([-30 * STEP, 10 * STEP])  # -x3, x2


def test_velocities_from_the_amplifiers_or_from_the_counts(bench):
    driver, plc, _, _, _ = bench
    plc.velocities = np.array([600.0, 0.0, 0.0, 0.0])
    driver.reset()
    plc.forces = np.array([5.0, 5.0, 0.0, 0.0])  # tendons 1 and 2 taut
    assert driver.step(np.ones(4)).dq == pytest.approx([600 * STEP, 0.0])
    plc.velocities = None  # a PLC without the velocity symbol
    plc.counts = plc.counts + np.array([6, 0, 0, 0])
    assert driver.step(np.ones(4)).dq == pytest.approx([6 * STEP * 60, 0.0])  # over the cycle


def test_load_cells_are_scaled_tared_and_checked(bench):
    driver, plc, _, _, _ = bench
    driver.rig = replace(driver.rig, scaling=replace(
        driver.rig.scaling, newtons_per_unit=(2.0,) * 4, force_offset=(0.1,) * 4))
    plc.forces = driver.hold / 2.0 + 0.1  # the held tensions, in the cells' raw unit
    assert driver.reset().tensions == pytest.approx(driver.hold)
    plc.forces = np.array([1.1, 0.1, 0.05, 2.6])
    frame = driver.step(np.array([2.0, 0.0, 0.0, 5.0]))
    assert frame.tensions == pytest.approx([2.0, 0.0, 0.0, 5.0])  # -0.1 N of noise reads 0
    for raw, match in (([1.1, np.nan, 0.1, 0.1], "load cell of tendon 2 reads nan"),
                       ([1.1, 0.1, -1.0, 0.1], "tendon 3 reads -2.2 N"),
                       ([1.1, 0.1, 0.1, 23.0],  # 45.8 N: above 1.5 x the 30 N limit
                        "tendon 4 reads 45.8 N, above 45 N: the tendon is overloaded")):
        plc.forces = np.array(raw)
        with pytest.raises(SensorError, match=match):
            driver.step(np.ones(4))


def test_a_plc_fault_or_a_lost_link_is_an_error_naming_it(bench):
    driver, plc, _, _, transports = bench
    driver.reset()
    plc.status = 17
    with pytest.raises(PlcFault, match="fault code 17 \\(not in ads.fault_codes\\)"):
        driver.step(np.ones(4))
    plc.status = 3  # the rig file says what its codes mean
    with pytest.raises(PlcFault, match="fault code 3: hardware emergency stop pressed"):
        driver.step(np.ones(4))
    plc.status = 0

    def unplugged(command):
        raise ConnectionError("ADS timeout")

    transports["actuators"].respond = unplugged
    with pytest.raises(RigError, match="actuators: read failed: ADS timeout"):
        driver.step(np.ones(4))


def test_the_tip_is_the_registered_tool_tip_and_a_repeat_is_no_sample(bench):
    driver, _, _, pose, _ = bench
    rig = driver.rig
    driver.reset()
    tool = np.eye(4)
    tool[:3, 3] = [0.01, 0.02, 0.2]
    pose["pose"], pose["frame"] = tool, 1
    frame = driver.step(np.ones(4))
    expected = rig.tracker.registration @ tool @ np.append(rig.tracker.tool_tip, 1.0)
    assert frame.tip == pytest.approx(expected[:2])
    # registration: 90 deg about z, then (0.1, -0.2, 0.3): x = 0.1 - 0.02, y = -0.2 + 0.01
    assert frame.tip == pytest.approx([0.08, -0.19])
    assert driver.step(np.ones(4)).tip is None  # the same tracker frame again
    pose["frame"] = 2
    assert driver.step(np.ones(4)).tip is not None
    pose["frame"], pose["pose"] = 3, None  # the tool is out of view
    assert driver.step(np.ones(4)).tip is None


def test_a_tool_out_of_view_too_long_is_a_sensor_error(bench):
    driver, _, _, pose, _ = bench
    driver.reset()
    for _ in range(30):  # 0.5 s at 60 Hz
        assert driver.step(np.ones(4)).tip is None
    with pytest.raises(SensorError, match="no sample of the tool for 0.5"):
        driver.step(np.ones(4))


def test_a_pose_whose_markers_fit_badly_is_no_sample(bench):
    driver, _, _, pose, transports = bench
    driver.reset()
    tracker = transports["tracker"]  # connected at the reset
    respond = tracker.respond
    fits = iter([0.2e-3, 1.5e-3, 0.9e-3])  # m; the rig file allows 1 mm
    tracker.respond = lambda: replace(respond(), error=next(fits))
    seen = []
    for _ in range(3):
        pose["frame"] += 1
        seen.append(driver.step(np.ones(4)).tip is not None)
    assert seen == [True, False, True]
    tracker.respond = lambda: replace(respond(), outside_volume=True)
    pose["frame"] += 1
    assert driver.step(np.ones(4)).tip is None  # outside the tracker's volume: no sample
    tracker.respond = respond
    pose["frame"] += 1
    assert driver.step(np.ones(4)).tip is not None
    tracker.respond = lambda: replace(respond(), error=1.5e-3)
    for _ in range(30):  # a tool that always fits badly is a lost tool
        pose["frame"] += 1
        driver.step(np.ones(4))
    with pytest.raises(SensorError, match="no sample of the tool"):
        pose["frame"] += 1
        driver.step(np.ones(4))


class Amplifiers:
    """Force loops that move each tendon's tension towards its setpoint at ``slew`` N/s (read
    once a cycle); a detached tendon reads nothing."""

    def __init__(self, plc: Plc, slew: float) -> None:
        self.plc, self.step = plc, slew / 60.0
        self.tension = np.zeros(4)
        self.detached: list[int] = []

    def respond(self, command):
        target = command.setpoints if command is not None and command.enable else np.zeros(4)
        self.tension += np.clip(target - self.tension, -self.step, self.step)
        forces = self.tension.copy()
        forces[self.detached] = 0.0
        return replace(Plc.respond(self.plc, command), forces=forces)


def amplified(bench, slew: float) -> tuple[RigDriver, Amplifiers]:
    driver, plc, _, _, _ = bench
    amplifiers = Amplifiers(plc, slew)
    driver._connect_actuators = lambda: MockActuators(amplifiers.respond)
    driver._connect_tracker = lambda: None  # no tracker: these tests are about the load cells
    driver.reset()
    return driver, amplifiers


def test_a_lagging_or_slewing_force_loop_follows(bench):
    driver, amplifiers = amplified(bench, slew=30.0)  # 0.5 N a cycle
    pull, release = np.array([12.0, 0.0, 0.0, 2.0]), np.array([0.5, 0.5, 0.5, 0.5])
    for _ in range(40):  # up to 12 N in 0.4 s: off the command for longer than follow_time
        driver.step(pull)
    for _ in range(40):  # then the pretension, as an emergency stop commands it
        driver.step(release)
    assert amplifiers.tension == pytest.approx(release)
    for k in range(60):  # a command that swings by 10 N every cycle, followed a cycle late
        driver.step(np.array([10.0, 0.0, 0.0, 2.0]) if k % 2 else np.array([0.0, 0.0, 10.0, 2.0]))


def test_a_tendon_that_does_not_follow_its_command_is_a_tendon_error(bench):
    driver, amplifiers = amplified(bench, slew=300.0)
    command = np.array([5.0, 0.0, 0.0, 2.0])
    for _ in range(20):  # longer than follow_time: the hold's 0.5 N is out of the band
        driver.step(command)
    amplifiers.detached = [3]  # tendon 4 comes off: it reads nothing under its 2 N pull
    for _ in range(15):  # outside its band for 14 cycles: 0.23 s, less than follow_time
        driver.step(command)
    with pytest.raises(TendonError, match="tendon 4 does not follow its command: 0.00 N "
                                          "measured for 0.2[57] s, 2.00 N commanded"):
        for _ in range(2):  # 0.25 s is reached at the next read or the one after (rounding)
            driver.step(command)


def test_an_amplifier_much_slower_than_follow_time_is_a_tendon_error(bench):
    driver, amplifiers = amplified(bench, slew=300.0)
    amplifiers.step = 3.0 / 60.0  # 3 N/s: 12 N takes 4 s
    with pytest.raises(TendonError, match="tendon 1 does not follow.*PLC's slew limit"):
        for _ in range(60):
            driver.step(np.array([12.0, 0.0, 0.0, 2.0]))


@pytest.mark.parametrize("tendon", [0, 1, 2, 3])
def test_a_tendon_that_does_not_hold_at_reset_is_a_tendon_error(bench, tendon):
    """Each tendon: also those whose hold (0.5 N) is within the follow tolerance of nothing."""
    driver, plc, _, _, _ = bench
    amplifiers = Amplifiers(plc, slew=300.0)
    amplifiers.detached = [tendon]
    actuators = MockActuators(amplifiers.respond)
    driver._connect_actuators = lambda: actuators
    hold = driver.hold[tendon]
    with pytest.raises(TendonError, match=f"held straight, tendon {tendon + 1} reads 0.00 N for "
                                          f"a hold of {hold:.2f} N"):
        driver.reset()
    assert driver.zero is None  # not homed
    assert not actuators.commands[-1].enable and actuators.closed


def test_close_commands_no_force_disables_and_releases_both(bench):
    driver, _, _, _, transports = bench
    driver.reset()
    driver.step(np.ones(4))
    driver.close()
    last = transports["actuators"].commands[-1]
    np.testing.assert_array_equal(last.setpoints, np.zeros(4))
    assert not last.enable
    assert transports["actuators"].closed and transports["tracker"].closed
    with pytest.raises(RigError, match="reset\\(\\) first"):
        driver.step(np.ones(4))
    driver.reset()  # connects again
    assert not transports["actuators"].closed


def test_close_releases_the_tracker_even_when_the_link_is_down(bench):
    driver, _, _, _, transports = bench
    driver.reset()

    def down(command):
        raise ConnectionError("link down")

    transports["actuators"].write = down
    with pytest.raises(RigError, match="link down"):
        driver.close()
    assert transports["actuators"].closed and transports["tracker"].closed


def test_a_tracker_that_cannot_connect_leaves_the_actuators_released():
    clock, plc = FakeClock(), Plc()
    actuators = MockActuators(plc.respond)

    def no_tracker():
        raise OSError("could not connect to an NDI device")

    driver = RigDriver(rig_spec(), ROBOT, lambda: actuators, no_tracker, clock=clock,
                       sleep=clock.sleep)
    with pytest.raises(OSError, match="NDI"):
        driver.reset()
    assert actuators.closed
    assert [c.enable for c in actuators.commands] == [False]  # never enabled, told so anyway


# -- a closed loop through the driver --------------------------------------------------------

def test_afsmc_tracks_through_the_rig_driver_as_on_the_simulator():
    """The whole chain (counts, pair sources, load cells, registration, pacing) on the simulated
    plant: the run through the driver tracks as the run on the simulator directly."""
    robot, params = load_robot("experiment"), load_controller("experiment")
    trajectory = load_trajectory("circle", robot)
    plant = resting_plant()

    def run(driver):
        controller = make_controller("AFSMC", robot, params)
        return run_closed_loop(robot, controller, trajectory, driver, duration=20.0,
                               compiled=False)

    direct = run(Simulator(robot, plant, rate=60.0))
    clock = FakeClock()
    simulated = SimulatedRig(Simulator(robot, plant, rate=60.0), rig_spec(), clock)
    through = run(simulated.driver())
    assert np.diff(through.t) == pytest.approx(1 / 60)  # paced at 60 Hz, on the rig's clock
    held = simulated.rig.safety.settle_time  # the reset's hold of the straight arm, first
    assert held + 20.0 < clock.now - 100.0 < held + 20.0 + 0.1
    for i in range(2):  # both tendons of each pair pulled, so both drives gave q
        assert np.any(through.command[:, i] > through.command[:, i + 2])
        assert np.any(through.command[:, i + 2] > through.command[:, i])
    direct_error = rmse(direct.tip, direct.tip_desired)
    through_error = rmse(through.tip, through.tip_desired)
    assert through_error == pytest.approx(direct_error, rel=0.1)  # encoder counts: 0.5 um
    assert np.nanmax(np.abs(through.tip - direct.tip)) < 0.5e-3
    assert np.all(through.command >= 0.0)


def test_polaris_transport_on_the_librarys_dummy_tracker_reads_an_unseen_tool(tmp_path):
    """scikit-surgerynditracker's device-free mode reports the tool as NaN: no sample, not a
    crash and not a zero."""
    pytest.importorskip("sksurgerynditracker")
    from drivers.rig.polaris import PolarisTracker

    rom = tmp_path / "tool.rom"
    rom.write_bytes(b"")  # the dummy only checks that the file exists
    settings = replace(RIG_FILE.tracker, rom_file=str(rom))
    tracker = PolarisTracker(settings, tracker_type="dummy")
    try:
        reading = tracker.read()
        assert reading.pose is None and not reading.outside_volume
        # what the volume check reads of the library, which does not pass the port status on
        assert tracker.device._capture_string[:2] in ("BX", "TX")
        assert isinstance(tracker.device._tool_descriptors, list)  # (the dummy's has no port)
        assert hasattr(tracker.device, "_device")
    finally:
        tracker.close()
    with pytest.raises(FileNotFoundError, match="missing.rom"):
        PolarisTracker(replace(settings, rom_file=str(tmp_path / "missing.rom")),
                       tracker_type="dummy")


# -- registration ------------------------------------------------------------------------------

def _known_transform():
    from scipy.spatial.transform import Rotation

    transform = np.eye(4)
    transform[:3, :3] = Rotation.from_euler("xyz", [20, -35, 110], degrees=True).as_matrix()
    transform[:3, 3] = [0.4, -1.2, 0.9]
    return transform


def test_registration_recovers_a_rigid_transform_and_reports_its_fre():
    from drivers.rig.registration import register

    rng = np.random.default_rng(5)
    truth = _known_transform()
    base = rng.uniform(-0.1, 0.1, size=(12, 3))
    tracker = (np.linalg.inv(truth) @ np.c_[base, np.ones(12)].T).T[:, :3]
    noise = 0.25e-3 / np.sqrt(3)  # a Polaris' ~0.25 mm RMS
    result = register(tracker + rng.normal(0.0, noise, tracker.shape), base)
    assert result.transform[:3, :3] == pytest.approx(truth[:3, :3], abs=5e-3)
    # the translation alone is off by the rotation error times the tracker's distance (~1.5 m);
    # what matters is where the registered points land: the target registration error
    landed = (result.transform @ np.c_[tracker, np.ones(12)].T).T[:, :3]
    assert np.linalg.norm(landed - base, axis=1).max() < 0.3e-3
    assert 0.1e-3 < result.fre < 0.4e-3
    exact = register(tracker, base)
    assert exact.fre < 1e-12


def test_the_registration_table_reads_back_into_the_rig_file(tmp_path):
    from drivers.rig.registration import register

    truth = _known_transform()
    base = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]])
    tracker = (np.linalg.inv(truth) @ np.c_[base, np.ones(4)].T).T[:, :3]
    table = register(tracker, base).toml()
    text = _bundled().read_text(encoding="utf-8")
    start = text.index("[tracker.registration]")
    end = text.index("[safety]")
    path = tmp_path / "rig.toml"
    path.write_text(text[:start] + table + "\n" + text[end:], encoding="utf-8")
    assert load_rig(path).tracker.registration == pytest.approx(truth, abs=1e-8)


@pytest.mark.parametrize("rows, match", [
    ("0,0,0,0,0,0\n1,0,0,1,0,0\n", "at least 3 points"),
    ("0,0,0,0,0,0\n0.1,0,0,0.1,0,0\n0.2,0,0,0.2,0,0\n", "on one line"),
    ("0,0,0,0,0,0\n1,0,0,1,0\n", "row 3: 5 values"),
    ("0,0,0,0,0,0\n1,0,x,1,0,0\n", "row 3: not numbers"),
    ("0,0,0,0,0,0\n5,0,0,0.005,0,0\n0,5,0,0,0.005,0\n",  # tracker in mm, base in m
     "1000 times as far apart"),
    ("-20,-40,-1500,0,0,0\n80,-40,-1500,100,0,0\n-20,60,-1500,0,100,0\n",  # both in mm
     "tracker coordinate is 1500 m"),
])
def test_bad_registration_points_are_refused_naming_why(tmp_path, rows, match):
    from drivers.rig.registration import COLUMNS, read_points, register

    path = tmp_path / "points.csv"
    path.write_text(",".join(COLUMNS) + "\n" + rows, encoding="utf-8")
    with pytest.raises(ValueError, match=match):
        register(*read_points(path))


def test_tdcr_register_prints_the_table(tmp_path, capsys):
    from app.cli import main
    from drivers.rig.registration import COLUMNS

    base = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]])
    path = tmp_path / "points.csv"
    path.write_text(",".join(COLUMNS) + "\n" + "\n".join(
        ",".join(f"{v}" for v in (*(p + 0.5), *p)) for p in base) + "\n", encoding="utf-8")
    assert main(["register", str(path)]) == 0
    out = capsys.readouterr().out
    assert "[tracker.registration]" in out and "FRE 0.000 mm over 4 points" in out
    assert '"-500.0000 mm", "-500.0000 mm", "-500.0000 mm"' in out  # base = tracker - 0.5 m
    (tmp_path / "bad.csv").write_text("x,y\n", encoding="utf-8")
    assert main(["register", str(tmp_path / "bad.csv")]) == 2
    assert "the header must be" in capsys.readouterr().err


def test_polaris_transport_gives_the_pose_in_metres_and_an_unseen_tool_as_none(monkeypatch):
    ndicapy = pytest.importorskip("ndicapy")
    from drivers.rig.polaris import PolarisTracker

    class Device:  # what NDITracker.get_frame returns: handles, times, frames, poses, quality
        pose = np.eye(4)
        _device, _capture_string = object(), "BX:0801"  # the library's own, for the status
        _tool_descriptors = [{"port handle": 1, "c_str port handle": b"\x01"}]

        def get_frame(self):
            return [1], [0.0], [42], [self.pose], [0.1 if np.isfinite(self.pose).all()
                                                   else np.nan]

    port_status = {"bits": 0x01}  # NDI: 0x01 occupied; 0x40 out of volume; 0x80 partly in
    monkeypatch.setattr(ndicapy, "ndiGetBXPortStatus",
                        lambda device, port: port_status["bits"]
                        if (device, port) == (Device._device, b"\x01") else None)
    tracker = PolarisTracker.__new__(PolarisTracker)  # no serial port here
    tracker.device, tracker.tracker_type = Device(), "polaris"
    Device.pose = np.eye(4)
    Device.pose[:3, 3] = [12.0, -3.5, 250.0]  # mm
    reading = tracker.read()
    assert reading.frame == 42
    assert reading.pose[:3, 3] == pytest.approx([0.012, -0.0035, 0.25])
    assert reading.error == pytest.approx(0.1e-3)  # NDI's RMS fit error, mm -> m
    assert not reading.outside_volume
    for bits in (0x41, 0x81):
        port_status["bits"] = bits
        assert tracker.read().outside_volume
    Device.pose = np.full((4, 4), np.nan)
    assert tracker.read().pose is None and tracker.read().error is None


def test_a_registration_printed_to_four_decimals_reads_as_the_nearest_rotation(tmp_path):
    from scipy.spatial.transform import Rotation

    rotation = Rotation.from_euler("xyz", [20, -35, 110], degrees=True).as_matrix()
    rounded = ", ".join(f"{v:.4f}" for v in rotation.ravel())
    text = _bundled().read_text(encoding="utf-8")
    start, end = text.index("rotation = ["), text.index("translation = [")
    path = tmp_path / "rig.toml"
    path.write_text(text[:start] + f"rotation = [{rounded}]\n" + text[end:], encoding="utf-8")
    read = load_rig(path).tracker.registration[:3, :3]
    assert read @ read.T == pytest.approx(np.eye(3), abs=1e-12)  # a rotation exactly
    assert read == pytest.approx(rotation, abs=1e-4)
    off = rotation.ravel().copy()
    off[4] += 1e-3  # a mistyped entry
    path.write_text(text[:start] + "rotation = [" + ", ".join(f"{v:.6f}" for v in off)
                    + "]\n" + text[end:], encoding="utf-8")
    with pytest.raises(ConfigError, match="not a rotation"):
        load_rig(path)
