"""A recorded run played back as a driver (drivers.replay), alone and behind the control core."""

import numpy as np
import pytest

from app.wire.bus import MemoryBus
from app.cli import _make_core, build_parser
from app.live.core_process import serve
from app.studies.experiments import run_log_columns
from app.loop.headless import run_closed_loop
from app.wire.messages import EmergencyStop, Mode, Reset, Start, decode
from app.records.runlog import read_run, write_run
from control_core import load_controller, load_robot, load_trajectory, make_controller
from drivers.base import CommandError
from drivers.replay import EndOfRecording, Replay
from drivers.simulator import Simulator, load_plant
from processes import operator


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    robot, params = load_robot("experiment"), load_controller("experiment")
    log = run_closed_loop(robot, make_controller("AFSMC", robot, params),
                          load_trajectory("circle", robot), Simulator(robot, load_plant("rig")),
                          duration=1.0)
    stem = tmp_path_factory.mktemp("runs") / "run"
    write_run(stem, {**robot.sidecar(), "name": robot.name}, run_log_columns(log))
    return read_run(stem.with_suffix(".csv"))


def test_replay_returns_the_recorded_frames_in_order(recorded):
    replay = Replay(recorded)
    assert replay.rate == pytest.approx(60.0)
    frames = [replay.reset()] + [replay.step(np.ones(4)) for _ in range(len(recorded) - 1)]
    np.testing.assert_array_equal([f.q for f in frames], recorded.q)
    np.testing.assert_array_equal([f.tensions for f in frames], recorded.tensions)
    assert [f.t for f in frames] == pytest.approx(recorded.t - recorded.t[0])
    with pytest.raises(EndOfRecording, match="the recording ends at t = 0.98"):
        replay.step(np.ones(4))
    assert replay.reset().t == 0.0  # and again from the start


def test_replay_checks_commands_like_any_driver(recorded):
    replay = Replay(recorded)
    replay.reset()
    for bad in ([1.0, -0.5, 0.0, 0.0], [np.nan, 0, 0, 0]):
        with pytest.raises(CommandError):
            replay.step(np.array(bad))
    replay.step(np.array([1.0, 2.0, 3.0, 4.0]))
    np.testing.assert_array_equal(replay.commanded, [1.0, 2.0, 3.0, 4.0])


def test_a_looping_replay_starts_again_at_its_end(recorded):
    replay = Replay(recorded, loop=True)
    replay.reset()
    for _ in range(len(recorded) - 1):
        replay.step(np.ones(4))
    again = replay.step(np.ones(4))
    assert again.t == 0.0
    np.testing.assert_array_equal(again.q, recorded.q[0])


def test_a_core_on_a_replay_shows_the_run_as_recorded_and_loops(recorded, tmp_path):
    """The console's core: the frames, with the desired tip and the command the run recorded
    (not the core's own hold point), again from the start at the end; nothing can be run."""
    args = build_parser().parse_args(["core", "--replay", str(recorded.path),
                                      "--record", str(tmp_path / "runs")])
    core, driver = _make_core(args)
    assert core.robot.L == recorded.robot.L and "replay of run.csv" in core.driver_name
    hub = MemoryBus.Hub()
    console = MemoryBus(hub)
    states, statuses = [], []
    console.subscribe("tdcr/state", lambda key, payload: states.append(decode(payload)))
    console.subscribe("tdcr/status", lambda key, payload: statuses.append(decode(payload)))

    def on_state(key, payload):
        seq = decode(payload).seq
        if seq == 2:
            on_state.send = operator(console, token=True)
        if seq == 3:  # nothing can be run on a replay
            on_state.send(Start())
    console.subscribe("tdcr/state", on_state)
    serve(core, driver, MemoryBus(hub), max_cycles=len(recorded) + 20, pace=False)
    n = len(recorded)
    first = states[:n]
    np.testing.assert_array_equal([s.q for s in first], recorded.q)  # the run, as recorded
    np.testing.assert_array_equal([s.tip_desired for s in first], recorded.tip_desired)
    np.testing.assert_array_equal([s.command for s in first], recorded.command)
    assert states[n].t == 0.0 and states[n].q == tuple(recorded.q[0])  # again from the start
    assert {s.mode for s in states} == {Mode.IDLE}  # its end is not a fault
    assert "the recorded frames, open loop" in statuses[0].message
    assert any("replay of run.csv is open loop" in s.message for s in statuses)


def test_a_replay_without_commands_or_references_shows_them_unknown(recorded, tmp_path):
    """A log that stops after yd, with some rows' xd, yd empty: NaN and None, not 0 N."""
    r = recorded
    desired = r.tip_desired.copy()
    desired[5:10] = np.nan
    columns = {"t": r.t, "q1": r.q[:, 0], "q2": r.q[:, 1], "dq1": r.dq[:, 0],
               "dq2": r.dq[:, 1], **{f"f{i + 1}": r.tensions[:, i] for i in range(4)},
               "x": r.tip[:, 0], "y": r.tip[:, 1], "xd": desired[:, 0], "yd": desired[:, 1]}
    write_run(tmp_path / "bare", {**recorded.robot.sidecar(), "name": "bare"}, columns)
    replay = Replay(read_run(tmp_path / "bare.csv"))
    frames = [replay.reset()] + [replay.step(np.ones(4)) for _ in range(12)]
    assert all(np.isnan(f.recorded_command).all() for f in frames)
    assert [f.recorded_desired is None for f in frames[4:11]] == [False] + [True] * 5 + [False]


def replay_session(recorded, tmp_path, script: dict, cycles: int) -> list:
    """A core on a replay of ``recorded``, its console taking control at cycle 2 and sending
    ``script[seq]`` at those cycles; the statuses it said."""
    args = build_parser().parse_args(["core", "--replay", str(recorded.path),
                                      "--record", str(tmp_path / "runs")])
    core, driver = _make_core(args)
    hub = MemoryBus.Hub()
    console = MemoryBus(hub)
    statuses = []
    console.subscribe("tdcr/status", lambda key, payload: statuses.append(decode(payload)))

    def on_state(key, payload):
        seq = decode(payload).seq
        if seq == 2:
            on_state.send = operator(console, token=True)
        if seq in script:
            on_state.send(script[seq])
    console.subscribe("tdcr/state", on_state)
    serve(core, driver, MemoryBus(hub), max_cycles=cycles, pace=False)
    return statuses


def test_emergency_stop_and_reset_on_a_replay_say_it_plays_on(recorded, tmp_path):
    statuses = replay_session(recorded, tmp_path, {3: EmergencyStop(), 6: Reset()}, 10)
    messages = [(s.mode, s.message) for s in statuses]
    assert (Mode.RELAXED, "emergency stop: replay of run.csv plays on (open loop)") in messages
    assert (Mode.IDLE, "reset done: replay of run.csv from its first frame") in messages


def test_a_replay_refuses_a_corrected_model_saying_why(recorded, tmp_path):
    from app.wire.messages import UseModel

    statuses = replay_session(recorded, tmp_path, {3: UseModel(
        name="corrected", effects={"tip_payload": 0.02})}, 8)
    assert "model refused: a replay plays its recorded frames" in [s.message for s in statuses]
    assert statuses[-1].model == "" and statuses[-1].open_loop
