"""AFSMC-RA (control_core/rate_aware.py): the slope bound of W_hat, its projection, its rule."""

from dataclasses import replace

import numpy as np
import pytest

from control_core import load_controller, load_robot, make_controller
from control_core.dynamics import mass_matrix
from control_core.fuzzy import GaussianSets, _limit_steps, step_for_slope
from control_core.rate_aware import (held_cycle_map, lightest_mass, reversal_gain,
                                     stiffest_static, switching_slope_bound)

SETS = GaussianSets.uniform(-0.1, 0.1, 21, overlap=0.5)


def slope_of(theta_row: np.ndarray, sets: GaussianSets = SETS) -> float:
    """The largest |dW_hat/ds| of Eq. (20) with these centres, on a dense grid."""
    s = np.linspace(sets.centers[0], sets.centers[-1], 20001)
    w = np.array([theta_row @ sets.normalized(x) for x in s])
    return float(np.max(np.abs(np.gradient(w, s))))


def test_the_step_for_a_slope_bounds_the_slope_of_w_hat_everywhere():
    slope = 100.0  # N s/m
    step = step_for_slope(SETS, slope)
    rng = np.random.default_rng(0)
    # the steepest admissible centres (every step at the bound, one sign) and random ones
    steepest = np.cumsum(np.full(21, step))
    worst = max(slope_of(steepest), slope_of(-steepest))
    assert worst == pytest.approx(slope, rel=2e-3)  # reached, not only bounded
    for _ in range(5):
        row = np.cumsum(rng.uniform(-step, step, 21))
        assert slope_of(row) <= slope * (1 + 2e-3)
    # a step twice as large is twice as steep: the bound is not loose by construction
    assert slope_of(2 * steepest) == pytest.approx(2 * slope, rel=2e-3)


def test_the_projection_is_feasible_and_never_moves_away_from_an_admissible_theta():
    """Fejer monotone: for every theta* obeying the bounds, |P(theta) - theta*| <= |theta -
    theta*| (what keeps Appendix A's Lyapunov argument for the projected Eq. 19)."""
    rng = np.random.default_rng(1)
    step, bound = 0.7, 30.0
    for _ in range(200):
        row = rng.normal(0.0, 10.0, 21) * rng.choice([0.01, 1.0, 5.0])
        star = np.clip(np.cumsum(rng.uniform(-step, step, 21)) + rng.normal(0, 3), -bound, bound)
        assert np.all(np.abs(np.diff(star)) <= step)  # (the clip keeps steps admissible)
        projected = row.copy()
        assert _limit_steps(projected, step, bound, 1_000_000)
        assert np.all(np.abs(np.diff(projected)) <= step + 1e-12)
        assert np.all(np.abs(projected) <= bound)
        assert np.linalg.norm(projected - star) <= np.linalg.norm(row - star) + 1e-12
    admissible = np.cumsum(np.full(21, 0.5 * step))
    unchanged = admissible.copy()
    _limit_steps(unchanged, step, bound, 64)
    np.testing.assert_array_equal(unchanged, admissible)  # nothing to do: nothing done


def integrated_map(gain, mass, stiffness, gamma, dt):
    """The held-cycle map by integrating e'' = -(k/m)(e - e_k) + c numerically (scipy), column
    by column: an independent check of ``held_cycle_map``'s closed form."""
    from scipy.integrate import solve_ivp

    columns = []
    for e0, de0 in ((1.0, 0.0), (0.0, 1.0)):
        c = -gamma * de0 - gain / mass * (gamma * e0 + de0)
        solution = solve_ivp(lambda t, x: [x[1], -stiffness / mass * (x[0] - e0) + c],
                             (0.0, dt), [e0, de0], rtol=1e-12, atol=1e-14)
        columns.append(solution.y[:, -1])
    return np.column_stack(columns)


@pytest.mark.parametrize("stiffness", [0.0, 2000.0])
def test_the_held_cycle_map_is_the_loop_integrated(stiffness):
    np.testing.assert_allclose(held_cycle_map(60.0, 1.7, stiffness, 20.0, 1 / 60),
                               integrated_map(60.0, 1.7, stiffness, 20.0, 1 / 60), atol=1e-9)


def test_without_stiffness_the_reversal_gain_is_the_closed_form():
    """trace 2 - x - y - xy/2, determinant 1 - x - y + xy/2 (x = G dt / m, y = gamma dt): an
    eigenvalue crosses 0 at x = (1 - y) / (1 - y / 2)."""
    mass, gamma, dt = 1.7, 20.0, 1 / 60
    y = gamma * dt
    assert reversal_gain(mass, 0.0, gamma, dt) == pytest.approx(
        mass / dt * (1 - y) / (1 - y / 2), rel=1e-9)
    x = 0.4
    step = held_cycle_map(x * mass / dt, mass, 0.0, gamma, dt)
    assert np.trace(step) == pytest.approx(2 - x - y - x * y / 2)
    assert np.linalg.det(step) == pytest.approx(1 - x - y + x * y / 2)


@pytest.mark.parametrize("name", ["experiment", "simulation"])
def test_at_the_rule_s_keeps_its_sign_over_a_held_cycle_and_just_above_it_does_not(name):
    """The sampled loop, integrated (not the rule's own formula), for the lightest, stiffest
    direction: at G = S + K every eigenvalue of the cycle's map has Re >= 0; 10 % above, one
    is negative (s alternates from cycle to cycle)."""
    robot, params = load_robot(name), load_controller(name)
    mass, stiffness = lightest_mass(robot), stiffest_static(robot)
    gamma, dt = float(params.gamma.max()), 1 / params.rate
    gain = switching_slope_bound(robot, params) + params.K.max()
    at = np.linalg.eigvals(integrated_map(gain * (1 - 1e-6), mass, stiffness, gamma, dt))
    above = np.linalg.eigvals(integrated_map(gain * 1.1, mass, stiffness, gamma, dt))
    assert at.real.min() >= 0.0 and above.real.min() < 0.0
    # the ingredients: the stroke's lightest mass and stiffest static term
    stroke = robot.limits.stroke
    corners = [np.linalg.eigvalsh(mass_matrix(robot, np.array([a, b]))).min()
               for a in (-stroke, stroke) for b in (-stroke, stroke)]
    assert mass <= min(corners) + 1e-12
    assert stiffness >= robot.E * robot.I / (robot.L * robot.R ** 2)  # elastic, plus gravity
    with pytest.raises(ValueError, match="raise the rate or lower K"):
        switching_slope_bound(robot, replace(params, K=np.full(2, 10 * gain)))


@pytest.mark.parametrize("name", ["experiment", "simulation"])
def test_afsmc_ra_starts_as_the_bounded_sign_term_and_keeps_its_bound(name):
    robot, params = load_robot(name), load_controller(name)
    controller = make_controller("AFSMC-RA", robot, params, seed=3)
    fuzzy = controller.switching_fuzzy
    step = step_for_slope(fuzzy.sets, switching_slope_bound(robot, params))
    assert fuzzy.step == pytest.approx(step)
    assert np.all(np.abs(np.diff(fuzzy.theta, axis=1)) <= step + 1e-12)
    far = fuzzy.theta[:, [0, -1]]  # far from s = 0 the start is W sgn(s) plus the draw
    spread = max(abs(v) for v in params.fuzzy_s.initial) + 1e-12
    assert np.all(np.abs(far - np.outer(params.W, [-1.0, 1.0])) <= spread)
    # the paper's AFSMC has no slope bound and its own (random) start
    paper = make_controller("AFSMC", robot, params, seed=3).switching_fuzzy
    assert paper.step == np.inf and np.all(np.abs(paper.theta) <= spread)
    # the adaptive law keeps the bound however hard s drives it: here every step ends at the
    # bound, the slowest case for the cycle's sweeps, which still meet it to a part in 1e6
    rng = np.random.default_rng(2)
    for _ in range(300):
        s = rng.normal(0.0, 0.05, 2)
        fuzzy.adapt(s, fuzzy.basis(s), dt=1 / params.rate)
    assert np.abs(np.diff(fuzzy.theta, axis=1)).max() == pytest.approx(step, rel=1e-6)
