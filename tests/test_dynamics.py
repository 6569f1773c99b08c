"""Dynamics (Eqs. 4-9): M, C, N against independent derivations, and energy balance."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from control_core import forward_dynamics, kinetic_energy, load_robot, model_terms, potential_energy
from control_core.kinematics import mass_points, point_position

ROBOTS = ["experiment", "simulation"]


@pytest.fixture(params=ROBOTS)
def robot(request):
    return load_robot(request.param)


STATES = [
    (np.array([-3e-3, 2e-3]), np.array([0.01, -0.02])),
    (np.array([5e-3, 1e-3]), np.array([-0.015, 0.005])),
    (np.array([1e-7, -2e-7]), np.array([0.02, 0.01])),
    (np.zeros(2), np.array([0.01, 0.0])),
]


def point_velocity(robot, point, q, dq, h=1e-7):
    return (point_position(robot, point, q + h * dq) - point_position(robot, point, q - h * dq)) / (2 * h)


def mass_matrix_numeric(robot, q, h=1e-7):
    """M from T = 1/2 sum m |v|^2 by polarisation of finite-difference velocities (Eq. 5)."""
    def energy(dq):
        return 0.5 * sum(m * np.sum(point_velocity(robot, pt, q, dq, h) ** 2)
                         for m, pt in zip((robot.m1, robot.m2), mass_points(robot)))
    e1, e2 = np.eye(2)
    m11, m22 = 2 * energy(e1), 2 * energy(e2)
    m12 = energy(e1 + e2) - 0.5 * (m11 + m22)
    return np.array([[m11, m12], [m12, m22]])


@pytest.mark.parametrize("q, dq", STATES)
def test_mass_matrix_from_kinetic_energy(robot, q, dq):
    M, _, _ = model_terms(robot, q, dq)
    np.testing.assert_allclose(M, mass_matrix_numeric(robot, q), rtol=1e-6, atol=1e-9)
    assert np.allclose(M, M.T) and np.all(np.linalg.eigvalsh(M) > 0)


def test_mass_matrix_at_straight_configuration(robot):
    # at theta = 0 the masses move sideways by (lever / R) per unit q and not along z:
    # the arc midpoint by (L/theta)(1 - cos(theta/2)) ~ L theta / 8, m2 by (L + H) theta / 2
    M, C, _ = model_terms(robot, np.zeros(2), np.zeros(2))
    lever1, lever2 = robot.L / 8, (robot.L + robot.H) / 2
    expected = (robot.m1 * lever1 ** 2 + robot.m2 * lever2 ** 2) / robot.R ** 2
    np.testing.assert_allclose(M, expected * np.eye(2), rtol=1e-14)
    np.testing.assert_array_equal(C, 0.0)


@pytest.mark.parametrize("q, dq", STATES)
def test_mdot_minus_2c_is_skew_symmetric(robot, q, dq):
    h = 1e-4  # displacement h |dq| ~ 2 um: truncation ~1e-7 relative, rounding ~1e-11 absolute
    M_plus = model_terms(robot, q + h * dq, dq)[0]
    M_minus = model_terms(robot, q - h * dq, dq)[0]
    M_dot = (M_plus - M_minus) / (2 * h)
    _, C, _ = model_terms(robot, q, dq)
    S = M_dot - 2 * C
    assert np.abs(C).max() > 0 or np.all(q == 0)  # the check is not vacuous
    np.testing.assert_allclose(S + S.T, 0.0, atol=1e-5 * np.abs(C).max() + 1e-10)


@pytest.mark.parametrize("q, dq", STATES)
def test_coriolis_equals_christoffel_symbols(robot, q, dq):
    """C_kj = sum_i 1/2 (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) dq_i, with dM by differences."""
    h = 1e-7
    dM = [(model_terms(robot, q + h * e, dq)[0] - model_terms(robot, q - h * e, dq)[0]) / (2 * h)
          for e in np.eye(2)]
    C_expected = np.zeros((2, 2))
    for k in range(2):
        for j in range(2):
            C_expected[k, j] = sum(0.5 * (dM[i][k, j] + dM[j][k, i] - dM[k][i, j]) * dq[i]
                                   for i in range(2))
    np.testing.assert_allclose(model_terms(robot, q, dq)[1], C_expected, rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize("q, dq", STATES)
def test_n_is_the_gradient_of_the_potential(robot, q, dq):
    h = 1e-8
    grad = np.array([(potential_energy(robot, q + h * e) - potential_energy(robot, q - h * e)) / (2 * h)
                     for e in np.eye(2)])
    np.testing.assert_allclose(model_terms(robot, q, dq)[2], grad, rtol=1e-6, atol=1e-9)


def test_elastic_term_is_ei_over_l_r2(robot):
    no_gravity = robot.replace(gravity=np.zeros(3))
    q = np.array([-4e-3, 3e-3])
    _, _, N = model_terms(no_gravity, q, np.zeros(2))
    np.testing.assert_allclose(N, robot.E * robot.I / (robot.L * robot.R ** 2) * q, rtol=1e-14)


def test_gravity_pulls_the_horizontal_arm_down(robot):
    # gravity -y: the tip sags toward -y, i.e. toward tendon 4 (on -y): q2 > 0 is downhill
    _, _, N = model_terms(robot, np.zeros(2), np.zeros(2))
    assert N[0] == pytest.approx(0.0, abs=1e-15) and N[1] < 0.0
    M = model_terms(robot, np.zeros(2), np.zeros(2))[0]
    ddq = forward_dynamics(robot, np.zeros(2), np.zeros(2), np.zeros(2))
    np.testing.assert_allclose(ddq, -np.linalg.solve(M, N))
    assert ddq[1] > 0.0


def test_energy_is_conserved_without_forces(robot):
    """Unforced model (Q = 0, no friction): T + U is constant (Lagrangian, Eq. 4)."""
    def rhs(_, x):
        return np.concatenate([x[2:], forward_dynamics(robot, x[:2], x[2:], np.zeros(2))])

    x0 = np.array([-4e-3, 2e-3, 0.0, 0.03])
    energy = lambda x: kinetic_energy(robot, x[:2], x[2:]) + potential_energy(robot, x[:2])
    solution = solve_ivp(rhs, (0.0, 1.0), x0, method="DOP853", rtol=1e-11, atol=1e-14,
                         dense_output=False, t_eval=np.linspace(0, 1.0, 50))
    energies = np.array([energy(x) for x in solution.y.T])
    swing = np.ptp([kinetic_energy(robot, x[:2], x[2:]) for x in solution.y.T])
    assert swing > 1e-4  # the arm really moves: energy is exchanged between T and U
    np.testing.assert_allclose(energies, energies[0], rtol=0, atol=1e-9 * swing)


def test_power_balance_with_forces(robot):
    """dE/dt = Q . dq for any applied generalized force."""
    q, dq = np.array([-3e-3, 1e-3]), np.array([0.02, -0.01])
    force = np.array([0.7, -1.3])
    ddq = forward_dynamics(robot, q, dq, force)
    h = 1e-6
    energy = lambda q_, dq_: kinetic_energy(robot, q_, dq_) + potential_energy(robot, q_)
    e_dot = (energy(q + h * dq, dq + h * ddq) - energy(q - h * dq, dq - h * ddq)) / (2 * h)
    assert e_dot == pytest.approx(force @ dq, rel=1e-6)
