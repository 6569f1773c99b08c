"""Fuzzy systems (Eqs. 13-20): membership, basis, adaptive laws."""

import itertools

import numpy as np
import pytest

from control_core.fuzzy import FuzzyFriction, FuzzySwitching, GaussianSets, product_basis


def test_gaussian_membership_eq14():
    sets = GaussianSets.uniform(-6e-3, 6e-3, 5, overlap=0.5)
    np.testing.assert_allclose(sets.centers, [-6e-3, -3e-3, 0.0, 3e-3, 6e-3])
    mu = sets.memberships(3e-3)
    assert mu[3] == pytest.approx(1.0)
    # neighbouring sets cross at the requested overlap, half-way between centres
    mid = sets.memberships(1.5e-3)
    assert mid[2] == pytest.approx(0.5) and mid[3] == pytest.approx(0.5)
    x = 1e-3
    np.testing.assert_allclose(mu := sets.memberships(x),
                               np.exp(-(x - sets.centers) ** 2 / (2 * sets.widths ** 2)))
    np.testing.assert_allclose(sets.normalized(x), mu / mu.sum(), rtol=1e-14)


def test_bad_sets_are_rejected():
    with pytest.raises(ValueError, match="at least 2"):
        GaussianSets.uniform(0, 1, 1)
    with pytest.raises(ValueError, match="hi > lo"):
        GaussianSets.uniform(1, 0, 3)
    with pytest.raises(ValueError, match="overlap"):
        GaussianSets.uniform(0, 1, 3, overlap=1.0)


def brute_force_basis(sets, inputs):
    """Eq. (15) literally: a product per rule, divided by the sum over all rules."""
    products = []
    for rule in itertools.product(*(range(s.count) for s in sets)):
        products.append(np.prod([s.memberships(x)[i] for s, x, i in zip(sets, inputs, rule)]))
    products = np.array(products)
    return products / products.sum()


def test_factorised_basis_equals_eq15():
    lengths = GaussianSets.uniform(-6e-3, 6e-3, 3)
    velocities = GaussianSets.uniform(-15e-3, 15e-3, 4)
    sets = (lengths, lengths, velocities, velocities)
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = np.concatenate([rng.uniform(-8e-3, 8e-3, 2), rng.uniform(-0.02, 0.02, 2)])
        xi = product_basis(sets, x)
        assert xi.shape == (3 * 3 * 4 * 4,)
        np.testing.assert_allclose(xi, brute_force_basis(sets, x), rtol=1e-12, atol=1e-300)
        assert xi.sum() == pytest.approx(1.0) and np.all(xi >= 0)


def friction_system(length_sets=5, velocity_sets=5, seed=0):
    lengths = GaussianSets.uniform(-6e-3, 6e-3, length_sets)
    velocities = GaussianSets.uniform(-15e-3, 15e-3, velocity_sets)
    rules = length_sets ** 2 * velocity_sets ** 2
    initial = np.random.default_rng(seed).uniform(-0.05, 0.05, (2, rules))
    return FuzzyFriction(lengths, velocities, gamma=np.array([5e-4, 5e-4]), initial=initial)


def test_friction_basis_matches_generic_basis_and_order():
    ff = friction_system()
    q, dq = np.array([1e-3, -2e-3]), np.array([5e-3, -1e-2])
    np.testing.assert_allclose(ff.basis(q, dq), product_basis(ff.sets, np.concatenate([q, dq])),
                               rtol=1e-14)
    # rule order: q1 slowest, dq2 fastest; the peak rule sits at the nearest centres
    peak = np.unravel_index(np.argmax(ff.basis(np.array([6e-3, -6e-3]), np.array([0.0, 15e-3]))),
                            (5, 5, 5, 5))
    assert peak == (4, 0, 2, 4)


def test_basis_far_outside_the_range_stays_defined():
    ff = friction_system()
    xi = ff.basis(np.array([0.5, -0.5]), np.array([10.0, -10.0]))  # every Gaussian underflows
    assert np.all(np.isfinite(xi)) and xi.sum() == pytest.approx(1.0)
    assert np.argmax(xi) == np.ravel_multi_index((4, 0, 4, 0), (5, 5, 5, 5))


def test_friction_estimate_and_eq16_step():
    ff = friction_system()
    q, dq = np.array([1e-3, 2e-3]), np.array([-3e-3, 4e-3])
    xi = ff.basis(q, dq)
    theta0 = ff.theta.copy()
    np.testing.assert_allclose(ff.estimate(xi), theta0 @ xi)
    s, dt = np.array([0.02, -0.01]), 1 / 60
    ff.adapt(s, xi, dt)
    expected = theta0 - dt * (s / ff.gamma)[:, None] * xi[None, :]  # Eq. (16), Euler
    np.testing.assert_allclose(ff.theta, expected, rtol=1e-14)
    # the estimate moves against s: a positive s (too fast) lowers f_hat_1
    assert ff.estimate(xi)[0] < (theta0 @ xi)[0] and ff.estimate(xi)[1] > (theta0 @ xi)[1]
    ff.reset()
    np.testing.assert_array_equal(ff.theta, theta0)


def test_switching_term_and_eq19_step():
    sets = GaussianSets.uniform(-0.1, 0.1, 7)
    initial = np.random.default_rng(1).uniform(-0.05, 0.05, (2, 7))
    fs = FuzzySwitching(sets, phi=np.array([2e-3, 2e-3]), initial=initial)
    s = np.array([0.03, -0.07])
    xi = fs.basis(s)
    np.testing.assert_allclose(xi[0], sets.normalized(0.03))
    np.testing.assert_allclose(fs.switching(xi), [initial[0] @ xi[0], initial[1] @ xi[1]])
    dt = 1 / 60
    fs.adapt(s, xi, dt)
    np.testing.assert_allclose(fs.theta, initial + dt * (s / fs.phi)[:, None] * xi, rtol=1e-14)
    # W_hat grows with the sign of s, approaching W* sgn(s) (Eq. A.4)
    for _ in range(200):
        fs.adapt(s, fs.basis(s), dt)
    w_hat = fs.switching(fs.basis(s))
    assert w_hat[0] > 0.5 and w_hat[1] < -0.5


def test_leakage_pulls_the_centres_back_toward_their_start():
    """dtheta/dt = s xi / phi - sigma (theta - theta_0): with s = 0 only the leakage acts."""
    sets = GaussianSets.uniform(-0.1, 0.1, 7)
    initial = np.random.default_rng(3).uniform(-0.05, 0.05, (2, 7))
    fs = FuzzySwitching(sets, phi=np.array([2e-3, 2e-3]), initial=initial, leakage=0.5)
    s, dt = np.array([0.03, -0.07]), 1 / 60
    for _ in range(60):  # one second of a persistent s: the centres move away
        fs.adapt(s, fs.basis(s), dt)
    moved = fs.theta - initial
    assert np.abs(moved).max() > 0.1
    xi = fs.basis(s)
    stepped = fs.theta + dt * (s / fs.phi)[:, None] * xi  # Eq. (19), then the exact decay
    expected = initial + (stepped - initial) * np.exp(-0.5 * dt)
    fs.adapt(s, xi, dt)
    np.testing.assert_allclose(fs.theta, expected, rtol=1e-13)
    zero = np.zeros(2)
    before = fs.theta - initial
    for _ in range(120):  # then two seconds of s = 0: back by exp(-sigma t)
        fs.adapt(zero, fs.basis(zero), dt)
    np.testing.assert_allclose(fs.theta - initial, before * np.exp(-0.5 * 2.0), atol=1e-12)
    # any leakage rate is stable, however fast against the cycle: never past theta_0
    fast = FuzzySwitching(sets, phi=np.array([2e-3, 2e-3]), initial=initial, leakage=1e3)
    fast.theta[:] = initial + 1.0
    fast.adapt(zero, fast.basis(zero), dt)
    assert np.all(fast.theta - initial >= 0.0) and np.all(fast.theta - initial < 1e-6)
    for bad in (-0.1, np.nan, np.inf):
        with pytest.raises(ValueError, match="leakage"):
            FuzzySwitching(sets, phi=np.ones(2), initial=initial, leakage=bad)


def test_shapes_and_gains_are_checked():
    lengths = GaussianSets.uniform(-1, 1, 2)
    with pytest.raises(ValueError, match="shape"):
        FuzzyFriction(lengths, lengths, gamma=np.ones(2), initial=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="Gamma"):
        FuzzyFriction(lengths, lengths, gamma=np.array([1.0, 0.0]), initial=np.zeros((2, 16)))
    with pytest.raises(ValueError, match="phi"):
        FuzzySwitching(lengths, phi=np.array([-1.0, 1.0]), initial=np.zeros((2, 2)))


def test_projection_keeps_every_centre_within_the_bound():
    sets = GaussianSets.uniform(-0.1, 0.1, 5)
    fs = FuzzySwitching(sets, phi=np.array([2e-3, 2e-3]), initial=np.zeros((2, 5)), bound=0.3)
    ff = friction_system()
    ff.bound = 0.2
    for _ in range(500):  # a persistent large s drives the unbounded law far beyond 1 N
        s = np.array([0.08, -0.08])
        fs.adapt(s, fs.basis(s), 1 / 60)
        ff.adapt(s, ff.basis(np.zeros(2), np.zeros(2)), 1 / 60)
    assert np.abs(fs.theta).max() == pytest.approx(0.3)
    assert np.abs(ff.theta).max() == pytest.approx(0.2)
    with pytest.raises(ValueError, match="bound"):
        FuzzySwitching(sets, phi=np.ones(2), initial=np.zeros((2, 5)), bound=0.0)
