"""Controllers (Eqs. 10, 11, 16, 19, 21, 24): the laws as printed, and closed-loop behaviour."""

from dataclasses import replace

import numpy as np
import pytest

from closed_loop import run_closed_loop
from control_core import (CONTROLLER_KINDS, Observation, load_controller, load_robot,
                          make_controller, model_terms, tip_position)
from control_core.metrics import fermse, rmse
from control_core.reference import OuterLoop, joint_reference
from control_core.trajectories import Reference
from control_core.trajectory_files import load_trajectory


@pytest.fixture(scope="module")
def robot():
    return load_robot("simulation")


@pytest.fixture(scope="module")
def params():
    return load_controller("simulation")


OBS = Observation(q=np.array([-2e-3, 1e-3]), dq=np.array([0.004, -0.002]),
                  tip=np.array([0.0215, -0.0115]))
REF = Reference(p=np.array([0.022, -0.011]), v=np.array([0.01, 0.015]), a=np.array([-0.02, 0.01]))
DT = 1 / 60


def hand_terms(robot, params, obs, ref):
    """The sliding variables of Section 2.3 computed directly from the equations."""
    p_r = ref.p + params.outer_kp * (ref.p - obs.tip)  # Eq. (10)
    joint = joint_reference(robot, p_r, ref.v, ref.a)
    e, de = obs.q - joint.q, obs.dq - joint.dq
    s = params.gamma * e + de
    dq_r, ddq_r = joint.dq - params.gamma * e, joint.ddq - params.gamma * de
    M, C, N = model_terms(robot, obs.q, obs.dq)
    return s, M @ ddq_r + C @ dq_r, N, joint


def test_smc_is_eq11(robot, params):
    controller = make_controller("SMC", robot, params)
    out = controller.step(OBS, REF, DT)
    s, dynamic, N, joint = hand_terms(robot, params, OBS, REF)
    np.testing.assert_allclose(out.s, s, rtol=1e-12)
    expected = dynamic + N - params.W * np.sign(s) - params.K * s
    np.testing.assert_allclose(out.force, expected, rtol=1e-12)
    np.testing.assert_allclose(out.reference.q, joint.q)
    np.testing.assert_allclose(out.dynamic, dynamic, rtol=1e-12)
    np.testing.assert_array_equal(out.f_hat, 0.0)


def test_afsmc_is_eq21_then_adapts_by_eq16_eq19(robot, params):
    controller = make_controller("AFSMC", robot, params)
    theta_f0 = controller.friction.theta.copy()
    theta_w0 = controller.switching_fuzzy.theta.copy()
    out = controller.step(OBS, REF, DT)
    s, dynamic, N, _ = hand_terms(robot, params, OBS, REF)
    xi_f = controller.friction.basis(OBS.q, OBS.dq)
    xi_s = controller.switching_fuzzy.basis(s)
    f_hat = theta_f0 @ xi_f  # Eq. (17) with the parameters *before* this cycle's update
    w_hat = np.array([theta_w0[0] @ xi_s[0], theta_w0[1] @ xi_s[1]])  # Eq. (20)
    np.testing.assert_allclose(out.f_hat, f_hat, rtol=1e-12)
    np.testing.assert_allclose(out.switching, w_hat, rtol=1e-12)
    np.testing.assert_allclose(out.force, dynamic + N + f_hat - w_hat - params.K * s, rtol=1e-12)
    np.testing.assert_allclose(controller.friction.theta,
                               theta_f0 - DT * (s / params.Gamma)[:, None] * xi_f, rtol=1e-12)
    np.testing.assert_allclose(controller.switching_fuzzy.theta,
                               theta_w0 + DT * (s / params.phi)[:, None] * xi_s, rtol=1e-12)


def test_ablations_have_one_subcontroller_each(robot, params):
    s, dynamic, N, _ = hand_terms(robot, params, OBS, REF)
    only_f = make_controller("SMC+Fuzzy_f", robot, params).step(OBS, REF, DT)
    np.testing.assert_allclose(only_f.switching, params.W * np.sign(s))
    assert np.all(only_f.f_hat != 0.0)
    only_s = make_controller("SMC+Fuzzy_s", robot, params).step(OBS, REF, DT)
    np.testing.assert_array_equal(only_s.f_hat, 0.0)
    assert not np.allclose(only_s.switching, params.W * np.sign(s))


def test_seeded_and_deterministic(robot, params):
    a = make_controller("AFSMC", robot, params, seed=7)
    b = make_controller("AFSMC", robot, params, seed=7)
    c = make_controller("AFSMC", robot, params, seed=8)
    np.testing.assert_array_equal(a.step(OBS, REF, DT).force, b.step(OBS, REF, DT).force)
    assert not np.allclose(a.friction.initial, c.friction.initial)
    first = a.friction.theta.copy()
    a.reset(seed=7)
    np.testing.assert_array_equal(a.friction.theta, b.friction.initial)
    assert not np.array_equal(first, a.friction.theta)  # the step had adapted it


def test_bad_inputs_are_refused(robot, params):
    controller = make_controller("AFSMC", robot, params)
    for dt in (0.0, -DT, np.nan):
        with pytest.raises(ValueError, match="dt"):
            controller.step(OBS, REF, dt)
    with pytest.raises(ValueError, match="observation q"):
        Observation(q=np.array([np.nan, 0.0]), dq=np.zeros(2))
    with pytest.raises(ValueError, match="unknown controller"):
        make_controller("PID", robot, params)


def test_outer_loop_eq10_and_tracker_dropout(robot):
    loop = OuterLoop(robot, kp=0.5)
    tip = np.array([0.020, -0.010])
    first = loop(REF, tip)
    np.testing.assert_allclose(first.p_r, REF.p + 0.5 * (REF.p - tip))
    np.testing.assert_allclose(tip_position(robot, first.q), first.p_r, atol=1e-14)
    held = loop(REF, None)  # no tracker sample this cycle: the last correction is held
    np.testing.assert_allclose(held.p_r, first.p_r)
    held_nan = loop(REF, np.array([np.nan, np.nan]))
    np.testing.assert_allclose(held_nan.p_r, first.p_r)
    with pytest.raises(ValueError, match="k_p"):
        OuterLoop(robot, kp=1.0)


def test_outer_loop_clamps_an_unreachable_target(robot):
    loop = OuterLoop(robot, kp=0.9)
    far = Reference(p=np.array([0.118, 0.0]), v=np.zeros(2), a=np.zeros(2))
    out = loop(far, np.array([0.05, 0.0]))  # p_r = 0.118 + 0.9 * 0.068 is beyond the reach
    assert out.clamped and np.linalg.norm(out.p_r) < 0.118 + 0.9 * 0.068
    assert np.all(np.abs(out.q) <= robot.limits.stroke + 1e-12)


def test_joint_reference_derivatives_are_consistent(robot):
    """With k_p = 0, dq_d and ddq_d are the time derivatives of q_d = IK(p_d(t))."""
    trajectory = load_trajectory("circle", robot, cycles=1)
    h = 1e-4
    for t in (4.0, 7.5, 12.0, 19.0):  # on the circle, away from the velocity jumps
        refs = [trajectory.sample(t + k * h) for k in (-1, 0, 1)]
        joints = [joint_reference(robot, r.p, r.v, r.a) for r in refs]
        dq_numeric = (joints[2].q - joints[0].q) / (2 * h)
        ddq_numeric = (joints[2].dq - joints[0].dq) / (2 * h)
        np.testing.assert_allclose(joints[1].dq, dq_numeric, rtol=1e-6, atol=1e-10)
        np.testing.assert_allclose(joints[1].ddq, ddq_numeric, rtol=1e-4, atol=1e-8)


@pytest.fixture(scope="module")
def friction_runs(robot, params):
    """One pass of the circle on the simulator: the model plus Dahl/capstan tendon friction
    (Appendix B), which no controller knows of."""
    trajectory = load_trajectory("circle", robot, cycles=1)
    return {kind: run_closed_loop(robot, make_controller(kind, robot, params), trajectory)
            for kind in ("SMC", "AFSMC", "RMRC")}


def test_tendons_never_push(friction_runs):
    for run in friction_runs.values():
        assert run.tensions.min() >= 0.0 and run.command.min() >= 0.0


def test_afsmc_beats_smc_under_unknown_friction(friction_runs):
    smc = rmse(friction_runs["SMC"].true_tip, friction_runs["SMC"].tip_desired)
    afsmc = rmse(friction_runs["AFSMC"].true_tip, friction_runs["AFSMC"].tip_desired)
    assert afsmc < 0.5 * smc, (afsmc, smc)
    assert afsmc < 1.0e-3


def test_fuzzy_f_learns_the_friction(friction_runs):
    run = friction_runs["AFSMC"]
    learned = run.t > 8.0  # after the lead-in and the first part of the circle
    friction = run.true_friction[learned]
    errors = fermse(run.f_hat[learned], friction)
    spread = friction.std(axis=0)
    assert np.all(errors < 0.85 * spread), (errors, spread)  # beats guessing its mean (= spread)
    for k in range(2):
        assert np.corrcoef(run.f_hat[learned, k], friction[:, k])[0, 1] > 0.6


def test_rmrc_tracks_but_lags_the_dynamic_controller(friction_runs):
    rmrc = rmse(friction_runs["RMRC"].true_tip, friction_runs["RMRC"].tip_desired)
    afsmc = rmse(friction_runs["AFSMC"].true_tip, friction_runs["AFSMC"].tip_desired)
    assert rmrc < 5e-3 and afsmc < rmrc


def test_every_kind_is_constructible(robot, params):
    for kind in CONTROLLER_KINDS:
        out = make_controller(kind, robot, params).step(OBS, REF, DT)
        assert out.force.shape == (2,) and np.all(np.isfinite(out.force))


def test_bundled_afsmc_stays_bounded_over_two_cycles():
    """The projection (controller file: bound) keeps the adaptive laws from drifting."""
    robot, params = load_robot("experiment"), load_controller("experiment")
    assert params.fuzzy_f.bound == 1.0 and params.fuzzy_s.bound == 30.0
    run = run_closed_loop(robot, make_controller("AFSMC", robot, params),
                          load_trajectory("circle", robot, cycles=2))
    errors = np.linalg.norm(run.true_tip - run.tip_desired, axis=1)
    assert np.abs(run.f_hat).max() <= 1.0 + 1e-12
    assert rmse(run.true_tip, run.tip_desired) < 0.7e-3 and errors[run.t > 23.0].max() < 2e-3


def test_sign_start_adds_w_sgn_to_the_random_centres(robot, params):
    shaped = replace(params, fuzzy_s=replace(params.fuzzy_s, initial_shape="sign"))
    plain = make_controller("AFSMC", robot, params).switching_fuzzy
    signed = make_controller("AFSMC", robot, shaped).switching_fuzzy
    centres = plain.sets.centers
    np.testing.assert_allclose(signed.theta - plain.theta,
                               np.outer(params.W, np.sign(centres)), atol=1e-15)
    # so W_hat starts as (about) the W sgn(s) it replaces, with the random draw on top
    far = np.array([0.08, -0.08])
    assert np.all(np.abs(signed.switching(signed.basis(far)) - params.W * np.sign(far))
                  <= max(abs(v) for v in params.fuzzy_s.initial) + 1e-12)
