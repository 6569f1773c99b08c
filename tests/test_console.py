"""The console's page from what arrives on the bus (no browser: the viser handles' data)."""

import time

import numpy as np
import pytest

from app.wire.bus import MemoryBus
from app.console.console import Console
from app.wire.messages import State, Status, encode, keys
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
