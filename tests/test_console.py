"""The console's page from what arrives on the bus (no browser: the viser handles' data)."""

import re
import time

import numpy as np
import pytest

from app.wire.bus import MemoryBus
from app.console.console import Console
from app.wire.messages import Load, Mode, State, Status, encode, keys
from control_core import load_robot
from control_core.kinematics import tip_position
from processes import free_port

ROBOT = load_robot("experiment")
NAMES = keys()


@pytest.fixture
def page():
    """A console on an in-process bus, as a live core would find it: (console, bus)."""
    bus = MemoryBus()
    console = Console(ROBOT, bus, port=free_port())
    bus.declare_alive(NAMES["alive_core"] + "/1")
    try:
        yield console, bus
    finally:
        console.close()


def pair(values) -> tuple[float, float]:
    """The protocol takes Python floats."""
    return tuple(float(v) for v in values)


def until(condition, what: str, timeout: float = 5.0) -> None:
    """Wait for the redraw loop (20 Hz) to show ``condition``."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"the console did not show {what}"
        time.sleep(0.02)


def states(q, desired, tips, t0=0.0):
    """One state per tip (None: no tracker sample), all at ``q`` with reference ``desired``."""
    return [State(seq=k, t=t0 + k / 60, q=pair(q), tip=None if tip is None else pair(tip),
                  tip_desired=None if desired is None else pair(desired))
            for k, tip in enumerate(tips)]


def test_without_a_tracker_the_error_plot_shows_the_model_tip_and_no_nan(page):
    """uPlot draws nothing at all if a value is NaN: a rig without a tracker had no plot."""
    console, bus = page
    q = np.array([-2e-3, 1e-3])
    desired = tip_position(ROBOT, q) + [3e-3, -4e-3]  # 5 mm from the model's tip
    for state in states(q, desired, [None] * 4) + states(q, None, [None], t0=1.0):
        bus.publish(NAMES["state"], encode(state))  # the last: no reference (RELAXED, say)
    until(lambda: len(console.error_plot.data[0]) == 4, "the rows with a reference")
    t, hidden, from_model = console.error_plot.data
    assert np.all(np.isfinite(np.concatenate(console.error_plot.data)))
    assert from_model == pytest.approx([5.0] * 4)
    assert console.error_plot.series[1]["show"] is False  # no tracker: its series is hidden
    assert console.tip.visible is False  # and so is the tracked tip's marker


def test_with_a_tracker_its_error_is_held_between_samples(page):
    console, bus = page
    q = np.array([-2e-3, 1e-3])
    desired = tip_position(ROBOT, q) + [3e-3, -4e-3]
    tips = [None, desired + [1e-3, 0.0], None, None, desired + [2e-3, 0.0], None]
    for state in states(q, desired, tips):
        bus.publish(NAMES["state"], encode(state))
    until(lambda: len(console.error_plot.data[0]) == 6, "six states")
    t, tracked, from_model = console.error_plot.data
    assert tracked == pytest.approx([1.0, 1.0, 1.0, 1.0, 2.0, 2.0])  # held, back to the first
    assert from_model == pytest.approx([5.0] * 6)
    assert console.error_plot.series[1].get("show", True) is not False
    assert console.tip.visible is True


def test_the_status_says_when_no_state_has_come_for_a_while(page):
    console, bus = page

    def text() -> str:
        return console.status_text.content
    bus.publish(NAMES["status"], encode(Status(message="resetting rig: held straight")))
    bus.publish(NAMES["state"], encode(State()))
    until(lambda: "resetting rig" in text(), "the status")
    assert "no state" not in text()  # fresh
    until(lambda: "no state for" in text(), "the stale notice")  # nothing came (a rig's hold)
    assert "the arm shown is the last one seen" in text()
    bus.publish(NAMES["state"], encode(State(seq=1, t=1 / 60)))
    until(lambda: "no state for" not in text(), "the notice gone with a new state")


def test_every_console_says_the_cores_own_stall(page):
    console, bus = page
    bus.publish(NAMES["status"], encode(Status(mode=Mode.HOLD, operator="op", stall=(2.97, 41.5),
                                               message="holding")))
    until(lambda: "stalled for 2.97 s" in console.status_text.content, "the stall")
    assert "at t = 41.5 s (the core's own, not a console's)" in console.status_text.content


def test_the_status_shows_the_run_time_of_a_running_state(page):
    console, bus = page
    bus.publish(NAMES["status"], encode(Status(message="running circle with AFSMC for 43.0 s")))
    bus.publish(NAMES["state"], encode(State(t=130.0, run_time=12.34)))
    until(lambda: "run time 12.3 s" in console.status_text.content, "the run time")


def test_the_period_hint_gives_each_paths_own_lead_in(page):
    from control_core.trajectory_files import read_trajectory_spec
    console, _ = page
    for name in ("circle", "compound"):  # each its own (the hint once said 3 s for both)
        assert f"{name} {read_trajectory_spec(name).lead_in:g} s" in console.period.hint


def test_the_tracker_series_hides_again_and_a_reset_clears_the_tracked_tip(page):
    console, bus = page
    q = np.array([-2e-3, 1e-3])
    desired = tip_position(ROBOT, q)
    for state in states(q, desired, [desired + [1e-3, 0.0], None]):
        bus.publish(NAMES["state"], encode(state))
    # the whole redraw seen: the marker, the trail and the tracked series shown (a redraw sets
    # the series after the marker: waiting on the marker alone left the series of the redraw
    # before, hidden, and the check below passed on it before the reset was drawn)
    until(lambda: console.tip.visible and console.trail.visible
          and console.error_plot.series[1].get("show", True) is not False, "the tracked tip")
    for state in states(q, desired, [None, None], t0=-1.0):  # t falls back: the core was reset
        bus.publish(NAMES["state"], encode(state))
    until(lambda: console.error_plot.series[1].get("show", True) is False, "the hidden series")
    assert not console.tip.visible and not console.trail.visible


def test_without_a_reference_in_the_window_the_error_plot_says_so(page):
    console, bus = page
    for state in states(np.zeros(2), None, [None, None, None]):  # RELAXED: no reference
        bus.publish(NAMES["state"], encode(state))
    until(lambda: console.error_plot.title == "tracking error (mm): no reference now",
          "the title")
    for state in states(np.zeros(2), np.zeros(2), [None, None], t0=1.0):
        bus.publish(NAMES["state"], encode(state))
    until(lambda: console.error_plot.title == "tracking error (mm)", "the title back")


def insides(k: int, t0: float = 0.0, truth=(0.05, -0.05)) -> State:
    """A state whose controller terms move with k."""
    return State(seq=k, t=t0 + k / 60, q=(-1e-3, 0.0), tip_desired=(0.01, 0.0),
                 force=(-1.0 - k, 0.5), switching=(0.1 * k, -0.1), f_hat=(0.01 * k, 0.02),
                 s=(1e-3 * k, -2e-3), true_friction=truth, integral=(1e-5 * k, -3e-3))


def test_the_controllers_insides_are_plotted_over_the_chosen_window(page):
    console, bus = page
    for k in range(120):  # 2 s at 60 Hz
        bus.publish(NAMES["state"], encode(insides(k)))
    # (every plot: the redraw thread sets them one after another)
    insides_plots = (console.force_plot, console.switching_plot, console.sliding_plot,
                     console.integral_plot)
    until(lambda: all(len(plot.data[0]) == 120 for plot in
                      (*insides_plots, console.friction_plot)), "two seconds of states")
    t, z1, z2 = console.integral_plot.data  # AFSMC-RA's outer-loop integral, in mm
    assert z1 == pytest.approx([0.01 * k for k in range(120)]) and set(z2) == {-3.0}
    t, w1, w2 = console.switching_plot.data
    assert w1 == pytest.approx([0.1 * k for k in range(120)]) and set(w2) == {-0.1}
    assert console.force_plot.data[1] == pytest.approx([-1.0 - k for k in range(120)])
    assert console.sliding_plot.data[1] == pytest.approx([1.0 * k for k in range(120)])  # mm/s
    t, f1, f2, true1, true2 = console.friction_plot.data  # the simulator's truth beside
    assert f1[-1] == pytest.approx(1.19) and set(true1) == {0.05} and set(true2) == {-0.05}
    assert [s.get("dash") for s in console.friction_plot.series[3:]] == [(6.0, 4.0)] * 2
    console.window.value = 2.0  # the operator narrows every plot to the last 1 s ... 2 s
    for k in range(120, 240):
        bus.publish(NAMES["state"], encode(insides(k)))
    until(lambda: all(plot.data[0][-1] == 239 / 60 for plot in
                      (*insides_plots, console.friction_plot)), "the last state")
    for plot in (console.force_plot, console.switching_plot, console.friction_plot,
                 console.tension_plot, console.error_plot):
        assert plot.data[0][0] >= 239 / 60 - 2.0 - 1e-9 and plot.data[0][-1] == 239 / 60


def test_without_a_simulators_truth_the_friction_plot_has_no_nan(page):
    console, bus = page
    for k in range(10):
        bus.publish(NAMES["state"], encode(insides(k, truth=None)))  # a rig
    until(lambda: len(console.friction_plot.data[0]) == 10, "the estimate")
    assert len(console.friction_plot.data) == 3  # t, f_hat1, f_hat2: no NaN series
    assert np.all(np.isfinite(np.concatenate(console.friction_plot.data)))


def test_a_long_window_at_a_high_rate_sends_a_bounded_number_of_points(page):
    from app.console.console import PLOT_POINTS
    console, bus = page
    console.window.value = 60.0
    for k in range(3000):  # 3 s at 1 kHz
        bus.publish(NAMES["state"], encode(State(seq=k, t=k / 1000, tip_desired=(0.0, 0.0),
                                                 switching=(float(k), 0.0))))
    until(lambda: console.switching_plot.data[0][-1] >= 2.99, "the last states")
    assert len(console.switching_plot.data[0]) <= PLOT_POINTS
    assert console.switching_plot.data[1][0] == 0.0  # the window's start is still in it


def test_the_tendons_are_drawn_through_the_disks_coloured_by_tension(page):
    from app.console.console import DISKS, SLACK, TAUT, TENSION_RED
    from control_core.kinematics import tendon_paths

    console, bus = page
    q = (-3e-3, 1e-3)
    tensions = (TENSION_RED, 0.0, 7.5, float("nan"))
    bus.publish(NAMES["state"], encode(State(q=q, tensions=tensions)))
    until(lambda: np.abs(console.tendons.points).max() > 0 and
          console.tendons.colors[0, 0].tolist() == TAUT.tolist(), "the tendons")
    paths = tendon_paths(ROBOT, np.array(q), DISKS)
    np.testing.assert_allclose(console.tendons.points[0, 0], paths[0, 0], atol=1e-6)
    per_tendon = console.tendons.colors.reshape(4, DISKS - 1, 2, 3)[:, 0, 0]
    np.testing.assert_array_equal(per_tendon[1], SLACK.astype(np.uint8))  # slack: grey
    np.testing.assert_array_equal(per_tendon[3], SLACK.astype(np.uint8))  # no reading: grey
    np.testing.assert_array_equal(per_tendon[2], ((SLACK + TAUT) / 2).astype(np.uint8))
    assert len(console.disks.batched_positions) == DISKS


def test_a_plant_s_own_backbone_is_drawn_instead_of_the_cc_curve(page):
    """A state that carries the plant's disk frames (the MuJoCo plant) is drawn as they are:
    the arm through its disks and tip, as many disks as it has, the tendons through them."""
    from app.console.console import SLACK

    console, bus = page
    poses = [(0.001 * k, -0.002 * k, 0.015 * k, 1.0, 0.0, 0.0, 0.0) for k in range(11)]
    poses.append((0.012, -0.025, 0.2, 1.0, 0.0, 0.0, 0.0))  # the tip
    q = (-3e-3, 1e-3)  # a CC curve that would look otherwise
    bus.publish(NAMES["state"], encode(State(q=q, tensions=(0.0,) * 4, backbone=tuple(poses))))
    until(lambda: len(console.disks.batched_positions) == 11, "the plant's 11 disks")
    np.testing.assert_allclose(console.arm.points, np.array(poses)[:, :3], atol=1e-6)
    np.testing.assert_allclose(console.disks.batched_positions, np.array(poses)[:-1, :3],
                               atol=1e-6)
    # tendon 1 on the disks' own +x at radius R, grey when slack
    assert console.tendons.points.shape == (4 * 10, 2, 3)
    np.testing.assert_allclose(console.tendons.points[0, 0], [ROBOT.R, 0.0, 0.0], atol=1e-6)
    np.testing.assert_array_equal(console.tendons.colors[0, 0], SLACK.astype(np.uint8))


def test_disk_quaternions_become_the_rotations_they_stand_for():
    import viser.transforms as tf

    from app.console.console import _quaternions, _rotations

    rng = np.random.default_rng(1)
    wxyzs = rng.standard_normal((5, 4))
    wxyzs /= np.linalg.norm(wxyzs, axis=1, keepdims=True)
    expected = np.array([tf.SO3(w).as_matrix() for w in wxyzs])
    np.testing.assert_allclose(_rotations(wxyzs), expected, atol=1e-12)
    np.testing.assert_allclose(_rotations(_quaternions(expected)), expected, atol=1e-12)


def enabled(console) -> dict[str, bool]:
    """Which of the page's controls an operator can press."""
    controls = {"take": console.take_button, "release": console.release_button,
                "start": console.start_button, "stop": console.stop_button,
                "jog": console.jog_button, "reset": console.reset_button,
                "load": console.apply_load, "controller": console.controller}
    return {name: not control.disabled for name, control in controls.items()}


@pytest.mark.parametrize("mode, allowed", [
    (Mode.IDLE, {"start", "jog"}), (Mode.HOLD, {"start", "jog"}),
    (Mode.APPROACH, {"stop", "jog"}), (Mode.RUNNING, {"stop", "jog"}),
    (Mode.RELAXED, {"reset"}), (Mode.FAULT, {"reset"})])
def test_in_control_only_what_the_mode_takes_is_enabled(page, mode, allowed):
    """What the core would refuse in a mode is disabled (the core's own rules,
    app.live.core); Apply load only where the driver has a load to switch."""
    console, bus = page
    bus.publish(NAMES["status"], encode(Status(mode=mode, operator=console.id, load=Load())))
    expected = {name: name in allowed | {"release", "load"} for name in enabled(console)}
    expected["controller"] = "start" in allowed  # a Start's settings go with it
    until(lambda: enabled(console) == expected, f"the controls of {mode.value}")
    bus.publish(NAMES["status"], encode(Status(mode=mode, operator=console.id, load=None)))
    until(lambda: not enabled(console)["load"], "no load to apply on a rig")


def test_on_a_replay_only_what_a_replay_takes_is_enabled(page):
    console, bus = page
    bus.publish(NAMES["status"], encode(Status(mode=Mode.IDLE, operator=console.id,
                                               open_loop=True)))
    until(lambda: enabled(console)["release"], "this station in control")
    shown = enabled(console)
    assert not any(shown[k] for k in ("start", "stop", "jog", "load")), shown
    bus.publish(NAMES["status"], encode(Status(mode=Mode.RELAXED, operator=console.id,
                                               open_loop=True)))
    until(lambda: enabled(console)["reset"], "a reset after an emergency stop")


def test_a_watcher_and_a_console_without_a_core_have_their_controls_off(page):
    console, bus = page
    bus.publish(NAMES["status"], encode(Status(mode=Mode.IDLE, operator="alice@ws1",
                                               load=Load())))
    until(lambda: "station `alice@ws1` is in control" in console.control_text.content,
          "who is in control")
    assert f"this station: `{console.id}`" in console.control_text.content
    assert enabled(console) == {"take": True, **{k: False for k in enabled(console) if k != "take"}}
    bus.publish(NAMES["status"], encode(Status(mode=Mode.IDLE, operator=console.id)))
    until(lambda: console.control_text.content.startswith("**you are in control**"),
          "this station in control")
    lonely = Console(ROBOT, MemoryBus(), port=free_port())  # no core on its bus
    try:
        lonely.starting = "the control core is starting: loading the control kernels"
        until(lambda: "loading the control kernels" in lonely.status_text.content,
              "what the core is doing")
        assert "the controls are off until it is on the bus" in lonely.status_text.content
        assert not any(enabled(lonely).values())  # Take control too
        lonely.starting = None
        until(lambda: "not connected" in lonely.status_text.content, "no core")
    finally:
        lonely.close()


def test_a_station_is_named_user_at_host_and_a_taken_name_is_refused():
    import getpass
    import socket

    bus = MemoryBus()
    first = Console(ROBOT, bus, port=free_port())
    try:
        assert first.id == f"{getpass.getuser()}@{socket.gethostname()}"[:60]
        second = Console(ROBOT, MemoryBus(bus.hub), port=free_port())  # same user, same host
        try:
            assert second.id == first.id + "-2"
        finally:
            second.close()
        MemoryBus(bus.hub).declare_alive(NAMES["alive_console"] + "/bench-3")
        with pytest.raises(ValueError, match="a console named 'bench-3' is on the bus already"):
            Console(ROBOT, MemoryBus(bus.hub), port=free_port(), name="bench-3")
        with pytest.raises(ValueError, match="a station name is 1-64 letters"):
            Console(ROBOT, MemoryBus(bus.hub), port=free_port(), name="bench 3*")
    finally:
        first.close()


def test_the_message_is_time_stamped_and_ages(page):
    """A new viewer is not greeted by an old refusal as if it were news."""
    console, bus = page
    bus.publish(NAMES["status"], encode(Status(message="reset refused in idle",
                                               message_age=2.0)))
    until(lambda: "reset refused in idle" in console.status_text.content, "the message")
    stamp = time.strftime("%H:%M:%S", time.localtime(time.time() - 2.0))
    assert re.search(r"\d\d:\d\d:\d\d: reset refused in idle",
                     console.status_text.content), console.status_text.content
    assert stamp[:5] in console.status_text.content
    bus.publish(NAMES["status"], encode(Status(message="reset refused in idle",
                                               message_age=600.0)))
    until(lambda: "*last message, " in console.status_text.content, "the message aged")
    assert "(10 min ago): reset refused in idle*" in console.status_text.content


def test_the_load_in_force_is_shown_in_the_page_and_the_status(page):
    console, bus = page
    bus.publish(NAMES["status"], encode(Status(load=Load(grams=50.0, mode="pulley"))))
    until(lambda: console.load_text.content == "in force: **50 g (pulley)**", "the load")
    assert "tip load: **50 g (pulley)**" in console.status_text.content
    bus.publish(NAMES["status"], encode(Status(load=Load())))
    until(lambda: console.load_text.content == "in force: **no load**", "no load")


def test_plots_show_their_latest_values_against_the_run_s_time(page):
    """A legend that reads "--" until hovered says nothing: each plot's latest values are in
    the line below it, and while a run is on its x axis is the run's time."""
    console, bus = page
    for k in range(30):
        bus.publish(NAMES["state"], encode(State(
            seq=k, t=100.0 + k / 60, tip_desired=(0.0, 0.0), run_time=k / 60 - 0.25,
            tensions=(1.0, 2.5, 3.0, 4.0), force=(0.5, -0.25))))
    until(lambda: "T2 2.5" in console.tension_latest.content, "the latest tensions")
    assert console.tension_latest.content == ("run time 0.2 s: T1 1, T2 2.5, T3 3, T4 4 N")
    assert console.force_latest.content.endswith("F_d1 0.5, F_d2 -0.25 N")
    t = console.tension_plot.data[0]
    assert t[0] == pytest.approx(-0.25) and t[-1] == pytest.approx(29 / 60 - 0.25)
    for plot in (console.error_plot, console.tension_plot, console.force_plot,
                 console.switching_plot, console.friction_plot, console.sliding_plot):
        assert plot.legend == {"live": False}  # (its values: "--" until hovered)
        assert plot.padding[0] > 0  # room above the top y label (it was clipped)
    bus.publish(NAMES["state"], encode(State(seq=40, t=101.0, tip_desired=(0.0, 0.0))))
    until(lambda: "since the core started" in console.tension_latest.content, "the core's t")


def test_the_simulators_friction_is_not_drawn_in_f_hats_colours(page):
    from app.console.console import _friction_series

    series = _friction_series(True)
    estimates = {s["stroke"] for s in series if s["label"].startswith("f_hat")}
    truths = {s["stroke"] for s in series if s["label"].startswith("true f")}
    assert len(estimates) == len(truths) == 2 and not estimates & truths


def test_the_first_camera_looks_across_the_arm_not_along_it(page):
    """Seen along its axis the straight arm was a stub inside its disks: the initial camera
    looks at the arm's middle from well off its axis, far enough back to frame it."""
    console, _ = page
    camera = console.server.initial_camera
    view = np.asarray(camera.look_at) - np.asarray(camera.position)
    length = ROBOT.L + ROBOT.H
    off_axis = np.degrees(np.arccos(abs(view[2]) / np.linalg.norm(view)))
    assert off_axis > 45.0
    assert np.linalg.norm(view) > 2.0 * length
    assert view[1] < 0.0 and abs(view[0]) > 0.3 * np.linalg.norm(view)  # above, aside: 3/4


def test_the_y_labels_have_room_for_a_signed_decimal(page):
    """uPlot's default 50 px cut the sign off "-0.025" (the switching term at rest)."""
    from app.console.console import Y_LABELS

    console, _ = page
    for plot in (console.error_plot, console.tension_plot, console.force_plot,
                 console.switching_plot, console.friction_plot, console.sliding_plot):
        assert plot.axes[1]["size"] == Y_LABELS > 50


def test_a_flat_plot_keeps_a_y_range_of_its_own(page):
    """A controller off (RELAXED) plots zeros: uPlot's own range for flat data was a single
    "0" tick (or 0-100 N); each plot keeps at least a span of its own, soft (data beyond it
    widen it)."""
    console, _ = page
    for plot in (console.error_plot, console.tension_plot, console.force_plot,
                 console.switching_plot, console.friction_plot, console.sliding_plot):
        limits = plot.scales["y"]["range"]
        assert limits["min"]["soft"] < limits["max"]["soft"]
        assert limits["min"]["mode"] == limits["max"]["mode"] == 1  # (kept while data fit)
