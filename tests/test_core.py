"""The control core's policy (app.live.core) in its process loop (app.live.core_process), on a MemoryBus.

The loop runs unpaced (cycles back to back) against the simulator; a script sends commands
when given cycles are published, as a console would.
"""

import math
import shutil
import threading
import time
from dataclasses import replace
from pathlib import Path

import msgspec
import numpy as np
import pytest

from app.wire.bus import MemoryBus
from app.live.core import ControlCore, CoreSettings, RunFolder, recorder_in
from app.live.core_process import serve
from app.wire.messages import (PROTOCOL, VERSION, EmergencyStop, Jog, Mode, ReleaseControl, Reset,
                          SetLoad, Start, State, Status, Stop, TakeControl, UseModel, decode,
                          encode)
from app.records.runlog import INTERNAL_COLUMNS, read_run
from control_core import load_controller, load_robot
from control_core.trajectory_files import load_trajectory
from drivers.simulator import Simulator, load_plant

START = Start(controller="AFSMC", trajectory="circle", period=6.0, cycles=1)


CONSOLE = "test"  # the Harness's console: its liveliness name


def mine(command):
    """``command`` as the Harness's console sends it."""
    return msgspec.structs.replace(command, console=CONSOLE)


class Harness:
    """A console on the bus: records what the core publishes, sends what the script says."""

    def __init__(self, tmp_path, *, plant="ideal", driver=None, compiled=True):
        self.robot, self.params = load_robot("experiment"), load_controller("experiment")
        self.hub = MemoryBus.Hub()
        self.console = MemoryBus(self.hub)
        self.states: list[State] = []
        self.statuses: list[Status] = []
        # the test's console takes control at the first state; its commands carry its name
        self.script: dict[int, list] = {1: [TakeControl()]}
        self.console.subscribe("tdcr/state", self._on_state)
        self.console.subscribe("tdcr/status",
                               lambda key, payload: self.statuses.append(decode(payload)))
        self.console.declare_alive(f"tdcr/alive/console/{CONSOLE}")
        self.folder = tmp_path / "runs"
        self.core = ControlCore(self.robot, self.params, driver_name="simulator",
                                recorder=recorder_in(self.folder), settings=CoreSettings(),
                                compiled=compiled)
        plant = load_plant(plant) if isinstance(plant, str) else plant
        self.driver = driver or Simulator(self.robot, plant, rate=self.params.rate)

    def at(self, seq, *actions):
        self.script.setdefault(seq, []).extend(actions)
        return self

    def _on_state(self, key, payload):
        state = decode(payload)
        self.states.append(state)
        for action in self.script.pop(state.seq, []):
            action() if callable(action) else self.console.publish(
                "tdcr/command", encode(action if action.console else mine(action)))

    def run(self, cycles, **kw):
        serve(self.core, self.driver, MemoryBus(self.hub), max_cycles=cycles, pace=False, **kw)
        return self

    def modes(self):
        """The modes in the order they occurred."""
        order = []
        for state in self.states:
            if not order or order[-1] != state.mode:
                order.append(state.mode)
        return order

    def messages(self):
        return [s.message for s in self.statuses]

    def first(self, mode):
        return next(k for k, s in enumerate(self.states) if s.mode == mode)


def max_step(h):
    """The largest reference step of one cycle on START's path (its top speed)."""
    path = load_trajectory(START.trajectory, h.robot, period=START.period, cycles=START.cycles)
    return path.max_speed / h.params.rate * (1 + 1e-9)


def commands(states):
    return np.array([s.command for s in states])


def test_start_approaches_runs_records_and_holds_the_end(tmp_path):
    h = Harness(tmp_path).at(5, START).run(700)
    assert h.modes() == [Mode.IDLE, Mode.APPROACH, Mode.RUNNING, Mode.HOLD]
    assert np.all(commands(h.states) >= 0.0)  # no tendon ever pushes
    running = [s for s in h.states if s.mode == Mode.RUNNING]
    assert len(running) == pytest.approx(9.0 * 60, abs=2)  # 3 s lead-in + one 6 s cycle
    # the reference never jumps: from the hold point to the run and to its end point
    desired = np.array([s.tip_desired for s in h.states[4:]])
    assert np.linalg.norm(np.diff(desired, axis=0), axis=1).max() <= max_step(h)
    # the run log: every running cycle, readable, with the declared model
    (log,) = sorted(h.folder.glob("*.csv"))
    run = read_run(log)
    assert len(run) == len(running)
    np.testing.assert_allclose(run.command, [s.command for s in running])
    request, config = run.header.request, run.header.config
    assert request.controller == "AFSMC" and run.robot.name == "experiment"
    # what it takes to rerun it, and how it ended (written when the run log closed)
    assert (request.trajectory, request.period_s, request.cycles) == ("circle", 6.0, 1)
    assert request.seed == 0 and config.leakage == 0.0 and config.rate_hz == 60.0
    assert run.sidecar["software"].startswith("tdcr-console") and run.sidecar["started"]
    assert run.sidecar["ended"] == "run complete: holding its end point"
    assert run.sidecar["rows"] == len(running) and run.sidecar["late_cycles"] == 0
    # the controller's insides, in the columns an experiment's logs have, equal to the states
    assert tuple(run.extras) == INTERNAL_COLUMNS + ("t_wall",)
    for names, field in ((("f_hat1", "f_hat2"), "f_hat"), (("W_hat1", "W_hat2"), "switching"),
                         (("s1", "s2"), "s"), (("F_d1", "F_d2"), "force"),
                         (("true_friction1", "true_friction2"), "true_friction")):
        np.testing.assert_allclose(np.column_stack([run.extras[n] for n in names]),
                                   [getattr(s, field) for s in running])
    assert np.abs(run.extras["W_hat1"]).max() > 0.0 and np.abs(run.extras["f_hat2"]).max() > 0.0
    # F_d is what Eq. (12) allocated: Q_i = T_i+2 - T_i (no tension at its cap here)
    np.testing.assert_allclose(run.command[:, 2:] - run.command[:, :2],
                               np.column_stack([run.extras["F_d1"], run.extras["F_d2"]]),
                               atol=1e-9)
    hold = h.states[-1]
    assert hold.mode == Mode.HOLD
    assert np.linalg.norm(np.subtract(hold.tip_desired, running[-1].tip_desired)) <= max_step(h)


STATE_FIELDS = ("q", "dq", "tensions", "command", "tip", "tip_desired", "f_hat", "switching",
                "s", "force", "true_friction")


@pytest.mark.parametrize("controller", ["AFSMC", "SMC", "AFSMC-RA", "RMRC"])
def test_the_compiled_cycle_gives_the_objects_states(tmp_path, controller):
    """The live core's compiled cycle (app.live.live_cycle) against the objects' cycle, on the
    rig's noise and 20 Hz tracker: an approach, a run with a jog and a stop into a hold."""
    rig = load_plant("rig")
    plant = replace(rig, sensors=replace(rig.sensors, encoder_resolution=0.0,
                                         tracker_rate=20.0))
    runs = {}
    for compiled in (False, True):
        h = Harness(tmp_path / str(compiled), plant=plant, compiled=compiled)
        h.at(5, msgspec.structs.replace(START, controller=controller))
        h.at(300, Jog(dx=3e-3, dy=-2e-3))
        runs[compiled] = h.at(650, Stop()).run(720)
    objects, kernel = runs[False], runs[True]
    assert kernel.modes() == objects.modes() == [Mode.IDLE, Mode.APPROACH, Mode.RUNNING,
                                                 Mode.HOLD]
    assert objects.core.live is None and kernel.core.live.trajectory is not None
    assert len(kernel.states) == len(objects.states) == 720
    for a, b in zip(objects.states, kernel.states):
        assert (a.seq, a.mode, a.t) == (b.seq, b.mode, b.t)
        for name in STATE_FIELDS:
            expected, actual = getattr(a, name), getattr(b, name)
            assert (expected is None) == (actual is None), name
            if expected is not None:
                np.testing.assert_allclose(actual, expected, rtol=0.0, atol=1e-9,
                                           err_msg=f"{name} at cycle {a.seq}")
    assert np.abs([s.force for s in kernel.states]).max() > 0.1
    # and both leave the controller's and the jog's state alike
    np.testing.assert_allclose(kernel.core.jog.offset, objects.core.jog.offset, atol=1e-15)
    if controller != "RMRC":
        np.testing.assert_allclose(kernel.core.controller.outer_loop.state,
                                   objects.core.controller.outer_loop.state, atol=1e-12)
        np.testing.assert_allclose(kernel.core.controller.law_arguments[3][1],
                                   objects.core.controller.law_arguments[3][1], atol=1e-9)


def test_a_controller_the_compiled_cycle_does_not_model_runs_the_objects(tmp_path):
    h = Harness(tmp_path)
    step = h.core.controller.step
    calls = []
    h.core.controller.step = lambda *args: calls.append(1) or step(*args)  # patched: objects
    h.run(30)
    assert len(calls) == 30 and h.core.live.trajectory is None


def test_emergency_stop_ramps_down_and_keeps_what_was_recorded(tmp_path):
    h = Harness(tmp_path).at(5, START)
    h.at(200, EmergencyStop()).at(260, START).at(270, EmergencyStop()).run(320)
    assert Mode.RELAXED in h.modes()
    before = h.states[h.states.index(next(s for s in h.states if s.mode == Mode.RELAXED)) - 1]
    relaxed = np.array(commands([s for s in h.states if s.mode == Mode.RELAXED]))
    pretension, ramp = h.robot.limits.pretension, h.core.settings.estop_ramp
    cycles = int(round(ramp * 60))
    # category 1: from the last command, each tension straight down to the pretension over
    # the ramp (never below it, never up), then held there; a second E-stop does not restart it
    expected = pretension + np.outer(
        np.clip(1.0 - np.arange(1, len(relaxed) + 1) / cycles, 0, 1),
        np.subtract(before.command, pretension))
    np.testing.assert_allclose(relaxed, expected, atol=1e-12)
    assert np.all(np.diff(relaxed, axis=0) <= 1e-12) and relaxed.min() >= pretension >= 0.0
    assert max(before.command) > pretension + 1.0  # (a run's command: a real ramp to test)
    np.testing.assert_array_equal(relaxed[cycles - 1:], pretension)
    assert any(f"pretension, {pretension:g} N, over {ramp:g} s" in m for m in h.messages())
    assert any("start refused in relaxed: reset first" in m for m in h.messages())
    assert any("start refused in relaxed: reset first" in m for m in h.messages())
    (log,) = sorted(h.folder.glob("*.csv"))
    run = read_run(log)
    assert len(run) == sum(s.mode == Mode.RUNNING for s in h.states) > 100
    assert run.sidecar["ended"] == "emergency stop" and run.sidecar["rows"] == len(run)


def test_reset_returns_from_relaxed_to_idle(tmp_path):
    h = Harness(tmp_path).at(5, EmergencyStop()).at(20, Reset()).run(60)
    assert h.modes() == [Mode.IDLE, Mode.RELAXED, Mode.IDLE]
    assert h.states[-1].q == pytest.approx((0.0, 0.0), abs=1e-3)  # the driver was reset


def test_a_lost_console_stops_the_run_and_holds_where_it_was(tmp_path):
    h = Harness(tmp_path).at(5, START)
    h.at(300, h.console.close).run(400)
    assert h.modes() == [Mode.IDLE, Mode.APPROACH, Mode.RUNNING, Mode.HOLD]
    k = h.first(Mode.HOLD)
    assert "console test lost" in h.messages()[-1] or any("lost" in m for m in h.messages())
    held = np.array([s.tip_desired for s in h.states[k:]])
    np.testing.assert_allclose(held - held[0], 0.0, atol=1e-12)  # it holds, it does not go on
    assert np.linalg.norm(held[0] - h.states[k - 1].tip_desired) <= max_step(h)
    assert h.core.record is None  # the run log was closed


class FlakySimulator(Simulator):
    """A simulator whose frame at cycle ``bad_at`` has a NaN encoder, or whose step raises."""

    def __init__(self, *args, bad_at, failure, **kw):
        super().__init__(*args, **kw)
        self.bad_at, self.failure, self.steps, self.closed = bad_at, failure, 0, 0

    def step(self, tensions):
        self.steps += 1
        frame = super().step(tensions)
        if self.steps == self.bad_at:
            if self.failure == "nan":
                return type(frame)(t=frame.t, q=np.array([np.nan, 0.0]), dq=frame.dq,
                                   tensions=frame.tensions, tip=frame.tip)
            raise ConnectionError("amplifier link lost")
        return frame

    def close(self):
        self.closed += 1
        super().close()


@pytest.mark.parametrize("compiled", [True, False])  # (the compiled cycle checks in its kernel)
@pytest.mark.parametrize("failure, reason", [("nan", "non-finite sensor value"),
                                             ("raise", "driver: ConnectionError: amplifier")])
def test_sensor_and_driver_failures_fault_safely_and_reset_recovers(tmp_path, failure, reason,
                                                                    compiled):
    robot, params = load_robot("experiment"), load_controller("experiment")
    driver = FlakySimulator(robot, load_plant("ideal"), rate=params.rate, bad_at=150,
                            failure=failure)
    h = Harness(tmp_path, driver=driver, compiled=compiled)
    h.at(5, START).at(260, Reset()).run(320)
    assert h.modes()[:4] == [Mode.IDLE, Mode.APPROACH, Mode.RUNNING, Mode.FAULT]
    faulted = [s for s in h.states if s.mode == Mode.FAULT]
    np.testing.assert_array_equal(commands(faulted), robot.limits.pretension)
    assert any(reason in m for m in h.messages())
    assert [s.seq for s in h.states] == list(range(1, 321))  # the loop kept its cycles
    if failure == "raise":
        assert driver.closed >= 1  # the plant was left without tension
    assert h.modes()[-1] == Mode.IDLE  # Reset: the driver was reset, back to IDLE
    (log,) = sorted(h.folder.glob("*.csv"))
    assert len(read_run(log)) == sum(s.mode == Mode.RUNNING for s in h.states)


def test_several_refusals_in_one_cycle_are_each_said_once(tmp_path):
    """Three commands refused in the same cycle: three statuses, each reason once, in order
    (the status used to say only the cycle's last)."""
    h = Harness(tmp_path)
    h.at(5, Stop(), Reset(), Jog(dx=float("1e3")))
    h.run(12)
    said = h.messages()
    stop, reset = "stop: nothing is running (idle)", "reset refused in idle"
    assert said.count(stop) == 1
    assert sum(m.startswith(reset) for m in said) == 1
    jog = [k for k, m in enumerate(said) if m.startswith("jog")]
    assert len(jog) == 1
    assert said.index(stop) < next(k for k, m in enumerate(said) if m.startswith(reset)) < jog[0]


def test_a_burst_of_messages_in_one_cycle_is_said_up_to_a_bound_and_then_counted(tmp_path):
    from app.live.core import SAID_PER_STATUS

    core = Harness(tmp_path).core
    for k in range(SAID_PER_STATUS + 6):
        core.refuse(f"refusal {k}")
    statuses = core.statuses()
    assert [s.message for s in statuses[:-1]] == [f"refusal {k}" for k in range(SAID_PER_STATUS)]
    assert statuses[-1].message == (f"6 more messages in the same cycle, not shown; the last: "
                                    f"refusal {SAID_PER_STATUS + 5}")
    assert [s.message for s in core.statuses()] == [f"refusal {SAID_PER_STATUS + 5}"]  # (1 Hz)


@pytest.mark.parametrize("payload, reason", [
    (b"not msgpack", f"command refused: tdcr/command: not a {PROTOCOL}/{VERSION} message"),
    (encode(State()), "a State message is not expected here"),
    (encode(mine(Start(controller="PID"))), "command refused: tdcr/command: Start.controller: "
     "unknown controller 'PID' (known: SMC, AFSMC, AFSMC-RA, SMC+Fuzzy_f, SMC+Fuzzy_s, RMRC)"),
    (encode(mine(SetLoad(grams=10.0, mode="swing"))), "SetLoad.mode: unknown load mode 'swing'"),
    (encode(mine(Start(trajectory="spiral"))), "start refused"),
    (encode(mine(Start(cycles=0))), "cycles must be 1-20"),
    (encode(mine(Jog(dx=0.5))), "jog to (10.0, 0.0) mm, clipped to 10 mm"),
    (encode(mine(Stop())), "stop: nothing is running (idle)"),
    (encode(mine(Reset())), "reset refused in idle: only after an emergency stop or a fault"),
    (encode(mine(Start(trajectory="pyproject.toml"))), "unknown trajectory 'pyproject.toml'"),
    (encode(mine(Start(period=0.05))), "exceeds 100 mm/s: lengthen the period"),
    (encode(mine(Start(period=1000.0))), "the period in (0, 120] s"),
    (encode(mine(Jog(dx=1e308, dy=1e308))), "is not an offset"),
])
def test_bad_commands_are_refused_by_name_and_change_nothing(tmp_path, payload, reason):
    h = Harness(tmp_path)
    h.at(3, lambda: h.console.publish("tdcr/command", payload)).run(10)
    assert any(reason in m for m in h.messages()), h.messages()
    assert h.modes() == [Mode.IDLE]


def test_jog_moves_the_reference_at_a_bounded_rate(tmp_path):
    h = Harness(tmp_path).at(3, Jog(dx=4e-3, dy=-3e-3)).run(200)
    desired = np.array([s.tip_desired for s in h.states])
    step = np.linalg.norm(np.diff(desired, axis=0), axis=1)
    assert step.max() <= CoreSettings().jog_rate / 60 * (1 + 1e-9)
    np.testing.assert_allclose(desired[-1], [4e-3, -3e-3], atol=1e-9)  # 5 mm at 5 mm/s: 1 s


class SlowSimulator(Simulator):
    def step(self, tensions):
        frame = super().step(tensions)
        if round(frame.t * self.rate) == 10:
            time.sleep(0.1)  # six periods in one cycle
        return frame


def test_a_late_cycle_is_counted_and_the_schedule_restarts(tmp_path):
    robot, params = load_robot("experiment"), load_controller("experiment")
    h = Harness(tmp_path, driver=SlowSimulator(robot, load_plant("ideal"), rate=params.rate))
    serve(h.core, h.driver, MemoryBus(h.hub), max_cycles=30, pace=True)
    assert h.core.late_cycles >= 5  # the slow cycle's missed periods (a loaded machine adds)
    assert h.statuses[-1].late_cycles == h.core.late_cycles


def test_the_live_core_runs_afsmc_ra_and_leaks_fuzzy_s_only_when_told(tmp_path):
    """The evidence for the default (tests/test_long_runs.py, docs/reproduction.md): AFSMC-RA
    stays bounded in ten-minute runs without a leakage; the paper's AFSMC does not."""
    from app.cli import _make_core, build_parser

    for argv, leakage in ((["core"], 0.0), (["core", "--leakage", "0.3"], 0.3)):
        core, _ = _make_core(build_parser().parse_args(argv))
        assert core.params.fuzzy_s.leakage == leakage
        assert core.controller.switching_fuzzy.leakage == leakage
        assert core.controller.name == "AFSMC-RA" and core.controller.slope_bound < np.inf
        assert f"leakage {leakage:g} 1/s" in core.status().message
    with pytest.raises(SystemExit):
        build_parser().parse_args(["core", "--leakage", "-1"])
    h = Harness(tmp_path)
    h.at(5, Start(trajectory="circle", period=6.0, cycles=1)).run(60 * 12)
    (path,) = (tmp_path / "runs").glob("*.csv")
    assert read_run(path).header.request.controller == "AFSMC-RA"  # a Start that names none


class FailingWriter:
    """A run log whose disk fills after ``rows`` rows."""

    def __init__(self, rows):
        self.rows, self.written, self.closed, self.csv_path = rows, 0, False, Path("full/run.csv")
        self.ending = {}

    @property
    def rows_written(self):
        return self.written

    def write_row(self, *args):
        if self.written >= self.rows:
            raise OSError(28, "No space left on device")
        self.written += 1

    def close(self, *, wait=True, **ending):
        self.closed, self.ending = True, ending

    done, close_error, cut_short = True, None, None  # (closed at once)


class UnclosableWriter(FailingWriter):
    """A run log whose closing fails (the sidecar's rewrite on a full disk)."""

    close_error = OSError(28, "No space left on device")


def test_a_run_log_that_cannot_be_closed_is_said_in_the_status(tmp_path):
    h = Harness(tmp_path)
    h.core.recorder_factory = lambda name, sidecar, columns: UnclosableWriter(rows=10**6)
    h.at(5, START).at(300, Stop()).run(320)
    assert h.modes() == [Mode.IDLE, Mode.APPROACH, Mode.RUNNING, Mode.HOLD]
    messages = h.messages()
    assert "stopped by the operator" in messages  # (the loop does not wait for the closing)
    assert any(m.startswith("closing the run log run.csv failed: OSError: [Errno 28] No space "
                            "left on device") for m in messages), messages


def test_a_failing_run_log_stops_the_run_and_the_loop_goes_on(tmp_path):
    h = Harness(tmp_path)
    writer = FailingWriter(rows=50)
    h.core.recorder_factory = lambda name, sidecar, columns: writer
    h.at(5, START).run(200)
    assert h.modes() == [Mode.IDLE, Mode.APPROACH, Mode.RUNNING, Mode.HOLD]
    assert any("recording failed, run stopped: OSError" in m for m in h.messages())
    assert writer.written == 50 and writer.closed
    assert writer.ending == {"ended": "recording failed, run stopped: OSError: [Errno 28] No "
                                      "space left on device", "rows": 50, "late_cycles": 0,
                             "lateness_ms": {"p50": None, "p99": None, "max": None, "cycles": 0},
                             "load_changes": []}  # (unpaced: no deadlines to be late for)
    assert [s.seq for s in h.states] == list(range(1, 201))  # the loop kept its cycles
    assert np.all(commands(h.states) >= 0.0)


def test_a_jog_during_a_run_carries_into_the_hold_without_a_jump(tmp_path):
    h = Harness(tmp_path).at(100, Jog(dx=6e-3, dy=0.0)).at(5, START).run(700)
    assert h.modes() == [Mode.IDLE, Mode.APPROACH, Mode.RUNNING, Mode.HOLD]
    desired = np.array([s.tip_desired for s in h.states[4:]])
    steps = np.linalg.norm(np.diff(desired, axis=0), axis=1)
    assert steps.max() <= max_step(h) + CoreSettings().jog_rate / 60
    held = np.array([s.tip_desired for s in h.states[h.first(Mode.HOLD):]])
    np.testing.assert_allclose(held - held[0], 0.0, atol=1e-12)  # the jog had finished


def test_a_run_log_that_cannot_be_opened_means_no_run(tmp_path):
    def refuse(name, sidecar, columns):
        raise PermissionError(13, "Permission denied", str(tmp_path / name))
    h = Harness(tmp_path)
    h.core.recorder_factory = refuse
    h.at(5, START).run(100)
    assert h.modes() == [Mode.IDLE, Mode.APPROACH, Mode.HOLD]
    assert any("run not started: cannot record it: PermissionError" in m for m in h.messages())


def test_runs_started_in_the_same_second_get_their_own_logs(tmp_path):
    h = Harness(tmp_path).at(5, START)
    # the second starts from the first one's hold: a 70 mm approach at 10 mm/s first
    h.at(650, START).run(1900)
    assert h.modes() == [Mode.IDLE, Mode.APPROACH, Mode.RUNNING, Mode.HOLD, Mode.APPROACH,
                         Mode.RUNNING, Mode.HOLD]
    assert len(list(h.folder.glob("*.csv"))) == 2


class UnreachableOnce(Simulator):
    """A plant that cannot be reached at the first reset (a rig that is off), then can."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)  # (which resets it once itself)
        self.unreachable = True

    def reset(self, seed=None):
        if getattr(self, "unreachable", False):
            self.unreachable = False
            raise ConnectionError("no ADS device at 192.168.0.10")
        return super().reset(seed)


def test_a_driver_that_cannot_start_leaves_the_core_up_in_fault_until_a_reset(tmp_path):
    robot, params = load_robot("experiment"), load_controller("experiment")
    driver = UnreachableOnce(robot, load_plant("ideal"), rate=params.rate)
    h = Harness(tmp_path, driver=driver).at(5, START).at(10, Reset()).at(15, START).run(40)
    assert h.modes()[:3] == [Mode.FAULT, Mode.IDLE, Mode.APPROACH]
    assert any("driver reset failed: ConnectionError: no ADS device" in m for m in h.messages())
    assert any("start refused" in m for m in h.messages())  # no run while in FAULT
    assert min(min(s.command) for s in h.states) >= 0.0


def test_a_pacing_driver_is_not_slept_for_and_its_late_cycles_are_reported(tmp_path):
    """The rig waits in its own step (fake clock here): the loop adds no wait of its own, and
    what the rig counts late reaches the status."""
    import threading

    from rig_doubles import FakeClock, SimulatedRig, resting_plant, rig_spec

    class WatchedStop(threading.Event):
        waits = []

        def wait(self, timeout=None):
            self.waits.append(timeout)
            return self.is_set()

    robot = load_robot("experiment")
    clock = FakeClock()
    driver = SimulatedRig(Simulator(robot, resting_plant(), rate=60.0), rig_spec(),
                          clock).driver()

    def stall():
        clock.now += 0.1  # six periods lost once

    h = Harness(tmp_path, driver=driver).at(20, stall)
    stop = WatchedStop()
    serve(h.core, h.driver, MemoryBus(h.hub), max_cycles=120, pace=True, stop=stop)
    assert stop.waits == []  # the loop never slept: the driver paced it
    held = driver.rig.safety.settle_time  # the reset's hold of the straight arm, first
    ran = held + 120 / 60 + 0.1 - 1 / 60  # 120 cycles, one of them six periods late
    assert ran < clock.now - 100.0 < ran + 0.1
    assert h.core.late_cycles == 1
    assert h.statuses[-1].late_cycles == 1
    assert h.modes() == [Mode.IDLE]
    # once the driver has failed and is closed nothing waits in it: the loop paces again
    plant = driver._connect_actuators  # the simulated rig's PLC, after 10 more reads: fault 17
    reads = []

    def failing():
        transport = plant()
        respond = transport.respond
        transport.respond = lambda command: (reads.append(1), replace(
            respond(command), status=17 if len(reads) > 10 else 0))[1]
        return transport

    driver._connect_actuators = failing
    stop, h.states = WatchedStop(), []
    stop.waits = []
    serve(h.core, h.driver, MemoryBus(h.hub), max_cycles=60, pace=True, stop=stop)
    assert any("PLC reports fault code 17" in m for m in h.messages())
    faulted = sum(s.mode == Mode.FAULT for s in h.states)
    assert faulted > 40 and len(stop.waits) >= faulted - 1  # a wait per cycle, no spinning


def test_a_run_log_on_a_rig_carries_the_sensors_time_late_cycles_included(tmp_path):
    """CONVENTIONS.md: a row's t is when the sensors gave it; on a rig that is its clock, so a
    stalled cycle shows in the log as it happened (on the simulator it is k dt either way)."""
    from rig_doubles import FakeClock, SimulatedRig, resting_plant, rig_spec

    robot = load_robot("experiment")
    clock = FakeClock()
    driver = SimulatedRig(Simulator(robot, resting_plant(), rate=60.0), rig_spec(),
                          clock).driver()

    def stall():
        clock.now += 0.1

    h = Harness(tmp_path, driver=driver).at(2, START).at(5, stall).at(150, stall)
    # (the Start inside the cycle: on the fake clock the cycles take no time, so a Start
    # prepared on its own thread would begin at a cycle that depends on the machine's load)
    serve(h.core, h.driver, MemoryBus(h.hub), max_cycles=250, pace=True, prepare_apart=False)
    assert h.first(Mode.RUNNING) < 140 and h.modes()[1] == Mode.APPROACH
    assert h.core.late_cycles == 2  # one while approaching, one in the run
    (log,) = h.folder.glob("*.csv")
    run = read_run(log)
    steps = np.diff(run.t)
    assert steps.max() == pytest.approx(0.1, abs=1 / 60)  # the stall, once
    assert run.sidecar["late_cycles"] == 1 and run.sidecar["ended"] == "control core stopped"
    assert np.sum(steps > 0.05) == 1  # the approach's stall is not in the run's rows
    assert np.sort(steps)[:-1] == pytest.approx(1 / 60)  # every other row one period apart


def test_an_emergency_stop_ends_a_rigs_reset_hold_at_once(tmp_path):
    """A rig's Reset holds the arm for seconds inside the loop: an emergency stop arriving then
    ends the hold (the driver closes: no force) instead of waiting for it."""
    from rig_doubles import FakeClock, SimulatedRig, resting_plant, rig_spec

    robot = load_robot("experiment")
    clock = FakeClock()
    simulated = SimulatedRig(Simulator(robot, resting_plant(), rate=60.0), rig_spec(), clock)
    h = Harness(tmp_path, driver=simulated.driver())
    sample, reads = simulated._sample, []

    def sample_and_maybe_press(command):
        if h.states and h.states[-1].mode == Mode.RELAXED:  # inside the Reset's hold
            reads.append(command)
            if len(reads) == 20:
                h.console.publish("tdcr/command", encode(EmergencyStop()))
        return sample(command)

    simulated._sample = sample_and_maybe_press
    h.at(5, EmergencyStop()).at(10, Reset())
    serve(h.core, h.driver, MemoryBus(h.hub), max_cycles=30, pace=True)
    assert any(m.startswith("resetting ") for m in h.messages())  # said before the hold
    assert len(reads) == 20  # 20 of the hold's 180 cycles: it stopped at the next one
    # the aborted reset is a fault (the driver was closed), and the emergency stop is noted on
    # it rather than hiding why
    assert h.modes()[-1] == Mode.FAULT
    assert h.core.message.endswith("; emergency stop: already at the pretension")
    assert h.driver.actuators is None  # the aborted reset closed the driver: no force


def test_the_driver_is_closed_even_when_the_core_fails_to_shut_down(tmp_path):
    class Watched(Simulator):
        closed = False

        def close(self):
            self.closed = True

    robot, params = load_robot("experiment"), load_controller("experiment")
    h = Harness(tmp_path, driver=Watched(robot, load_plant("ideal"), rate=params.rate))

    def broken():
        raise RuntimeError("the run log's disk is gone")

    h.core.shutdown = broken
    with pytest.raises(RuntimeError, match="disk is gone"):
        h.run(5)
    assert h.driver.closed


WARM_UP_SCRIPT = """
import sys, numpy as np
from numba.core.registry import CPUDispatcher
from app.live.core import ControlCore
from app.wire.messages import Start
from control_core import load_controller, load_robot
from drivers.base import SensorFrame

def compiled():
    return {f"{module}.{name}" for module, m in list(sys.modules.items())
            if module.split(".")[0] in ("control_core", "app", "drivers")
            for name, value in vars(m).items()
            if isinstance(value, CPUDispatcher) and value.signatures}

core = ControlCore(load_robot("experiment"), load_controller("experiment"), driver_name="x")
core.warm_up()
before = compiled()
for kind in ("AFSMC", "RMRC"):
    core.handle(Start(controller=kind, trajectory="compound", period=20.0, cycles=1))
    frame = SensorFrame(t=0.0, q=np.zeros(2), dq=np.zeros(2), tensions=np.zeros(4), tip=None)
    for _ in range(60):
        core.cycle(frame)
    core.reset_driver()
print(sorted(compiled() - before))
"""


def test_nothing_compiles_on_the_loop_after_the_warm_up():
    """A kernel compiled (or loaded from the cache) on its first call inside the loop stalls
    it past a rig's watchdog: the warm-up must have called every one a Start and its cycles
    use."""
    import subprocess
    import sys

    result = subprocess.run([sys.executable, "-c", WARM_UP_SCRIPT], capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


@pytest.mark.parametrize("controller", ["AFSMC", "RMRC"])
def test_after_the_warm_up_a_run_binds_its_kernel_without_typing_its_arguments(monkeypatch,
                                                                                controller):
    """A Start swaps the controller and its run's first row resets it, so the compiled cycle
    binds its kernel again (app.live.live_cycle): numba's typeof of the arguments takes about a
    millisecond, more than a 1 kHz period, so the warm-up must have typed them already."""
    from control_core import cycle

    robot, params = load_robot("experiment"), replace(load_controller("experiment"), rate=1000.0)
    core = ControlCore(robot, params, driver_name="simulator")
    core.warm_up()
    typed = []
    for kernel in (cycle.live_sliding, cycle.live_rmrc):
        monkeypatch.setattr(kernel, "typeof_pyval", lambda value: typed.append(value))
    core.operator = CONSOLE
    core.begin(core.prepare_start(mine(Start(controller=controller, trajectory="circle",
                                             period=6.0, cycles=1)), core.epoch))
    driver = Simulator(robot, load_plant("ideal"), rate=params.rate)
    frame, modes = driver.reset(), set()
    for _ in range(1500):  # the approach, then the run
        tensions, state = core.cycle(frame)
        frame, _ = driver.step(tensions), modes.add(state.mode)
    assert Mode.RUNNING in modes and core.live.trajectory is not None
    assert typed == []


def test_the_core_process_reports_each_change_of_mode_or_message_once(tmp_path):
    h = Harness(tmp_path).at(5, EmergencyStop()).at(10, Reset())
    said = []
    serve(h.core, h.driver, MemoryBus(h.hub), max_cycles=20, pace=False, report=said.append)
    lines = [(s.mode, s.message) for s in said]
    assert lines[1] == (Mode.IDLE, f"console {CONSOLE} in control")  # the Harness took it
    del lines[1]
    assert [mode for mode, _ in lines[:4]] == [Mode.IDLE, Mode.RELAXED, Mode.RELAXED, Mode.IDLE]
    assert lines[1][1].startswith("emergency stop") and lines[2][1].startswith("resetting")
    assert lines[3][1].startswith("reset done: holding")
    assert len(lines) == len(set(lines))  # the 1 Hz repeats are not said again


def test_only_the_console_in_control_commands_the_arm_and_hand_over_is_explicit(tmp_path):
    h = Harness(tmp_path)
    MemoryBus(h.hub).declare_alive("tdcr/alive/console/other")  # a second console, watching
    other = msgspec.structs.replace
    h.at(3, other(Start(), console="other"))  # watching: refused, nothing moves
    h.at(4, other(TakeControl(), console="other"))  # "test" holds control: refused
    h.at(6, ReleaseControl()).at(7, other(TakeControl(), console="other"))  # hand-over
    h.at(8, Start(trajectory="circle", period=6.0, cycles=1))  # "test" now watches
    h.at(10, other(Start(trajectory="circle", period=6.0, cycles=1), console="other"))
    h.at(200, EmergencyStop())  # the emergency stop, from any console
    h.run(260)
    said = h.messages()
    # a watching console's command is dropped on arrival, and the drop said once a cycle
    assert "1 command from consoles not in control ignored (test is)" in said
    assert ("console other asked for control: console test holds it and must release it"
            in said)
    assert "console test released control: no console is in control" in said
    assert "console other in control" in said
    assert "1 command from consoles not in control ignored (other is)" in said
    assert h.modes() == [Mode.IDLE, Mode.APPROACH, Mode.RUNNING, Mode.RELAXED]
    assert h.statuses[-1].operator == "other"


def test_losing_the_console_in_control_holds_a_run_and_losing_a_watcher_does_not(tmp_path):
    h = Harness(tmp_path)
    watcher = MemoryBus(h.hub)
    watcher.declare_alive("tdcr/alive/console/watcher")
    h.at(5, Start(trajectory="circle", period=6.0, cycles=1))
    h.at(250, watcher.close)  # a watching console goes: the run goes on
    h.at(300, h.console.close)  # the console in control goes: HOLD, and nobody is in control
    h.run(360)
    assert h.modes() == [Mode.IDLE, Mode.APPROACH, Mode.RUNNING, Mode.HOLD]
    assert h.first(Mode.HOLD) >= 299
    assert h.core.operator is None
    assert h.core.message.startswith("console test, in control, lost: run stopped, holding")


def test_a_console_name_is_bounded_in_what_the_core_says(tmp_path):
    h = Harness(tmp_path)
    h.at(3, ReleaseControl()).at(4, msgspec.structs.replace(Start(), console="x" * 60_000))
    h.at(5, msgspec.structs.replace(TakeControl(), console="y" * 60_000))  # (under MAX_PAYLOAD)
    h.run(8)
    refusal = next(m for m in h.messages() if m.startswith("start from console"))
    assert len(refusal) < 200 and "x" * 64 + "..." in refusal
    assert ("take control refused: a console name of 60000 characters is over 64"
            in h.messages())


def test_a_name_outside_its_closed_set_is_refused_by_the_core_itself(tmp_path):
    # decoding refuses it on the bus; a command built in-process reaches the core's own check
    core = Harness(tmp_path).core
    core.console_seen("me", True)
    core.handle(TakeControl(console="me"))
    core.handle(Start(controller="PID", console="me"))
    assert core.message.startswith("unknown controller 'PID' (known: SMC, AFSMC")
    assert not core.accepts_load(SetLoad(grams=10.0, mode="swing", console="me"), True)
    assert core.message == "load refused: mode 'swing' is neither constant nor pulley"
    assert core.mode == Mode.IDLE and core.switched_load is None


def test_a_load_switched_on_during_a_run_is_applied_said_and_recorded(tmp_path):
    """SetLoad reaches the simulator (the paper's Fig. 9: W_hat grows to hold the load)."""
    h = Harness(tmp_path)
    h.at(5, Start(trajectory="circle", period=6.0, cycles=1)).at(300, SetLoad(grams=100.0))
    h.at(302, SetLoad(grams=500.0)).at(303, SetLoad(grams=50.0, mode="string"))
    h.run(620)
    said = h.messages()
    assert any(m.startswith("load 100 g (constant) on from t = ") for m in said)
    assert "load refused: 500 g is outside 0-200 g" in said
    assert ("command refused: tdcr/command: SetLoad.mode: unknown load mode 'string' (known: "
            "constant, pulley)" in said)
    assert h.driver.spec.load.mass == pytest.approx(0.1)
    running = [s for s in h.states if s.mode == Mode.RUNNING]
    before = max(abs(w) for s in running if s.seq < 300 for w in s.switching)
    after = max(abs(w) for s in running if s.seq > 400 for w in s.switching)
    assert after > 3.0 * before  # W_hat grew to hold the load the controller is not told of
    (log,) = sorted(h.folder.glob("*.csv"))
    run = read_run(log)
    (change,) = run.sidecar["load_changes"]
    assert change["grams"] == 100.0 and change["mode"] == "constant"
    assert 0.0 < change["t"] < run.t[-1] and run.sidecar["switched_load_at_start"] is None
    other = Harness(tmp_path / "replay", driver=_NoLoad(h.driver))
    other.at(3, SetLoad(grams=50.0)).run(6)
    assert any("has no load to switch" in m for m in other.messages())


class _NoLoad:
    """A driver without a switchable load (a rig, a replay)."""

    def __init__(self, simulator):
        self._simulator = simulator
        self.rate, self.paces, self.late_cycles = simulator.rate, False, 0

    def reset(self, seed=None):
        return self._simulator.reset(seed)

    def step(self, tensions):
        return self._simulator.step(tensions)

    def close(self):
        pass

    def interrupt_with(self, should_stop):
        pass


def test_a_command_flood_costs_each_cycle_a_bounded_share_and_an_estop_goes_first(tmp_path):
    """10 000 Start/Stop pairs and a jog flood in one cycle: every cycle still runs and
    publishes, at most one Start is checked per cycle, what did not fit is dropped and said
    once with its count, and an emergency stop behind the flood is taken in the next cycle."""
    from app.live.core_process import INBOX_LIMIT

    h = Harness(tmp_path)
    checked = []
    real = h.core._checked_trajectory
    h.core._checked_trajectory = lambda *a: (checked.append(h.states[-1].seq), real(*a))[1]
    flood = [encode(mine(Start(trajectory="circle", period=6.0, cycles=1))),
             encode(mine(Stop()))] * 10_000

    def burst():
        for payload in flood:
            h.console.publish("tdcr/command", payload)
        for k in range(5000):
            h.console.publish("tdcr/command", encode(mine(Jog(dx=1e-6 * k))))
        h.console.publish("tdcr/command", encode(mine(EmergencyStop())))
    h.at(5, burst).run(40)
    assert [s.seq for s in h.states] == list(range(1, 41))  # no cycle was lost
    assert h.states[5].mode == Mode.RELAXED  # the E-stop, first in the cycle after the flood
    assert len(checked) == len(set(checked)) <= 1  # (one Start checked, before the E-stop)
    said = [m for m in h.messages() if "dropped" in m]
    assert len(said) == 1 and said[0].startswith(f"{2 * 10_000 + 5000 + 1 - INBOX_LIMIT} "
                                                 f"commands dropped: more than {INBOX_LIMIT}")


@pytest.mark.parametrize("payload, reason", [
    (b"\x91" * 2000 + b"\xc0", "not a tdcr-bus"),  # (it raised RecursionError once)
    (b"\xc4" + b"x" * 10, "not a tdcr-bus"),
    (msgspec.msgpack.encode({"type": "start", "version": 2, "trajectory": "x" * 10_000_000}),
     "over the 65536-byte limit"),
])
def test_hostile_payloads_are_refused_with_a_bounded_reason(tmp_path, payload, reason, capfd):
    h = Harness(tmp_path)
    h.at(3, lambda: h.console.publish("tdcr/command", payload)).run(8)
    refusal = next(m for m in h.messages() if m.startswith("command refused"))
    assert reason in refusal and len(refusal) < 400
    assert "Traceback" not in capfd.readouterr().err
    assert h.modes() == [Mode.IDLE] and [s.seq for s in h.states] == list(range(1, 9))


def test_a_long_name_in_a_command_is_echoed_bounded(tmp_path):
    h = Harness(tmp_path)
    h.at(3, Start(trajectory="y" * 50_000 + ".toml")).at(4, Start(controller="z" * 50_000))
    h.at(5, SetLoad(grams=50.0, mode="w" * 30_000)).run(8)
    for message in h.messages():
        assert len(message) < 400, message[:100]
    assert any("unknown trajectory 'yyyy" in m for m in h.messages())
    assert any("unknown controller 'zzzz" in m for m in h.messages())


def test_after_an_emergency_stop_the_live_simulators_arm_comes_to_rest_within_2_s(tmp_path):
    """The live core's simulator (its structural damping, the category-1 ramp): the tip, from
    the encoders' q, moves less than 1 mm/s from 2 s after the E-stop on, wherever in a run it
    came. Without the damping it swings on (at tens of mm/s)."""
    from app.cli import _make_core, build_parser
    from control_core import tip_position

    def speeds_after_estop(stop_at: int, *options: str) -> np.ndarray:
        _, driver = _make_core(build_parser().parse_args(["core", "--record", str(tmp_path),
                                                          *options]))
        h = Harness(tmp_path / f"{stop_at}{''.join(options)}", driver=driver)
        h.at(5, Start(trajectory="circle", period=20.0, cycles=1)).at(stop_at, EmergencyStop())
        h.run(stop_at + 60 * 4)
        relaxed = [s for s in h.states if s.mode == Mode.RELAXED]
        tips = np.array([tip_position(h.robot, np.array(s.q)) for s in relaxed])
        return np.linalg.norm(np.diff(tips, axis=0), axis=1) * 60.0  # m/s

    for stop_at in (60 * 8, 60 * 13):
        speed = speeds_after_estop(stop_at)
        assert speed[:30].max() > 0.02  # (it was moving: the test can fail)
        assert speed[2 * 60:].max() < 1e-3, speed[2 * 60:].max()
    undamped = speeds_after_estop(60 * 8, "--damping-ratio", "0")
    assert undamped[2 * 60:].max() > 0.02  # the paper's undamped model: it swings on


class StallingSimulator(Simulator):
    def step(self, tensions):
        frame = super().step(tensions)
        if round(frame.t * self.rate) == 10:
            time.sleep(0.4)  # the core stalls: 24 periods
        return frame


def test_a_stall_of_the_core_is_said_as_such_with_the_cycles_it_missed(tmp_path):
    robot, params = load_robot("experiment"), load_controller("experiment")
    h = Harness(tmp_path, driver=StallingSimulator(robot, load_plant("ideal"), rate=params.rate))
    serve(h.core, h.driver, MemoryBus(h.hub), max_cycles=30, pace=True)
    assert h.core.late_cycles >= 22
    said = [m for m in h.messages() if m.startswith("the control core stalled for ")]
    assert said and "cycles missed" in said[0] and "lost" not in said[0]
    p50, p99, latest = h.statuses[-1].lateness_ms  # the cycle after the stall started late
    assert latest >= 380.0 and p50 < latest


class RunStallingSimulator(Simulator):
    """Stalls the process for 0.4 s once, at the plant's t = 3 s."""

    def step(self, tensions):
        frame = super().step(tensions)
        if round(frame.t * self.rate) == 180:
            time.sleep(0.4)
        return frame


def test_the_run_log_records_the_wall_clock_beside_the_plants(tmp_path):
    """A stall of the core does not advance the plant's t: it shows in t_wall - t, and the
    sidecar gives the run's lateness (not paced here: no deadlines, so no lateness figures)."""
    robot, params = load_robot("experiment"), load_controller("experiment")
    h = Harness(tmp_path, driver=RunStallingSimulator(robot, load_plant("ideal"),
                                                      rate=params.rate))
    h.at(5, Start(trajectory="circle", period=6.0, cycles=1)).run(500)
    run = read_run(next(h.folder.glob("*.csv")))
    drift = run.extras["t_wall"] - run.t  # s
    assert np.all(np.diff(run.extras["t_wall"]) > 0.0)
    steps = np.sort(np.diff(drift))
    assert steps[-1] >= 0.38 and steps[-2] < 0.1  # the one stall, as long as it was
    began = h.states[h.first(Mode.RUNNING)].t  # the plant's t at the run's first row
    assert run.t[np.diff(drift).argmax() + 1] + began == pytest.approx(3.0, abs=0.02)
    assert run.sidecar["lateness_ms"]["cycles"] == 0  # unpaced: no deadline to be late for


def test_the_live_core_runs_the_simulator_at_the_rate_asked_for():
    from app.cli import _make_core, build_parser

    core, driver = _make_core(build_parser().parse_args(["core", "--rate", "120",
                                                         "--plant", "ideal"]))
    assert core.dt == pytest.approx(1 / 120) and driver.rate == 120.0
    assert core.status().rate_hz == pytest.approx(120.0)
    for bad in (["core", "--rate", "5000"], ["core", "--rate", "0"]):
        with pytest.raises(SystemExit):
            build_parser().parse_args(bad)
    with pytest.raises(ValueError, match="--rate is for the simulator"):
        _make_core(build_parser().parse_args(["core", "--rate", "120", "--rig", "soft-plc"]))
    # the rig plant at 1 kHz: its 5 ms velocity window spans five cycles
    core, driver = _make_core(build_parser().parse_args(["core", "--rate", "1000"]))
    assert driver.rate == 1000.0 and driver.window_steps == 5 * driver.substeps


def test_a_reset_sent_before_an_emergency_stop_does_not_undo_it(tmp_path):
    """Both in one cycle's inbox, the Reset first: the emergency stop stands."""
    h = Harness(tmp_path)

    def both():
        h.console.publish("tdcr/command", encode(mine(Reset())))
        h.console.publish("tdcr/command", encode(mine(EmergencyStop())))
    h.at(5, EmergencyStop()).at(10, both).run(20)
    assert h.modes() == [Mode.IDLE, Mode.RELAXED]
    assert "reset refused: an emergency stop came after it" in h.messages()


def test_releasing_control_during_a_run_holds_it_and_control_needs_a_live_console(tmp_path):
    h = Harness(tmp_path)
    h.at(5, Start(trajectory="circle", period=6.0, cycles=1)).at(200, ReleaseControl())
    h.at(210, msgspec.structs.replace(TakeControl(), console="ghost")).run(220)
    assert h.modes() == [Mode.IDLE, Mode.APPROACH, Mode.RUNNING, Mode.HOLD]
    assert "console test released control: run stopped, holding" in h.messages()
    assert ("take control refused: console ghost has no liveliness token on the bus"
            in h.messages())
    assert h.core.operator is None


def test_a_watching_consoles_flood_is_dropped_on_arrival_and_the_operator_still_commands(
        tmp_path):
    h = Harness(tmp_path)
    flood = encode(msgspec.structs.replace(Jog(dx=1e-3), console="stray"))

    def burst():
        for _ in range(5000):
            h.console.publish("tdcr/command", flood)
        h.console.publish("tdcr/command", encode(mine(Start(trajectory="circle", period=6.0,
                                                             cycles=1))))
    h.at(5, burst).run(12)
    assert h.modes()[-1] == Mode.APPROACH  # the operator's Start was not starved
    assert "5000 commands from consoles not in control ignored (test is)" in h.messages()


class SlowPreparation:
    """Wraps a core's ``prepare_start`` so that it does not return before ``release`` is set
    (a long path's checks on a busy machine, made as long as the test needs: the test sets it
    from the loop's own cycles, so no timing budget is assumed). ``begun`` says it is under way.
    Should the preparation run on the loop's thread, the loop cannot reach the cycle that
    releases it: the safety-net timeout then lets the test fail instead of hanging."""

    def __init__(self, core):
        self.prepare = core.prepare_start
        self.begun, self.release = threading.Event(), threading.Event()
        core.prepare_start = self

    def __call__(self, command, epoch):
        self.begun.set()
        self.release.wait(timeout=60.0)
        return self.prepare(command, epoch)


def paced_until(h, done, *, after: int = 0, safety_net: int = 60 * 120):
    """Run paced until ``done()`` holds at a state from cycle ``after`` on (an event, not a
    budget: a busy machine only makes it later), or the safety net's cycles have run."""
    stop = threading.Event()

    def check(key, payload):
        if decode(payload).seq >= after and done():
            stop.set()
    h.console.subscribe("tdcr/state", check)
    serve(h.core, h.driver, MemoryBus(h.hub), stop=stop, max_cycles=safety_net, pace=True)
    assert stop.is_set(), "the safety net ran out"
    return h


def test_a_start_is_prepared_off_the_loops_thread_and_swapped_in_at_a_cycle(tmp_path):
    """The run begins at a cycle after the release, however long the rest of the preparation
    takes on a busy machine: the loop runs until the approach is seen (a safety net of 2 min)."""
    h = Harness(tmp_path)
    slow = SlowPreparation(h.core)
    h.at(5, Start(trajectory="circle", period=6.0, cycles=1)).at(20, slow.release.set)
    paced_until(h, lambda: h.states[-1].mode == Mode.APPROACH)
    assert slow.begun.is_set()
    assert h.modes() == [Mode.IDLE, Mode.APPROACH]
    # the loop went on while the Start was prepared: the run begins after the cycle that
    # released it (``first`` is an index: state k is cycle k + 1)
    assert h.states[h.first(Mode.APPROACH)].seq > 20
    assert [s.seq for s in h.states] == list(range(1, len(h.states) + 1))


def test_an_emergency_stop_during_a_starts_preparation_refuses_it(tmp_path):
    h = Harness(tmp_path)
    slow = SlowPreparation(h.core)
    start = Start(trajectory="circle", period=6.0, cycles=1)
    h.at(5, start).at(6, start).at(8, EmergencyStop()).at(9, start).at(10, slow.release.set)
    paced_until(h, lambda: any("an emergency stop came after it" in m for m in h.messages()),
                after=10)
    assert h.modes() == [Mode.IDLE, Mode.RELAXED]
    said = " | ".join(h.messages())
    assert "start refused: another Start is being prepared" in said  # the second
    assert "start refused: an emergency stop came after it" in said  # the first
    assert "start refused in relaxed: reset first" in said  # the one after the stop


@pytest.mark.parametrize("meanwhile", ["stop", "release", "console lost"])
def test_a_start_being_prepared_is_cancelled_by_what_came_after_it(tmp_path, meanwhile):
    """The operator's Stop, giving up control, or the loss of the console in control while a
    Start is prepared: the run it asked for must not begin afterwards (in IDLE a Stop has
    nothing to stop, and a release leaves the mode as it is: only the Start is left to undo)."""
    h = Harness(tmp_path)
    slow = SlowPreparation(h.core)
    h.at(5, Start(trajectory="circle", period=6.0, cycles=1))
    if meanwhile == "stop":
        h.at(7, Stop())
    elif meanwhile == "release":
        h.at(7, ReleaseControl())
    else:
        h.at(7, lambda: h.console.close())  # its liveliness token goes with its session
    h.at(12, slow.release.set)
    paced_until(h, lambda: any(m.startswith("start cancelled:") for m in h.messages()),
                after=12)
    assert slow.begun.is_set()
    assert h.modes() == [Mode.IDLE]
    assert any(m.startswith("start cancelled:") for m in h.messages())


def test_the_emergency_stop_has_a_key_of_its_own_that_takes_nothing_else(tmp_path):
    """(So that the bus's access control can let a watching console stop the arm.)"""
    h = Harness(tmp_path)
    h.at(5, lambda: h.console.publish("tdcr/estop", encode(mine(START))))
    h.at(8, lambda: h.console.publish("tdcr/estop", encode(mine(EmergencyStop())))).run(12)
    assert h.modes() == [Mode.IDLE, Mode.RELAXED]
    assert any("tdcr/estop: a Start message is not expected here" in m for m in h.messages())


def test_a_record_folder_that_refuses_files_refuses_the_start_before_the_approach(tmp_path):
    h = Harness(tmp_path)
    shutil.rmtree(h.folder)  # (gone after the core started: any file in it is refused)
    h.at(5, START).run(60)
    assert h.modes() == [Mode.IDLE]  # no approach to a run that could not be recorded
    assert any(m.startswith(f"start refused: cannot write run logs in {h.folder}: ")
               for m in h.messages()), h.messages()


def test_a_record_folder_without_room_for_the_run_refuses_the_start(tmp_path, monkeypatch):
    h = Harness(tmp_path)
    free = shutil.disk_usage(h.folder).free
    monkeypatch.setattr(RunFolder, "BYTES_PER_FIELD", free)  # (each field as large as the disk)
    h.at(5, START).run(60)
    assert h.modes() == [Mode.IDLE]
    assert any(m.startswith(f"start refused: the record folder {h.folder} has ") and
               "this run's log needs about" in m for m in h.messages()), h.messages()


CORRECTED = UseModel(name="experiment-corrected", E=60e9,
                     effects={"tip_offset_y": -2.9e-3, "tip_payload": 0.01})


def test_a_corrected_model_is_used_by_the_next_run_and_recorded_as_its_declared_one(tmp_path):
    h = Harness(tmp_path).at(3, CORRECTED).at(5, START).run(700)
    assert h.modes() == [Mode.IDLE, Mode.APPROACH, Mode.RUNNING, Mode.HOLD]
    said = [m for m in h.messages() if m.startswith("model experiment-corrected in force")]
    assert said and "tip_offset_y -0.0029" in said[0] and "tip_payload 0.01" in said[0]
    assert h.statuses[-1].model == "experiment-corrected"
    (log,) = h.folder.glob("*.csv")
    run = read_run(log)
    assert run.sidecar["model"] == "experiment-corrected" and run.robot.E == 60e9
    assert run.robot.effects.tip_offset_y == -2.9e-3 and run.robot.effects.tip_payload == 0.01
    assert (run.robot.L, run.robot.R) == (h.robot.L, h.robot.R)  # the core's own geometry...
    assert h.core.model.limits == h.robot.limits  # ... and limits


def test_the_declared_model_comes_back_and_a_bad_model_is_refused_naming_the_key(tmp_path):
    h = Harness(tmp_path)
    h.at(3, CORRECTED).at(4, UseModel(name="")).at(5, UseModel(name="x", effects={"sag": 1.0}))
    h.at(6, UseModel(name="x", effects={"tip_payload": 5.0})).at(7, START)
    h.at(60, UseModel(name="y", effects={"tip_payload": 0.01})).run(70)
    messages = h.messages()
    assert "the declared model is in force for the next run" in messages
    assert any(m.startswith("model refused: ") and "model_effects.sag: unknown key" in m
               for m in messages), messages
    assert any(m.startswith("model refused: ") and "model_effects.tip_payload" in m
               for m in messages), messages
    assert any(m.startswith("model refused: not in ") and m.endswith(": stop first")
               for m in messages), messages  # (mid-run)
    assert h.statuses[-1].model == ""


def test_a_model_with_a_non_finite_value_is_refused_on_arrival(tmp_path):
    h = Harness(tmp_path).at(3, UseModel(name="x", effects={"tip_payload": math.nan})).run(10)
    assert any("UseModel.effects is not finite" in m for m in h.messages()), h.messages()


def test_the_load_stays_through_an_emergency_stop_and_a_reset_takes_it_off(tmp_path):
    """What an operator expects (README, "What survives a Reset"): a weight hung on the tip is
    still there after an emergency stop (said so), a Reset brings the world back to how the
    core started it (no load: the next run starts as the first did), the status says the
    load in force throughout, and the same load asked for again is no change to record."""
    h = Harness(tmp_path)
    h.at(5, Start(trajectory="circle", period=6.0, cycles=1)).at(100, SetLoad(grams=50.0))
    h.at(102, SetLoad(grams=50.0)).at(150, EmergencyStop()).at(250, Reset())
    h.at(260, Start(trajectory="circle", period=6.0, cycles=1)).run(400)
    said = h.messages()
    assert "load: 50 g (constant) is on already" in said
    estop = next(m for m in said if m.startswith("emergency stop"))
    assert "the 50 g (constant) tip load stays on (Reset takes it off)" in estop
    assert any(m.startswith("reset done: holding the straight arm; the 50 g (constant) tip "
                            "load taken off") for m in said)
    assert h.driver.spec.load.mass == 0.0  # off the simulator too
    by_mode = {}
    for status in h.statuses:
        by_mode.setdefault(status.mode, []).append(status.load)
    assert all(load.grams == 50.0 and load.mode == "constant" for load in by_mode[Mode.RELAXED])
    assert by_mode[Mode.APPROACH][-1].grams == 0.0  # the second run's approach: none on
    first, second = sorted(h.folder.glob("*.csv"))
    assert len(read_run(first).sidecar["load_changes"]) == 1  # (50 -> 50 is no change)
    assert read_run(second).sidecar["switched_load_at_start"] is None


def test_a_driver_without_a_load_says_so_in_its_status(tmp_path):
    h = Harness(tmp_path, driver=_NoLoad(Simulator(load_robot("experiment"), load_plant("ideal"),
                                                   rate=60.0))).run(5)
    assert h.statuses and all(status.load is None for status in h.statuses)


def test_a_status_says_how_old_its_message_is(tmp_path):
    """The status line's message is aged from when it was said (the process's clock, given
    to the core each cycle), so a console shows it for what it is, not as news."""
    core = Harness(tmp_path).core
    core.clock(100.0)
    assert core.status().message_age == 0.0  # said before the loop: aged from its first cycle
    core.clock(130.0)
    assert core.status().message_age == pytest.approx(30.0)
    core.refuse("something new")
    assert core.status().message_age == 0.0
    core.clock(131.5)
    assert core.status().message_age == pytest.approx(1.5)


def test_nothing_is_compiled_or_loaded_on_first_use_inside_the_loop(tmp_path):
    """The core as `tdcr core` warms it up, then a session of every command (a run, a load
    switched on and off through the pulley, an emergency stop, a Reset, a second run with
    another controller and a smoothed path, a Stop): no numba function is used for the first
    time (compiled, or loaded from the cache) once the loop's first cycle has begun. Its first
    row's text (app/records/repr_text) was: 0.4 s, 24 missed cycles, in a cold start's first
    run. In a fresh interpreter: the suite's own has every kernel loaded already."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).with_name("first_use.py")
    done = subprocess.run([sys.executable, str(script), str(tmp_path), "rig"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    found = json.loads(done.stdout.splitlines()[-1])
    assert found["modes"] == ["idle", "approach", "running", "relaxed", "idle", "approach",
                              "running", "hold"]  # every path the session was to take
    assert found["first_uses"] == []
