"""Kinematics (Eqs. 1-3), the theta = 0 limits, backbone sampling and inverse kinematics."""

from fractions import Fraction
from math import factorial

import numpy as np
import pytest

from control_core import (WorkspaceError, backbone, configuration, differential_ik,
                          inverse_kinematics, jacobian, jacobian_dot, load_robot, tip_position,
                          tip_position_3d, workspace_radius)
from control_core.kinematics import SERIES_BELOW, even_functions, tip_positions

ROBOTS = ["experiment", "simulation"]


@pytest.fixture(params=ROBOTS)
def robot(request):
    return load_robot(request.param)


def random_q(rng, count, max_mm=6.0):
    return rng.uniform(-max_mm, max_mm, size=(count, 2)) * 1e-3


def eq2_tip(robot, q):
    """Eq. (2) exactly as printed, with (phi, theta) from CONVENTIONS.md."""
    theta = np.hypot(*q) / robot.R
    phi = np.arctan2(-q[1], -q[0])
    radial = robot.H * np.sin(theta) + robot.L * (1 - np.cos(theta)) / theta
    height = robot.H * np.cos(theta) + robot.L * np.sin(theta) / theta
    return np.array([np.cos(phi) * radial, np.sin(phi) * radial, height])


def exact_series(w, shift, derivative):
    """d^k/dw^k of sum_j (-w)^j / (2j + shift)! in exact rational arithmetic (60 terms)."""
    w = Fraction(w)
    total = Fraction(0)
    for j in range(derivative, 60):
        falling = 1
        for i in range(derivative):
            falling *= j - i
        total += Fraction((-1) ** j * falling, factorial(2 * j + shift)) * w ** (j - derivative)
    return float(total)


@pytest.mark.parametrize("w", [0.0, 1e-8, 0.01, 0.2, SERIES_BELOW, 0.2500001, 0.4, 1.0, 2.5,
                               (np.pi / 2) ** 2, np.pi ** 2])
def test_even_functions_match_exact_series(w):
    S, S1, S2, C, C1, C2, Co, Co1, Co2 = even_functions(w)
    expected = [exact_series(w, 1, k) for k in range(3)] + [exact_series(w, 2, k) for k in range(3)]
    for value, exact in zip((S, S1, S2, C, C1, C2), expected):
        assert value == pytest.approx(exact, rel=2e-12, abs=1e-15)
    assert Co == pytest.approx(np.cos(np.sqrt(w)), rel=1e-14, abs=1e-15)
    assert Co1 == pytest.approx(-0.5 * exact_series(w, 1, 0), rel=1e-12)
    assert Co2 == pytest.approx(-0.5 * exact_series(w, 1, 1), rel=1e-11)


def test_tip_matches_eq2_as_printed(robot):
    rng = np.random.default_rng(0)
    for q in random_q(rng, 50):
        np.testing.assert_allclose(tip_position_3d(robot, q), eq2_tip(robot, q), atol=1e-15)
        np.testing.assert_allclose(tip_position(robot, q), eq2_tip(robot, q)[:2], atol=1e-15)


def test_bending_toward_a_shortened_tendon(robot):
    # tendon 1 (on +x) pulled in: q1 < 0, the arm bends toward +x
    x, y = tip_position(robot, np.array([-2e-3, 0.0]))
    assert x > 0.0 and y == pytest.approx(0.0, abs=1e-18)
    phi, theta = configuration(robot, np.array([0.0, -2e-3]))
    assert phi == pytest.approx(np.pi / 2) and theta == pytest.approx(0.2)


def test_straight_configuration_limits(robot):
    zero = np.zeros(2)
    np.testing.assert_allclose(tip_position_3d(robot, zero), [0.0, 0.0, robot.L + robot.H])
    assert configuration(robot, zero) == (0.0, 0.0)
    expected_jac = -(robot.L / 2 + robot.H) / robot.R * np.eye(2)
    np.testing.assert_allclose(jacobian(robot, zero), expected_jac, rtol=1e-15)
    np.testing.assert_allclose(jacobian_dot(robot, zero, np.array([0.01, -0.02])), 0.0, atol=1e-15)
    # continuity: the limit is approached smoothly from any direction
    for direction in ([1, 0], [0, -1], [0.6, 0.8]):
        q = 1e-10 * np.array(direction)
        np.testing.assert_allclose(jacobian(robot, q), expected_jac, rtol=1e-9, atol=1e-12)
        assert np.all(np.isfinite(tip_position_3d(robot, q)))


def finite_difference_jacobian(func, q, h=1e-7):
    columns = [(func(q + h * e) - func(q - h * e)) / (2 * h) for e in np.eye(2)]
    return np.column_stack(columns)


def test_jacobian_against_finite_differences(robot):
    rng = np.random.default_rng(1)
    points = list(random_q(rng, 20)) + [np.array([1e-6, -2e-6]), np.array([5e-3, 0.0])]
    for q in points:
        numeric = finite_difference_jacobian(lambda x: tip_position(robot, x), q)
        np.testing.assert_allclose(jacobian(robot, q), numeric, rtol=1e-6, atol=1e-8)


def test_jacobian_rate_against_finite_differences(robot):
    rng = np.random.default_rng(2)
    for q, dq in zip(random_q(rng, 10), rng.uniform(-0.02, 0.02, size=(10, 2))):
        h = 1e-6
        numeric = (jacobian(robot, q + h * dq) - jacobian(robot, q - h * dq)) / (2 * h)
        np.testing.assert_allclose(jacobian_dot(robot, q, dq), numeric, rtol=1e-5, atol=1e-8)


def test_backbone_is_the_arc_then_the_end_effector(robot):
    q = np.array([-4e-3, 2.5e-3])
    curve = backbone(robot, q, n_points=400, include_tip=True)
    arc, tip = curve[:-1], curve[-1]
    np.testing.assert_allclose(arc[0], 0.0, atol=1e-18)
    np.testing.assert_allclose(tip, tip_position_3d(robot, q), atol=1e-15)
    arc_length = np.sum(np.linalg.norm(np.diff(arc, axis=0), axis=1))
    assert arc_length == pytest.approx(robot.L, rel=1e-5)
    assert np.linalg.norm(tip - arc[-1]) == pytest.approx(robot.H, rel=1e-12)
    # the whole backbone lies in the bending plane spanned by z and -q
    normal = np.array([q[1], -q[0], 0.0])
    np.testing.assert_allclose(curve @ normal, 0.0, atol=1e-15)
    # constant curvature: every sampled point is at distance L/theta from the bending centre
    theta = np.hypot(*q) / robot.R
    centre = np.append(-q / np.hypot(*q) * robot.L / theta, 0.0)
    np.testing.assert_allclose(np.linalg.norm(arc - centre, axis=1), robot.L / theta, rtol=1e-12)


def test_backbone_straight_and_point_count(robot):
    curve = backbone(robot, np.zeros(2), n_points=5, include_tip=False)
    np.testing.assert_allclose(curve[:, 2], np.linspace(0, robot.L, 5))
    with pytest.raises(ValueError, match="n_points"):
        backbone(robot, np.zeros(2), n_points=1)


def test_inverse_kinematics_round_trip(robot):
    rng = np.random.default_rng(3)
    for q in random_q(rng, 50):
        p = tip_position(robot, q)
        q_back = inverse_kinematics(robot, p)
        np.testing.assert_allclose(q_back, q, atol=1e-13)
        np.testing.assert_allclose(tip_position(robot, q_back), p, atol=1e-14)
    np.testing.assert_array_equal(inverse_kinematics(robot, np.zeros(2)), 0.0)
    tiny = np.array([1e-12, -3e-12])
    np.testing.assert_allclose(tip_position(robot, inverse_kinematics(robot, tiny)), tiny,
                               rtol=1e-9)


def test_inverse_kinematics_outside_workspace(robot):
    edge = workspace_radius(robot, 0.3)
    inside = 0.999 * edge * np.array([np.cos(0.3), np.sin(0.3)])
    np.testing.assert_allclose(tip_position(robot, inverse_kinematics(robot, inside)), inside,
                               atol=1e-14)
    with pytest.raises(WorkspaceError, match="outside the workspace"):
        inverse_kinematics(robot, 1.01 * edge * np.array([np.cos(0.3), np.sin(0.3)]))
    with pytest.raises(ValueError, match="finite"):
        inverse_kinematics(robot, np.array([np.nan, 0.0]))


def test_workspace_radius_honours_stroke_and_bend(robot):
    # along an axis a single pair carries the whole bend: the stroke limits theta
    theta_axis = robot.limits.stroke / robot.R
    q_axis = np.array([-robot.limits.stroke, 0.0])
    if theta_axis < robot.limits.bend:
        assert workspace_radius(robot, 0.0) == pytest.approx(tip_position(robot, q_axis)[0])
    # the diagonal shares it between both pairs: it reaches further, up to the bend limit
    assert workspace_radius(robot, np.pi / 4) >= workspace_radius(robot, 0.0)


def test_differential_ik_inverts_the_jacobian(robot):
    q = np.array([-3e-3, 1e-3])
    dp = np.array([0.02, -0.01])
    dq = differential_ik(robot, q, dp)
    np.testing.assert_allclose(jacobian(robot, q) @ dq, dp, rtol=1e-12)


def test_tendons_through_the_disks_have_the_lengths_q_says():
    """The drawing's geometry agrees with CONVENTIONS.md: tendon i's length is L + q_i
    (tendon i+2: L - q_i), each disk is normal to the backbone and centred on it."""
    from control_core.kinematics import disk_frames, tendon_paths

    robot = load_robot("experiment")
    q = np.array([-4e-3, 1.5e-3])
    paths = tendon_paths(robot, q, 400)
    lengths = np.linalg.norm(np.diff(paths, axis=1), axis=2).sum(axis=1)
    np.testing.assert_allclose(lengths - robot.L, [q[0], q[1], -q[0], -q[1]], atol=2e-6)
    centres, rotations = disk_frames(robot, q, 400)
    np.testing.assert_allclose(centres, backbone(robot, q, 400, include_tip=False), atol=1e-12)
    tangents = np.gradient(centres, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    np.testing.assert_allclose(rotations[5:-5, :, 2], tangents[5:-5], atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(paths - centres, axis=2), robot.R, rtol=1e-12)
    straight = tendon_paths(robot, np.zeros(2), 5)
    np.testing.assert_allclose(straight[0, :, :2], [[robot.R, 0.0]] * 5, atol=1e-15)


def test_the_tips_of_many_rows_are_each_row_s_tip():
    """``tip_positions`` (one compiled call, the residuals' hot path) is ``tip_position`` row by
    row, to the last bit, the straight arm and the series branch near it included."""
    robot = load_robot("experiment")
    q = np.random.default_rng(7).uniform(-5e-3, 5e-3, (200, 2))
    q[0], q[1] = 0.0, 1e-9
    np.testing.assert_array_equal(tip_positions(robot, q),
                                  np.array([tip_position(robot, row) for row in q]))
