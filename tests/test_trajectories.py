"""Tests for the reference trajectories (paper Sec. 3.1 Fig. 5, Sec. 3.4, Sec. 3.5).

Paths, timing (lead-in, cycles, D1-D3 periods), the FIR smoother (Biagiotti & Melchiorri 2012),
the operator jog, the workspace check and the file validation.
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path as FsPath

import numpy as np
import pytest

from control_core.config import ConfigError
from control_core.inverse_kinematics import WorkspaceError, inverse_kinematics, outside_workspace
from control_core.cycle import (APPROACH_BASE, HOLD_BASE, TABLE_BASE, Approach,
                                base_reference, live_reference)
from control_core.jog import Jog, jog_step
from control_core.paths import Arc, Line, Path
from control_core.robot import load_robot
from control_core.smoothing import SmoothTrajectory, mean_abs_deviation
from control_core.trajectories import PathTrajectory, Reference, check_workspace
from control_core.trajectory_files import load_trajectory

MM = 1e-3


@pytest.fixture(scope="module")
def circle() -> PathTrajectory:
    return load_trajectory("circle")


@pytest.fixture(scope="module")
def compound() -> PathTrajectory:
    return load_trajectory("compound")


@pytest.fixture(scope="module")
def smooth_circle() -> SmoothTrajectory:
    return load_trajectory("circle", smooth=True)


@pytest.fixture(scope="module")
def smooth_compound_fast() -> SmoothTrajectory:
    return load_trajectory("compound", smooth=True, period=6.0)


@pytest.fixture(scope="module")
def robots():
    return [load_robot("experiment"), load_robot("simulation")]


def _path_times(trajectory: PathTrajectory, n: int = 4001) -> np.ndarray:
    return np.linspace(trajectory.lead_in, trajectory.duration, n, endpoint=False)


def _away_from_jumps(trajectory, times: np.ndarray, gap: float) -> np.ndarray:
    jumps = np.array([t for t, _ in trajectory.velocity_jumps()])
    keep = np.all(np.abs(times[:, None] - jumps[None, :]) > gap, axis=1)
    return times[keep]


# --------------------------------------------------------------------------- bundled paths


def test_circle_radius_direction_and_speed_21_99_mm_s(circle: PathTrajectory) -> None:
    assert circle.speed == pytest.approx(21.99 * MM, abs=0.01 * MM)
    assert circle.path.length == pytest.approx(2 * math.pi * 70 * MM, rel=1e-12)
    P, V, _ = circle.sample_many(_path_times(circle))
    np.testing.assert_allclose(np.linalg.norm(P, axis=1), 70 * MM, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(V, axis=1), 21.99 * MM, atol=0.01 * MM)
    np.testing.assert_allclose(circle.sample(circle.lead_in).p, [70 * MM, 0.0], atol=1e-15)
    # Counter-clockwise: the angular momentum p x v is positive everywhere on the circle.
    assert np.all(P[:, 0] * V[:, 1] - P[:, 1] * V[:, 0] > 0.0)
    np.testing.assert_allclose(circle.sample(circle.lead_in + 5.0).p, [0.0, 70 * MM], atol=1e-12)


def test_compound_length_speed_shape_and_reach(compound: PathTrajectory) -> None:
    assert compound.path.length == pytest.approx(415.4 * MM, abs=1e-6)
    assert compound.speed == pytest.approx(20.77 * MM, abs=0.01 * MM)
    kinds = [type(segment) for segment in compound.path.segments]
    assert Arc in kinds and Line in kinds
    turns = [math.degrees(math.acos(np.clip(a @ b, -1, 1))) for _, a, b in compound.path.corners()]
    assert max(turns) > 120.0  # an angular element: a sharp corner
    assert compound.path.closure_gap() < 1e-9
    s = np.concatenate([np.linspace(0.0, compound.path.length, 20001), compound.path.breaks])
    radius = np.linalg.norm(compound.path.evaluate(s)[0], axis=1)
    assert np.max(radius) <= 80 * MM
    assert np.max(radius) == pytest.approx(70.677 * MM, abs=1e-3 * MM)  # the keel tip


def test_lead_in_is_a_straight_line_from_the_centre_at_constant_speed(circle, compound) -> None:
    for trajectory, lead_in, start in ((circle, 3.0, [70 * MM, 0.0]), (compound, 1.0, [20 * MM, 0.0])):
        assert trajectory.lead_in == lead_in
        t = np.linspace(0.0, lead_in, 301, endpoint=False)
        P, V, A = trajectory.sample_many(t)
        np.testing.assert_allclose(P, np.outer(t / lead_in, start), atol=1e-15)
        np.testing.assert_allclose(V, np.tile(np.array(start) / lead_in, (t.size, 1)), atol=1e-15)
        np.testing.assert_allclose(A, 0.0, atol=0.0)
        np.testing.assert_allclose(trajectory.sample(lead_in).p, start, atol=1e-15)
        before = trajectory.sample(-0.5)
        np.testing.assert_array_equal(np.concatenate([before.p, before.v, before.a]), 0.0)


def test_duration_periodicity_and_hold_after_the_end(circle, compound) -> None:
    for trajectory in (circle, compound):
        assert trajectory.cycles == 2
        assert trajectory.duration == pytest.approx(trajectory.lead_in + 2 * 20.0)
        t = np.linspace(trajectory.lead_in, trajectory.lead_in + 20.0, 997, endpoint=False)
        first, second = trajectory.sample_many(t), trajectory.sample_many(t + 20.0)
        for x, y in zip(first, second):
            np.testing.assert_allclose(x, y, atol=1e-12)
        end = trajectory.sample(trajectory.duration)
        late = trajectory.sample(trajectory.duration + 7.0)
        np.testing.assert_allclose(end.p, trajectory.path.start_point, atol=1e-12)
        np.testing.assert_array_equal(late.p, end.p)
        np.testing.assert_array_equal(np.concatenate([end.v, end.a, late.v, late.a]), 0.0)
        # Just before the end the reference still moves at the path speed.
        just_before = trajectory.sample(trajectory.duration - 1e-6)
        assert np.linalg.norm(just_before.v) == pytest.approx(trajectory.speed)


def test_velocity_matches_central_difference_of_position(circle, compound) -> None:
    h = 1e-5
    for trajectory in (circle, compound):
        t = _away_from_jumps(trajectory, np.linspace(-1.0, trajectory.duration + 1.0, 3001), 2 * h)
        P_plus, V_plus, _ = trajectory.sample_many(t + h)
        P_minus, V_minus, _ = trajectory.sample_many(t - h)
        _, V, A = trajectory.sample_many(t)
        np.testing.assert_allclose((P_plus - P_minus) / (2 * h), V, atol=1e-9)
        np.testing.assert_allclose((V_plus - V_minus) / (2 * h), A, atol=1e-7)


def test_acceleration_is_centripetal_on_arcs_and_zero_on_lines(circle, compound) -> None:
    P, V, A = circle.sample_many(_path_times(circle))
    np.testing.assert_allclose(A, -(circle.speed ** 2 / 0.07) * P / 0.07, atol=1e-15)
    assert np.linalg.norm(A[0]) == pytest.approx((21.99 * MM) ** 2 / (70 * MM), rel=1e-3)
    # Compound: first line (s in 0..40 mm), the arc about [0, 0] (s in 40..228.5 mm), the keel.
    V_c = compound.speed
    s = np.array([1.0, 20.0, 39.0, 50.0, 130.0, 220.0, 240.0, 300.0, 400.0]) * MM
    P, V, A = compound.sample_many(compound.lead_in + s / V_c)
    on_arc = (s > 40 * MM) & (s < 228.4 * MM)
    np.testing.assert_allclose(A[~on_arc], 0.0, atol=0.0)
    expected = -(V_c ** 2 / 0.06) * P[on_arc] / 0.06
    np.testing.assert_allclose(A[on_arc], expected, atol=1e-15)
    np.testing.assert_allclose(np.einsum("ij,ij->i", A, V), 0.0, atol=1e-16)  # a is normal


def test_velocity_jumps_are_the_papers_discontinuities(circle, compound) -> None:
    jumps = dict((round(t, 6), np.linalg.norm(dv)) for t, dv in circle.velocity_jumps())
    assert set(jumps) == {0.0, 3.0, 43.0}
    assert jumps[0.0] == pytest.approx(70 * MM / 3.0)
    assert jumps[3.0] == pytest.approx(math.hypot(70 * MM / 3.0, circle.speed))  # radial -> tangential
    assert jumps[43.0] == pytest.approx(circle.speed)
    for t, dv in compound.velocity_jumps():
        after = compound.sample_many([t + 1e-9])[1][0]
        before = compound.sample_many([t - 1e-9])[1][0]
        np.testing.assert_allclose(after - before, dv, atol=1e-9)
    for t in (0.0, compound.duration):  # left limits at the exact start and end instants
        dv = compound.sample_many([t])[1][0] - compound.sample_left([t])[1][0]
        assert np.linalg.norm(dv) == pytest.approx(np.linalg.norm(dict(
            compound.velocity_jumps())[t]), rel=1e-12)
    assert len(compound.velocity_jumps()) == 2 + 2 * 5  # lead-in start/end, 5 corners a pass


@pytest.mark.parametrize("period, factor", [(10.0, 2.0), (6.0, 20.0 / 6.0)])
def test_periods_of_exp_d2_d3_scale_the_speed_and_keep_the_lead_in(circle, compound, period,
                                                                    factor) -> None:
    for name, base in (("circle", circle), ("compound", compound)):
        fast = load_trajectory(name, period=period)
        assert fast.speed / base.speed == pytest.approx(factor, rel=1e-12)
        assert fast.lead_in == base.lead_in
        np.testing.assert_allclose(fast.lead_in_velocity, base.lead_in_velocity)
        assert fast.duration == pytest.approx(base.lead_in + 2 * period)
    assert load_trajectory("circle", period=6.0).speed == pytest.approx(73.30 * MM, abs=0.01 * MM)


def test_overrides_of_cycles_and_lead_in(circle) -> None:
    one = load_trajectory("circle", cycles=1, lead_in=5.0)
    assert one.duration == pytest.approx(5.0 + 20.0)
    assert np.linalg.norm(one.lead_in_velocity) == pytest.approx(70 * MM / 5.0)
    with pytest.raises(ValueError, match="period"):
        load_trajectory("circle", period=-1.0)
    with pytest.raises(ValueError, match="cycles"):
        load_trajectory("circle", cycles=0)


def test_reference_is_frozen_and_times_must_be_finite(circle) -> None:
    ref = circle.sample(10.0)
    assert isinstance(ref, Reference)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ref.p = np.zeros(2)  # type: ignore[misc]
    with pytest.raises(ValueError):
        ref.p[0] = 1.0
    with pytest.raises(ValueError, match="finite"):
        circle.sample(float("nan"))


# --------------------------------------------------------------------------- smoothing


def test_smoothing_makes_velocity_and_acceleration_continuous(circle, smooth_circle) -> None:
    t = np.arange(-0.5, smooth_circle.duration + 0.5, 1e-3)
    base_dv = np.max(np.linalg.norm(np.diff(circle.sample_many(t)[1], axis=0), axis=1))
    assert base_dv > 20 * MM  # the base jumps by ~22-32 mm/s between two 1 ms samples
    _, V, A = smooth_circle.sample_many(t)
    dv = np.max(np.linalg.norm(np.diff(V, axis=0), axis=1))
    da = np.max(np.linalg.norm(np.diff(A, axis=0), axis=1))
    assert dv <= 1e-3 * smooth_circle.acceleration_bound < 0.2 * MM
    assert da <= 1e-3 * smooth_circle.jerk_bound * 1.001
    assert smooth_circle.velocity_jumps() == []


def test_smoothed_jerk_stays_within_the_stated_bound(smooth_circle, smooth_compound_fast) -> None:
    for smooth in (smooth_circle, smooth_compound_fast):
        t = np.arange(0.0, smooth.duration, 1e-3)
        A = smooth.sample_many(t)[2]
        jerk = np.linalg.norm(np.diff(A, axis=0), axis=1) / 1e-3
        assert np.max(jerk) <= smooth.jerk_bound
        assert smooth.max_jerk <= smooth.jerk_bound
        assert smooth.max_jerk >= 0.7 * smooth.jerk_bound  # the bound is not vacuous
        assert np.max(jerk) == pytest.approx(smooth.max_jerk, rel=0.01)
        assert smooth.max_acceleration <= smooth.acceleration_bound
    # Circle at 20 s: the lead-in corner |dv| = 32.06 mm/s dominates: |dv| / (T1 T2) + 2 A / T1.
    dv = math.hypot(70 * MM / 3.0, 2 * math.pi * 70 * MM / 20.0)
    a_arc = (2 * math.pi * 70 * MM / 20.0) ** 2 / (70 * MM)
    assert smooth_circle.jerk_bound == pytest.approx(dv / (0.3 * 0.15) + 2 * a_arc / 0.3)


def test_smoothed_endpoints_duration_and_lag(circle, smooth_circle) -> None:
    assert smooth_circle.windows == (0.3, 0.15, 0.075)
    assert smooth_circle.duration == pytest.approx(circle.duration + 0.525)
    assert smooth_circle.delay == pytest.approx(0.2625)
    for t in (-1.0, 0.0):
        ref = smooth_circle.sample(t)
        np.testing.assert_allclose(ref.p, [0.0, 0.0], atol=1e-15)
        np.testing.assert_allclose(np.concatenate([ref.v, ref.a]), 0.0, atol=1e-15)
    end = smooth_circle.sample(smooth_circle.duration)
    np.testing.assert_allclose(end.p, [70 * MM, 0.0], atol=1e-15)
    near_end = smooth_circle.sample(smooth_circle.duration - 1e-4)
    np.testing.assert_allclose(near_end.p, [70 * MM, 0.0], atol=1e-9)
    assert np.linalg.norm(near_end.v) < 1e-6
    # Mid-run the smoothed reference is the base delayed by (T1 + T2 + T3) / 2 (on the circle
    # the averaging shrinks the radius by only ~0.03 mm).
    mid = smooth_circle.sample(13.0 + 0.2625).p
    np.testing.assert_allclose(mid, circle.sample(13.0).p, atol=0.05 * MM)


def test_smoothed_velocity_and_acceleration_are_derivatives(smooth_compound_fast) -> None:
    smooth = smooth_compound_fast
    h = 1e-4
    t = np.linspace(0.01, smooth.duration - 0.01, 4001)
    P_plus, V_plus, _ = smooth.sample_many(t + h)
    P_minus, V_minus, _ = smooth.sample_many(t - h)
    _, V, A = smooth.sample_many(t)
    np.testing.assert_allclose((P_plus - P_minus) / (2 * h), V, atol=5e-7)
    np.testing.assert_allclose((V_plus - V_minus) / (2 * h), A, atol=5e-5)


def test_smoothed_corner_cut_within_the_stated_bound(smooth_circle, smooth_compound_fast) -> None:
    for smooth in (smooth_circle, smooth_compound_fast):
        assert 0.1 * MM < smooth.max_deviation <= smooth.deviation_bound
        t = np.linspace(0.0, smooth.duration, 30001)
        distance = smooth.base.distance_to_path(smooth.sample_many(t)[0])
        assert np.max(distance) <= smooth.deviation_bound
        assert np.max(distance) == pytest.approx(smooth.max_deviation, rel=0.02)
    # The bound is V_max E|X - E X| for X the sum of the three window-uniforms.
    assert smooth_circle.deviation_bound == pytest.approx(70 * MM / 3.0 * mean_abs_deviation(
        (0.3, 0.15, 0.075)))


def test_mean_abs_deviation_formula_against_sampling() -> None:
    assert mean_abs_deviation((2.0, 1e-9, 1e-9)) == pytest.approx(0.5, rel=1e-6)  # E|U - T/2| = T/4
    assert mean_abs_deviation((1.0, 1.0, 1e-12)) == pytest.approx(1.0 / 3.0, rel=1e-9)  # triangle
    rng = np.random.default_rng(1)
    windows = (0.3, 0.15, 0.075)
    x = sum(rng.uniform(0.0, w, 400_000) for w in windows)
    assert mean_abs_deviation(windows) == pytest.approx(np.mean(np.abs(x - 0.2625)), rel=5e-3)


def test_smoothing_accuracy_against_a_ten_times_finer_grid(smooth_compound_fast) -> None:
    coarse = smooth_compound_fast
    fine = SmoothTrajectory(coarse.base, coarse.windows, max_step=1e-4)
    assert coarse.grid_step == pytest.approx(1e-3) and fine.grid_step == pytest.approx(1e-4)
    t = np.random.default_rng(2).uniform(0.0, coarse.duration, 20000)
    for x, y, tol in zip(coarse.sample_many(t), fine.sample_many(t), (1e-7, 5e-7, 5e-6)):
        assert np.max(np.abs(x - y)) < tol


def test_smoothing_rejects_bad_windows(circle) -> None:
    with pytest.raises(ValueError, match="T1 >= T2 >= T3"):
        SmoothTrajectory(circle, (0.1, 0.2, 0.05))
    with pytest.raises(ValueError, match="multiples"):
        SmoothTrajectory(circle, (0.3, 0.15, 0.07512345))
    with pytest.raises(ValueError, match="positive"):
        SmoothTrajectory(circle, (0.3, 0.15, 0.0))


# --------------------------------------------------------------------------- jog


def test_jog_clips_to_the_disc_and_reports_it() -> None:
    jog = Jog(max_offset_m=5 * MM, max_rate_m_s=10 * MM)
    inside = jog.set_target([3 * MM, -2 * MM])
    assert not inside.clipped
    np.testing.assert_allclose(inside.target, [3 * MM, -2 * MM])
    outside = jog.set_target([30 * MM, 40 * MM])
    assert outside.clipped
    np.testing.assert_allclose(outside.target, [3 * MM, 4 * MM], atol=1e-15)
    np.testing.assert_allclose(outside.requested, [30 * MM, 40 * MM])


def test_jog_is_rate_limited_bounded_and_reaches_its_target() -> None:
    jog = Jog(max_offset_m=5 * MM, max_rate_m_s=10 * MM)
    jog.set_target([0.0, 50 * MM])  # clipped to [0, 5 mm]
    dt, offsets, velocity = 1e-3, [], np.empty(2)
    for _ in range(600):
        jog_step(jog.state, jog.max_rate_m_s, dt, velocity)
        offset = jog.offset
        offsets.append(offset)
        assert np.linalg.norm(velocity) <= 10 * MM * (1 + 1e-12)
        assert np.linalg.norm(offset) <= 5 * MM * (1 + 1e-12)
    offsets = np.array(offsets)
    # 5 mm at 10 mm/s takes 0.5 s = 500 steps; then it holds.
    np.testing.assert_allclose(offsets[249], [0.0, 2.5 * MM], atol=1e-12)
    np.testing.assert_allclose(offsets[499:], np.tile([0.0, 5 * MM], (101, 1)), atol=1e-15)
    assert np.all(np.linalg.norm(np.diff(offsets, axis=0), axis=1) <= 10 * MM * dt * (1 + 1e-9))
    jog_step(jog.state, jog.max_rate_m_s, dt, velocity)
    np.testing.assert_array_equal(velocity, 0.0)


def test_the_live_reference_adds_the_jog_to_position_and_velocity_only(circle) -> None:
    jog = Jog(2 * MM, 4 * MM)
    jog.set_target([-2 * MM, 0.0])
    ref = circle.sample(8.0)
    table, velocity, out = np.array([[ref.p, ref.v, ref.a]]), np.empty(2), np.empty((3, 2))
    live_reference(TABLE_BASE, np.zeros(2), np.zeros(6), table, 0, jog.state, jog.max_rate_m_s,
                   0.1, velocity, out)
    np.testing.assert_allclose(velocity, [-4 * MM, 0.0])
    np.testing.assert_allclose(jog.offset, [-0.4 * MM, 0.0])
    np.testing.assert_allclose(out[0], ref.p + [-0.4 * MM, 0.0])
    np.testing.assert_allclose(out[1], ref.v + [-4 * MM, 0.0])
    np.testing.assert_array_equal(out[2], ref.a)
    live_reference(HOLD_BASE, np.array([1 * MM, 2 * MM]), np.zeros(6), table, 0, jog.state,
                   jog.max_rate_m_s, 0.1, velocity, out)  # the jog goes on from where it was
    np.testing.assert_allclose(out, [[0.2 * MM, 2 * MM], [-4 * MM, 0.0], [0.0, 0.0]])


def test_the_approach_is_a_smoothstep_at_the_peak_speed_asked() -> None:
    start, end, speed = np.array([1 * MM, 0.0]), np.array([4 * MM, 4 * MM]), 10 * MM
    approach = Approach(start, end, speed)
    assert approach.duration == pytest.approx(1.5 * 5 * MM / speed)  # peak 1.5 x the mean
    out, samples = np.empty((3, 2)), []
    for t in np.linspace(0.0, approach.duration * 1.2, 241):
        approach.elapsed = t
        base_reference(APPROACH_BASE, np.zeros(2), approach.state, np.zeros((1, 3, 2)), 0, out)
        samples.append(out.copy())
    samples = np.array(samples)
    np.testing.assert_allclose(samples[0], [start, [0.0, 0.0], 6 * (end - start) / 0.75 ** 2])
    np.testing.assert_allclose(samples[200:, 0], np.tile(end, (41, 1)), atol=1e-15)
    np.testing.assert_allclose(samples[200:, 1], 0.0, atol=1e-15)
    assert np.linalg.norm(samples[:, 1], axis=1).max() == pytest.approx(speed)
    # a straight line: every point on the segment from start to end
    along = (samples[:, 0] - start) @ (end - start) / np.sum((end - start) ** 2)
    np.testing.assert_allclose(samples[:, 0], start + np.outer(along, end - start), atol=1e-15)
    assert Approach(start, start, speed).duration == 0.5  # at least half a second


@pytest.mark.parametrize("bad", [[float("nan"), 0.0], [0.0, float("inf")]])
def test_jog_rejects_non_finite_targets(bad) -> None:
    jog = Jog(1 * MM, 1 * MM)
    with pytest.raises(ValueError, match="finite"):
        jog.set_target(bad)
    np.testing.assert_array_equal(jog.target, 0.0)


def test_jog_rejects_bad_limits() -> None:
    with pytest.raises(ValueError, match="max_offset_m"):
        Jog(0.0, 1.0)
    with pytest.raises(ValueError, match="max_rate_m_s"):
        Jog(1.0, float("inf"))


# --------------------------------------------------------------------------- workspace

CIRCLE_200 = """
[trajectory]
name = "big"
period = "20 s"
cycles = 1
lead_in = "3 s"

[path]
start = ["200 mm", "0 mm"]

[[path.segments]]
type = "arc"
center = [0, 0]
sweep = "360 deg"
"""


def _write(tmp_path: FsPath, text: str, name: str = "trajectory.toml") -> FsPath:
    file = tmp_path / name
    file.write_text(text)
    return file


def test_check_workspace_rejects_a_200_mm_circle(tmp_path, robots) -> None:
    file = _write(tmp_path, CIRCLE_200)
    big = load_trajectory(file)  # without a robot there is no check
    for robot in robots:
        with pytest.raises(WorkspaceError) as info:
            check_workspace(robot, big)
        message = str(info.value)
        match = re.search(r"at t = ([0-9.]+) s, p = \(([-0-9.]+), ([-0-9.]+)\) mm", message)
        assert match and robot.name in message
        t, x = float(match.group(1)), float(match.group(2))
        # The lead-in runs along +x at 200/3 mm/s: it leaves where x passes the reach on +x.
        assert 0.0 < t < 3.0 and x == pytest.approx(200.0 * t / 3.0, abs=0.01)
        with pytest.raises(WorkspaceError):
            load_trajectory(file, robot)


def test_bundled_trajectories_fit_both_robots(robots) -> None:
    for robot in robots:
        for name in ("circle", "compound"):
            load_trajectory(name, robot)  # raises WorkspaceError otherwise
            check_workspace(robot, load_trajectory(name, smooth=True, period=6.0), step_s=0.02)


def test_check_workspace_margin_for_a_jog(circle, robots) -> None:
    experiment = robots[0]
    check_workspace(experiment, circle, margin_m=10 * MM, step_s=0.05)
    with pytest.raises(WorkspaceError, match="grown by the margin 30.00 mm"):
        check_workspace(experiment, circle, margin_m=30 * MM, step_s=0.05)
    # at the axis (the lead-in's start) the margin is tried in eight directions
    with pytest.raises(WorkspaceError, match=r"at t = 0.000 s, p = \(0.00, 0.00\) mm grown by "
                                             r"the margin 200.00 mm to \(200.00, 0.00\) mm"):
        check_workspace(experiment, circle, margin_m=200 * MM, step_s=0.05)
    with pytest.raises(ValueError, match="margin_m"):
        check_workspace(experiment, circle, margin_m=-1.0)
    with pytest.raises(ValueError, match="step_s"):
        check_workspace(experiment, circle, step_s=0.0)


def test_the_vectorised_workspace_test_is_the_ik_s_own(robots) -> None:
    rng = np.random.default_rng(3)
    for robot in robots:
        points = rng.uniform(-0.15, 0.15, size=(2000, 2))
        outside = outside_workspace(robot, points)
        assert 0.1 < outside.mean() < 0.9  # both kinds are in the sample
        for point, out in zip(points, outside):
            try:
                inverse_kinematics(robot, point)
                raised = False
            except WorkspaceError:
                raised = True
            assert raised == out, point


# --------------------------------------------------------------------------- file validation

GOOD = """
[trajectory]
name = "test"
period = "20 s"
cycles = 2
lead_in = "1 s"

[path]
start = ["20 mm", "0 mm"]

[[path.segments]]
type = "line"
to = ["60 mm", "0 mm"]

[[path.segments]]
type = "arc"
center = ["0 mm", "0 mm"]
sweep = "360 deg"

[[path.segments]]
type = "line"
to = ["20 mm", "0 mm"]
"""


def test_the_good_file_loads(tmp_path) -> None:
    trajectory = load_trajectory(_write(tmp_path, GOOD))
    assert trajectory.path.length == pytest.approx(0.08 + 2 * math.pi * 0.06)
    assert trajectory.name == "test"


@pytest.mark.parametrize("old, new, key", [
    ('name = "test"', 'name = "test"\nspeed = 3', "trajectory.speed"),
    ('cycles = 2\n', '', "trajectory.cycles"),
    ('period = "20 s"', 'period = "20 mm"', "trajectory.period"),
    ('period = "20 s"', 'period = "-20 s"', "trajectory.period"),
    ('cycles = 2', 'cycles = 0', "trajectory.cycles"),
    ('cycles = 2', 'cycles = 1.5', "trajectory.cycles"),
    ('lead_in = "1 s"', 'lead_in = "-1 s"', "trajectory.lead_in"),
    ('lead_in = "1 s"', 'lead_in = "0 s"', "trajectory.lead_in"),
    ('lead_in = "1 s"', 'lead_in = "1 s"\nsmoothing = ["0.1 s", "0.2 s", "0.05 s"]',
     "trajectory.smoothing"),
    ('lead_in = "1 s"', 'lead_in = "1 s"\nsmooth = "yes"', "trajectory.smooth"),
    ('center = ["0 mm", "0 mm"]', 'center = ["60 mm", "0 mm"]', "path.segments[1].center"),
    ('sweep = "360 deg"', 'sweep = "0 deg"', "path.segments[1].sweep"),
    ('sweep = "360 deg"', 'sweep = "360 mm"', "path.segments[1].sweep"),
    ('to = ["60 mm", "0 mm"]', 'to = ["20 mm", "0 mm"]', "path.segments[0].to"),
    ('type = "line"\nto = ["60 mm"', 'type = "spline"\nto = ["60 mm"', "path.segments[0].type"),
    ('type = "line"\nto = ["60 mm", "0 mm"]', 'type = "line"\nto = ["60 mm", "0 mm"]\nsweep = 1',
     "path.segments[0].sweep"),
    ('start = ["20 mm", "0 mm"]', 'start = ["20 mm"]', "path.start"),
    ('start = ["20 mm", "0 mm"]', 'start = ["20 mm", "0 mm"]\nclosed = true', "path.closed"),
    ('[[path.segments]]\ntype = "line"\nto = ["20 mm", "0 mm"]', '', "path.segments"),
    ('[trajectory]', '[trajectories]', "trajectories"),
])
def test_config_errors_name_the_file_and_key(tmp_path, old, new, key) -> None:
    assert old in GOOD
    file = _write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(ConfigError) as info:
        load_trajectory(file)
    assert info.value.key == key
    assert str(file) in str(info.value) and key in str(info.value)


def test_zero_length_path_is_rejected(tmp_path) -> None:
    text = GOOD.split("[[path.segments]]")[0] + "segments = []\n"
    text = text.replace("cycles = 2", "cycles = 1")
    with pytest.raises(ConfigError, match="zero length") as info:
        load_trajectory(_write(tmp_path, text))
    assert info.value.key == "path.segments"


def test_missing_file_and_unknown_bundled_name() -> None:
    with pytest.raises(FileNotFoundError, match="circle"):
        load_trajectory("no-such-trajectory")


def test_path_geometry_validation() -> None:
    with pytest.raises(ValueError, match="zero radius"):
        Arc((0.01, 0.0), (0.01, 0.0), 1.0)
    with pytest.raises(ValueError, match="zero length"):
        Line((0.01, 0.0), (0.01, 0.0))
    with pytest.raises(ValueError, match="not at the end"):
        Path((0.0, 0.0), (Line((0.0, 0.0), (0.01, 0.0)), Line((0.02, 0.0), (0.03, 0.0))))
    open_path = Path.chain((0.01, 0.0), [("line", (0.02, 0.0))])
    with pytest.raises(ValueError, match="closed"):
        PathTrajectory(open_path, period=1.0, cycles=2, lead_in=1.0)
    clockwise = Path.chain((0.05, 0.0), [("arc", (0.0, 0.0), -math.pi / 2)])
    np.testing.assert_allclose(clockwise.end_point, [0.0, -0.05], atol=1e-15)
    # Clockwise: curvature negative, the acceleration still points at the centre.
    trajectory = PathTrajectory(clockwise, period=2.0, lead_in=1.0)
    ref = trajectory.sample(1.5)
    np.testing.assert_allclose(ref.a, -(trajectory.speed ** 2 / 0.05) * ref.p / 0.05, atol=1e-15)
