"""Residuals between the declared model and a recorded run (control_core.residuals.model_residuals).

The simulator is the test bench: with the plant "ideal" (the declared model plus its own declared
Dahl/capstan friction, perfect sensors) the declared model must explain the data; each undeclared
effect of drivers.simulator must show up in the residual that is meant to see it, with the size
the effect has.

Measured levels (experiment robot, 60 Hz, window 0.1 s), which the bounds below keep:
* clean closed loop (AFSMC, circle, 10 s): kinematic residual exactly 0; free run 1e-13 mm RMS (the
  same integration grid as the plant, the measured tensions replayed over the cycle they acted
  in); force residual 1.4 mN RMS against 12.7 N of generalized force (1.1e-4); declared friction
  at the row rate vs the plant's 1 ms integration: 1.3 mN RMS;
* clean open loop (0.45-1.7 Hz tension program, up to 43 mm/s): force residual 4.2 mN against 4.7 N;
* 20 g tip payload: force residual 2.15 N RMS (1500x the clean run), its mass recovered to 0.1 %
  from J^T g alone, to 0.002 % with the payload's inertia in the regressor;
* tendon compliance 20 N/mm: kinematic residual 1.36 mm RMS, the stiffness recovered to 0.1 %;
* backbone damping 5 N s/m: recovered as 4.99 N s/m (4.74 against the unfiltered dq).

Declared in the model (robot.effects), each of these effects drops out again: to the clean levels
for the payload, damping, compliance and backlash, and for a 20 ms actuation delay declared as the
plant's drive realises it (20.588 ms: it switches at its 0.98 ms steps); to 0.1 mm (tip) for a
30 ms tracker latency,
which the plant resolves to its 1 ms step at tip speeds up to 0.5 m/s.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.signal import savgol_coeffs

from app.studies.experiments import run_log_columns
from app.loop.headless import run_closed_loop
from app.records.runlog import read_run, write_run
from control_core import allocate, load_controller, load_robot, load_trajectory, make_controller
from control_core.kinematics import point_jacobian, point_jacobian_dot, tip_point
from control_core.residuals.model_residuals import (DEFAULT_WINDOW_S, declared_friction,
                                                    declared_q, differentiator_bandwidth,
                                                    force_residual, free_run, kernel_average,
                                                    kinematic_residual, residual_set,
                                                    smooth_derivatives)
from control_core.robot import ModelEffects
from drivers.simulator import Simulator, load_plant

RATE = 60.0
DT = 1.0 / RATE
WINDOW = DEFAULT_WINDOW_S


@pytest.fixture(scope="module")
def robot():
    return load_robot("experiment")


@pytest.fixture(scope="module")
def ideal():
    return load_plant("ideal")


def rms(values: np.ndarray) -> float:
    """RMS of the row norm over the finite rows."""
    values = np.asarray(values, dtype=float)
    values = values[:, None] if values.ndim == 1 else values
    rows = np.all(np.isfinite(values), axis=1)
    return float(np.sqrt(np.mean(np.sum(values[rows] ** 2, axis=1))))


def slope(y: np.ndarray, x: np.ndarray) -> float:
    """Least-squares b in y = b x through the origin (all components pooled)."""
    return float(np.sum(x * y) / np.sum(x * x))


def closed_loop(robot, spec, duration=10.0):
    """AFSMC on the circle, as a RecordedRun-like object with the simulator's truth."""
    params = load_controller("experiment")
    log = run_closed_loop(robot, make_controller("AFSMC", robot, params),
                          load_trajectory("circle", robot, cycles=1),
                          Simulator(robot, spec, rate=RATE), duration=duration)
    return SimpleNamespace(t=log.t, q=log.q, dq=log.dq, tensions=log.tensions, tip=log.tip,
                           robot=robot, true_friction=log.true_friction, log=log)


def program(t: float) -> np.ndarray:
    """A smooth open-loop generalized-force program (N), ramped in over 1 s from rest."""
    r = min(t, 1.0)
    r = r * r * (3.0 - 2.0 * r)
    return r * np.array([
        -4.0 * math.sin(2 * math.pi * 0.6 * t) - 1.5 * math.sin(2 * math.pi * 1.7 * t),
        -3.0 - 3.0 * math.sin(2 * math.pi * 0.45 * t + 1.0)
        + 1.5 * math.sin(2 * math.pi * 1.3 * t)])


def open_loop(robot, spec, duration=10.0):
    """The simulator driven by ``program`` (1 N pretension), as a RecordedRun-like object."""
    sim = Simulator(robot, spec, rate=RATE)
    frame = sim.reset()
    rows = []
    for _ in range(int(round(duration * RATE))):
        command = allocate(program(frame.t), 1.0, 30.0).tensions
        tip = np.full(2, np.nan) if frame.tip is None else frame.tip
        rows.append((frame.t, frame.q, frame.dq, frame.tensions, tip, sim.truth.dq))
        frame = sim.step(command)
    t, q, dq, tensions, tip, true_dq = (np.array(column) for column in zip(*rows))
    return SimpleNamespace(t=t, q=q, dq=dq, tensions=tensions, tip=tip, true_dq=true_dq,
                           robot=robot)


@pytest.fixture(scope="module")
def clean_closed(robot, ideal):
    return closed_loop(robot, ideal)


@pytest.fixture(scope="module")
def clean_open(robot, ideal):
    return open_loop(robot, ideal)


# ----------------------------------------------------------------------- smooth_derivatives


def test_derivatives_exact_on_polynomials_inside_and_at_the_ends():
    t = 0.3 + np.arange(121) * DT
    rng = np.random.default_rng(1)
    # (order 4 passes at ~3e-9: scipy fits its 'interp' ends on unscaled sample positions)
    for polyorder in (2, 3):
        coef = rng.normal(size=(polyorder + 1, 2)) * 10.0 ** -np.arange(polyorder + 1)[:, None]
        x = sum(coef[d] * t[:, None] ** d for d in range(polyorder + 1))
        dx = sum(d * coef[d] * t[:, None] ** (d - 1) for d in range(1, polyorder + 1))
        ddx = sum(d * (d - 1) * coef[d] * t[:, None] ** (d - 2) for d in range(2, polyorder + 1))
        jitter = t + rng.uniform(-0.2, 0.2, t.size) * DT  # the local-polynomial path
        x_jit = sum(coef[d] * jitter[:, None] ** d for d in range(polyorder + 1))
        dx_jit = sum(d * coef[d] * jitter[:, None] ** (d - 1) for d in range(1, polyorder + 1))
        ddx_jit = sum(d * (d - 1) * coef[d] * jitter[:, None] ** (d - 2)
                      for d in range(2, polyorder + 1))
        for window in (0.1, 0.25):
            for times, exact in ((t, (x, dx, ddx)), (jitter, (x_jit, dx_jit, ddx_jit))):
                got = smooth_derivatives(times, exact[0], window, polyorder)
                for value, truth in zip(got, exact):
                    scale = np.max(np.abs(truth))
                    assert np.max(np.abs(value - truth)) <= 1e-9 * scale, (polyorder, window)
                    # the ends are the first and last rows: check them on their own too
                    assert np.max(np.abs(value[[0, 1, -2, -1]] - truth[[0, 1, -2, -1]])) \
                        <= 1e-9 * scale


def test_derivatives_of_a_noisy_sine_within_the_theoretical_error():
    """Error = the filter's attenuation at w (bias) plus white noise through the weights."""
    t = np.arange(600) * DT
    f, amplitude, sigma, window, polyorder = 1.0, 3e-3, 0.5e-6, 0.2, 3
    w = 2 * math.pi * f
    noise = np.random.default_rng(2).normal(0.0, sigma, t.size)
    got = smooth_derivatives(t, amplitude * np.sin(w * t) + noise, window, polyorder)
    exact = (amplitude * np.sin(w * t), amplitude * w * np.cos(w * t),
             -amplitude * w * w * np.sin(w * t))
    samples = 13  # 0.2 s at 60 Hz
    m = samples // 2
    interior = slice(m, -m)
    offsets = (np.arange(samples) - m) * DT
    for d in (0, 1, 2):
        c = savgol_coeffs(samples, polyorder, deriv=d, delta=DT, use="dot")
        response = np.sum(c * np.exp(1j * w * offsets)) / (1j * w) ** d
        bias_rms = abs(response - 1.0) * amplitude * w ** d / math.sqrt(2.0)
        noise_sd = sigma * float(np.linalg.norm(c))
        bound = 1.3 * math.hypot(bias_rms, noise_sd)
        error = float(np.sqrt(np.mean((got[d] - exact[d])[interior] ** 2)))
        assert error < bound, (d, error, bias_rms, noise_sd)
        assert error > 0.3 * math.hypot(bias_rms, noise_sd)  # the bound is not vacuous


def test_local_path_equals_savgol_on_a_uniform_grid():
    t = 2.0 + np.arange(200) * DT
    x = np.random.default_rng(3).normal(size=(200, 3))
    for window in (0.1, 0.3, 1.0):
        a = smooth_derivatives(t, x, window, method="savgol")
        b = smooth_derivatives(t, x, window, method="local")
        for u, v in zip(a, b):
            np.testing.assert_allclose(v, u, rtol=0, atol=1e-9 * np.max(np.abs(u)))
    jitter = t + np.random.default_rng(4).uniform(-0.05, 0.05, t.size) * DT
    auto = smooth_derivatives(jitter, x, 0.1)
    local = smooth_derivatives(jitter, x, 0.1, method="local")
    for u, v in zip(auto, local):
        np.testing.assert_array_equal(u, v)
    with pytest.raises(ValueError, match="uniform"):
        smooth_derivatives(jitter, x, 0.1, method="savgol")
    flat = smooth_derivatives(t, x[:, 0], 0.1)  # a 1-D signal keeps its shape
    assert flat[2].shape == (200,)
    np.testing.assert_allclose(flat[2], smooth_derivatives(t, x, 0.1)[2][:, 0], atol=1e-12)


def test_bandwidth_is_the_documented_minus_3_db():
    assert differentiator_bandwidth(0.1, DT, 3, 2) == pytest.approx(6.16, abs=0.02)
    assert differentiator_bandwidth(0.1, DT, 3, 1) == pytest.approx(11.64, abs=0.02)
    assert differentiator_bandwidth(0.2, DT, 3, 2) == pytest.approx(3.21, abs=0.02)
    # a sine at the ddq bandwidth comes out at 1/sqrt(2) of its true second derivative
    f = differentiator_bandwidth(0.2, DT, 3, 2)
    t = np.arange(600) * DT
    ddx = smooth_derivatives(t, np.sin(2 * math.pi * f * t), 0.2)[2]
    gain = np.max(np.abs(ddx[30:-30])) / (2 * math.pi * f) ** 2
    assert gain == pytest.approx(1.0 / math.sqrt(2.0), abs=0.01)


def test_bad_windows_and_inputs_raise():
    t = np.arange(100) * DT
    x = np.zeros(100)
    with pytest.raises(ValueError, match="at least 5"):
        smooth_derivatives(t, x, 2.4 * DT, polyorder=3)  # 3 samples
    smooth_derivatives(t, x, 4 * DT, polyorder=3)  # 5 samples: the shortest accepted
    with pytest.raises(ValueError, match="longer than the run"):
        smooth_derivatives(t, x, 2.0)
    with pytest.raises(ValueError, match="positive"):
        smooth_derivatives(t, x, -0.1)
    with pytest.raises(ValueError, match="polyorder"):
        smooth_derivatives(t, x, 0.1, polyorder=1)
    with pytest.raises(ValueError, match="rows but t has"):
        smooth_derivatives(t, x[:-1], 0.1)
    with pytest.raises(ValueError, match="NaN.*row 7"):
        smooth_derivatives(t, np.where(np.arange(100) == 7, np.nan, 0.0), 0.1)
    with pytest.raises(ValueError, match="not strictly increasing.*t\\[5\\]"):
        smooth_derivatives(np.where(np.arange(100) == 5, t[4], t), x, 0.1)


# -------------------------------------------------------------------- clean runs: explained


def test_clean_closed_loop_is_explained(robot, clean_closed):
    run = clean_closed
    kin = kinematic_residual(robot, run.q, run.tip)
    assert np.max(np.abs(kin)) <= 1e-12  # the tracker and Eq. (2) are the same function

    result = residual_set(run)
    assert result.summary["tip_rmse_mm"] <= 1e-9
    # the free run replays the tension that acted over each cycle on the plant's own grid
    assert result.summary["sim_rmse_mm"] < 1e-6, result.summary
    force = result.force
    measured = rms(force.measured)
    assert measured > 10.0  # N: gravity and elasticity along the circle
    assert result.summary["force_rmse_N"] < 3e-3, result.summary  # measured 1.4 mN
    assert result.summary["force_rmse_N"] < 2.5e-4 * measured
    # the terms add up, and the static term carries the load
    total = sum(force.terms.values())
    np.testing.assert_allclose(total, force.predicted, atol=1e-12)
    assert rms(force.terms["static"]) > 0.9 * measured
    assert 0.1 < rms(force.terms["friction"]) < 1.5  # N: the declared Dahl/capstan friction


def test_declared_friction_along_the_encoders_matches_the_plant(robot, clean_closed):
    run = clean_closed
    friction = declared_friction(robot, run.q, run.tensions)
    truth = run.true_friction
    assert rms(truth) > 0.3
    assert rms(friction - truth) < 5e-3, rms(friction - truth)  # measured 1.3 mN (60 Hz vs 1 ms)
    theta = np.hypot(run.q[:, 0], run.q[:, 1]) / robot.R
    f_c = np.maximum(run.tensions[:, :2], run.tensions[:, 2:]) * (
        1.0 - np.exp(-robot.friction.mu * theta))[:, None]
    assert np.all(np.abs(friction) <= f_c + 1e-12)
    assert np.all(declared_friction(robot.replace(friction=None), run.q, run.tensions) == 0.0)


def test_the_tension_timing_is_the_one_that_explains_the_data(robot, clean_closed):
    """Row j+1's tension acted over (t_j, t_{j+1}]: reading it one row early or late is wrong."""
    run = clean_closed
    right = rms(force_residual(robot, run.t, run.q, run.tensions, window_s=WINDOW).residual)
    late = np.vstack([run.tensions[:1], run.tensions[:-1]])
    early = np.vstack([run.tensions[1:], run.tensions[-1:]])
    for shifted in (late, early):
        wrong = rms(force_residual(robot, run.t, run.q, shifted, window_s=WINDOW).residual)
        assert wrong > 5.0 * right, (wrong, right)
    # replayed unshifted (row k's tension over [t_k, t_k+1]) the free run is a cycle late
    unshifted = free_run(robot, run.t, run.tensions, run.q[0], run.dq[0])
    assert rms(run.tip - unshifted.tip) > 1e-4  # m (measured 1.6 mm)
    # on a finer grid than the plant's 1 ms the free run differs by the plant's own step error
    fine = free_run(robot, run.t, early, run.q[0], run.dq[0], step=2e-4)
    assert rms(run.tip - fine.tip) < 2e-5  # m (measured 7 um)


def test_clean_open_loop_is_explained(robot, clean_open):
    run = clean_open
    assert np.max(np.abs(run.dq)) > 0.03  # m/s: a fast, resonant excitation
    result = residual_set(run)
    assert result.summary["tip_rmse_mm"] <= 1e-9
    assert result.summary["sim_rmse_mm"] < 1e-6
    measured = rms(result.force.measured)
    assert result.summary["force_rmse_N"] < 8e-3  # measured 4.2 mN
    assert result.summary["force_rmse_N"] < 2e-3 * measured
    assert rms(result.force.terms["inertial"]) > 20 * result.summary["force_rmse_N"]


# ------------------------------------------------------------ undeclared effects: detected


def test_tip_payload_is_the_force_residual(robot, ideal, clean_closed):
    payload = 0.02
    run = closed_loop(robot, ideal.with_effects(tip_payload=payload))
    result = residual_set(run)
    clean = residual_set(clean_closed).summary["force_rmse_N"]
    assert result.summary["force_rmse_N"] > 100 * clean, (result.summary, clean)
    assert result.summary["sim_rmse_mm"] > 5.0  # the free run sags less than the arm
    assert result.summary["tip_rmse_mm"] < 1e-9  # kinematics are untouched
    force, point, g = result.force, tip_point(robot), robot.gravity
    gravity = np.array([-point_jacobian(robot, point, q).T @ g for q in run.q])  # -J^T g
    r = force.residual
    cosine = np.sum(r * gravity) / math.sqrt(np.sum(r * r) * np.sum(gravity * gravity))
    assert cosine > 0.99, cosine
    assert slope(r, gravity) == pytest.approx(payload, rel=0.02)
    # with the payload's inertia the regressor is complete, J^T (J ddq + Jdot dq - g), seen the
    # way the residual sees it: J^T J ddq as the inertial term (ddq is already the kernel's
    # average), the rest through kernel_average
    jacobians = [point_jacobian(robot, point, q) for q in run.q]
    inertia = np.array([J.T @ J @ a for J, a in zip(jacobians, force.ddq)])
    rest = np.array([J.T @ (point_jacobian_dot(robot, point, q, v) @ v - g)
                     for J, q, v in zip(jacobians, run.q, force.dq)])
    full = inertia + kernel_average(run.t, rest, WINDOW)
    for i in range(2):
        assert np.corrcoef(r[:, i], full[:, i])[0, 1] > 0.999
    assert slope(r, full) == pytest.approx(payload, rel=0.002)


def test_tendon_compliance_is_the_kinematic_residual(robot, ideal):
    stiffness = 20e3  # N/m: the encoder reads q + Q / (2 k)
    run = open_loop(robot, ideal.with_effects(tendon_compliance=stiffness))
    kin = kinematic_residual(robot, run.q, run.tip)
    assert rms(kin) > 5e-4  # m (measured 1.36 mm)
    Q = run.tensions[:, 2:] - run.tensions[:, :2]
    regressor = np.array([-point_jacobian(robot, tip_point(robot), q)[:2] @ f
                          for q, f in zip(run.q, Q)])  # e ~ -J dq_encoder = -J Q / (2 k)
    for i in range(2):
        assert np.corrcoef(kin[:, i], regressor[:, i])[0, 1] > 0.999
    assert 1.0 / (2.0 * slope(kin, regressor)) == pytest.approx(stiffness, rel=0.01)


def test_backbone_damping_is_the_force_residual(robot, ideal, clean_open):
    damping = 5.0  # N s/m
    run = open_loop(robot, ideal.with_effects(backbone_damping=damping))
    force = force_residual(robot, run.t, run.q, run.tensions, window_s=WINDOW)
    clean = rms(force_residual(robot, clean_open.t, clean_open.q, clean_open.tensions,
                               window_s=WINDOW).residual)
    assert rms(force.residual) > 10 * clean
    for i in range(2):
        assert np.corrcoef(force.residual[:, i], force.dq[:, i])[0, 1] > 0.95
    assert slope(force.residual, force.dq) == pytest.approx(damping, rel=0.10)  # 4.74
    # the residual sees D dq through the kernel: the same filter on the regressor recovers D
    seen = kernel_average(run.t, force.dq, WINDOW)
    assert slope(force.residual, seen) == pytest.approx(damping, rel=0.02)  # 4.99


# ------------------------------------------------------------------ run logs and bad input


def test_residual_set_reads_a_recorded_run_and_ignores_missing_tips(robot, clean_closed,
                                                                    tmp_path):
    columns = run_log_columns(clean_closed.log)
    gaps = np.arange(len(clean_closed.t)) % 3 == 1  # the tracker missed every third cycle
    columns["x"] = np.where(gaps, np.nan, columns["x"] + 1e-3)  # and reads 1 mm off in x
    columns["y"] = np.where(gaps, np.nan, columns["y"])
    write_run(tmp_path / "clean", {**robot.sidecar(), "name": robot.name}, columns)
    run = read_run(tmp_path / "clean.csv")
    result = residual_set(run)
    assert np.all(np.isnan(result.kinematic[gaps])) and np.all(np.isnan(result.sim_tip_error[gaps]))
    assert result.summary["tip_rmse_mm"] == pytest.approx(1.0, abs=1e-6)
    assert result.summary["sim_rmse_mm"] == pytest.approx(1.0, abs=1e-6)
    assert result.summary["force_rmse_N"] < 3e-3


def test_kernel_average_preserves_constants_and_matches_the_measured_force(robot, clean_closed):
    run = clean_closed
    t = run.t
    np.testing.assert_allclose(kernel_average(t, np.full(t.size, 2.5), WINDOW), 2.5, atol=1e-12)
    Q = run.tensions[:, 2:] - run.tensions[:, :2]
    force = force_residual(robot, t, run.q, run.tensions, window_s=WINDOW)
    np.testing.assert_allclose(kernel_average(t, Q, WINDOW, held=True), force.measured,
                               atol=1e-12)
    # the general timeline (pieces of any length, used for a declared delay) agrees with the
    # hold when the delay is 1 ns
    nearly = robot.replace(effects=ModelEffects(actuation_delay=1e-9))
    pieces = force_residual(nearly, t, run.q, run.tensions, window_s=WINDOW).measured
    np.testing.assert_allclose(pieces, force.measured, rtol=0, atol=1e-5)
    half = robot.replace(effects=ModelEffects(actuation_delay=0.5 * DT))
    shifted = force_residual(half, t, run.q, run.tensions, window_s=WINDOW).measured
    assert rms(shifted - force.measured) > 1e-3  # N: half a cycle later is another force


def test_bad_input_is_named(robot, clean_closed):
    run = clean_closed
    t, q, T = run.t, run.q, run.tensions
    with pytest.raises(ValueError, match="q has 599 rows but t has 600"):
        force_residual(robot, t, q[:-1], T, window_s=WINDOW)
    with pytest.raises(ValueError, match="tensions has 599 rows"):
        force_residual(robot, t, q, T[:-1], window_s=WINDOW)
    bad_q = q.copy()
    bad_q[40, 1] = np.nan
    with pytest.raises(ValueError, match="q contains NaN.*row 40, column 2"):
        force_residual(robot, t, bad_q, T, window_s=WINDOW)
    with pytest.raises(ValueError, match="q contains NaN.*row 40"):
        kinematic_residual(robot, bad_q, run.tip)
    bad_T = T.copy()
    bad_T[12, 3] = np.nan
    with pytest.raises(ValueError, match="tensions contains NaN.*row 12, column 4"):
        force_residual(robot, t, q, bad_T, window_s=WINDOW)
    with pytest.raises(ValueError, match="tensions contains NaN.*row 12"):
        declared_friction(robot, q, bad_T)
    with pytest.raises(ValueError, match="command_tensions contains NaN.*row 12"):
        free_run(robot, t, bad_T, q[0])
    bad_T[12, 3] = -0.5
    with pytest.raises(ValueError, match="negative tension at row 12: T4"):
        force_residual(robot, t, q, bad_T, window_s=WINDOW)
    bad_t = t.copy()
    bad_t[30] = bad_t[29]
    with pytest.raises(ValueError, match="not strictly increasing.*t\\[30\\]"):
        force_residual(robot, bad_t, q, T, window_s=WINDOW)
    with pytest.raises(ValueError, match="not strictly increasing"):
        free_run(robot, bad_t, T, q[0])
    with pytest.raises(ValueError, match="tip has 600 rows but t has 599|tip has 599 rows"):
        kinematic_residual(robot, q, run.tip[:-1])
    with pytest.raises(ValueError, match="run.q contains NaN"):
        residual_set(SimpleNamespace(t=t, q=bad_q, tensions=T, tip=run.tip, robot=robot))


def test_a_free_run_that_runs_away_names_the_row(robot):
    t = np.arange(120) * DT
    tensions = np.zeros((120, 4))
    tensions[30:, 2] = 5e4  # N: far beyond any stroke
    with pytest.raises(ValueError, match=r"ran away in row 3\d \(t = 0\.\d+ s"):
        free_run(robot, t, tensions, np.zeros(2))


def test_free_run_takes_uneven_rows(robot):
    """Rows of uneven length: the hold follows each row's own duration."""
    rng = np.random.default_rng(5)
    t = np.cumsum(rng.uniform(0.5, 1.5, 200)) * DT
    t -= t[0]
    tensions = np.tile([0.0, 3.0, 2.0, 0.0], (200, 1))
    uneven = free_run(robot, t, tensions, np.zeros(2))
    fine = free_run(robot, t, tensions, np.zeros(2), step=1e-4)
    # m: <= 1 ms steps against 0.1 ms; the difference (measured 2.6 um) is the first-order
    # splitting of the Dahl update from the RK4 step, the plant's own method
    assert rms(uneven.q - fine.q) < 1e-5
    assert np.all(np.diff(uneven.t) > 0) and uneven.q.shape == (200, 2)
    # the constant force settles toward the static equilibrium K q = Q - N_g
    assert np.abs(uneven.q[-1]).max() > 5e-4


def test_a_delayed_switch_acts_at_its_own_instant_in_the_free_run(robot):
    """A delay off the integration grid (0.2 and 0.5 ms past a 60 Hz period, 12 ms) switches
    where it falls within a 1 ms step: the free run agrees with one on a 10 us grid as closely
    as for a delay on the grid (measured 0.037 mm RMS of the tip, all four). Switching at the
    next 1 ms step instead gave 0.063-0.091 mm, and a free run that did not move when the delay
    changed by 0.1 ms."""
    t = np.arange(120) * DT
    tensions = np.array([allocate(program(s), 1.0, 30.0).tensions for s in t])

    def tip(delay, step=1e-3):
        return free_run(robot, t, tensions, np.zeros(2), delay=delay, initial=tensions[0],
                        step=step).tip

    on_grid = rms(tip(DT) - tip(DT, 1e-5))
    for delay in (DT + 2e-4, DT + 5e-4, 0.012):
        assert rms(tip(delay) - tip(delay, 1e-5)) < 1.2 * on_grid, delay
    assert rms(tip(DT + 2e-4) - tip(DT + 3e-4)) > 0.2 * on_grid  # continuous in the delay



# ------------------------------------------------------------- effects the model declares


DECLARED = {  # effect, the summary key it shows in, bound on it when declared (measured)
    "tip_payload": (0.02, "force_rmse_N", 1e-2),  # 5.9 mN
    "backbone_damping": (5.0, "force_rmse_N", 8e-3),  # 3.6 mN
    "tendon_compliance": (2e4, "tip_rmse_mm", 1e-9),  # 1e-15 mm
    "backlash": (3e-4, "tip_rmse_mm", 1e-9),  # 1e-15 mm
    "actuation_delay": (0.02, "sim_rmse_mm", 1e-6),  # declared as the plant's drive realises
    # it (drive_delay, 20.588 ms): 3.5e-13 mm (undeclared 0.47 mm), force 2.6 mN (undeclared
    # 70 mN; declared as 20 ms: 0.071 mm, 10 mN)
    "tracker_latency": (0.03, "tip_rmse_mm", 0.2),  # 0.105 mm: the plant's 1 ms latency
}


def drive_delay(delay: float, spec) -> float:
    """The delay the simulated drive gives a command: it updates the tension at its integration
    steps (ceil(cycle / spec.step) per 60 Hz cycle, aligned with the cycles), the first at or
    after t_j + delay; a real drive has an update period of its own. 20 ms -> 21 steps of
    0.980 ms, 20.588 ms. The free run switches at the delay's own instant, so a model that is
    to replay this plant declares the delay the tendon sees."""
    h = DT / math.ceil(DT / spec.step - 1e-9)
    return math.ceil(delay / h - 1e-9) * h


@pytest.mark.parametrize("effect", list(DECLARED))
def test_a_declared_effect_leaves_no_residual(robot, ideal, effect):
    value, key, bound = DECLARED[effect]
    run = open_loop(robot, ideal.with_effects(**{effect: value}))
    undeclared = residual_set(run).summary
    declared_value = drive_delay(value, ideal) if effect == "actuation_delay" else value
    run.robot = robot.replace(effects=ModelEffects(**{effect: declared_value}))
    declared = residual_set(run).summary
    assert declared[key] < bound, (effect, declared)
    assert undeclared[key] > 5.0 * bound, (effect, undeclared)
    assert declared["force_rmse_N"] < 2e-2, declared
    assert declared["force_rmse_N"] < 0.25 * max(undeclared["force_rmse_N"], 0.06)
    if effect != "tracker_latency":  # the free run replays the plant on its own grid
        assert declared["sim_rmse_mm"] < 1e-6, declared
    else:
        assert declared["sim_rmse_mm"] < 0.2, declared


def test_declared_drive_effects_need_their_inputs(robot, clean_closed):
    run = clean_closed
    compliant = robot.replace(effects=ModelEffects(tendon_compliance=2e4))
    with pytest.raises(ValueError, match="pass the measured tensions"):
        kinematic_residual(compliant, run.q, run.tip)
    late = robot.replace(effects=ModelEffects(tracker_latency=0.03))
    with pytest.raises(ValueError, match="pass the times"):
        kinematic_residual(late, run.q, run.tip)
    # the correction is the simulator's encoder model, q_enc = q + Q / (2 k)
    Q = run.tensions[:, 2:] - run.tensions[:, :2]
    np.testing.assert_allclose(declared_q(compliant, run.q, run.tensions), run.q - Q / 4e4,
                               rtol=0, atol=1e-18)
    np.testing.assert_array_equal(declared_q(robot, run.q), run.q)


# ------------------------------------------------------ declared friction between the rows


@pytest.mark.parametrize("plant", ["ideal", "rig"])
def test_declared_friction_between_rows_follows_a_chattering_run(robot, plant):
    """SMC chatters: the motion reverses inside the cycles. One Dahl update per row misses it
    (measured 0.13 N / 0.11 N RMS off the plant's own state, ideal / rig plant); sub-steps on
    the Hermite path of the encoders and their logged velocities (lag-corrected on the rig,
    whose velocity is a 5 ms difference) follow it (measured 3.6 / 3.1 mN)."""
    params = load_controller("experiment")
    log = run_closed_loop(robot, make_controller("SMC", robot, params),
                          load_trajectory("circle", robot, cycles=1),
                          Simulator(robot, load_plant(plant), rate=RATE), duration=10.0)
    truth = log.true_friction
    row_rate = declared_friction(robot, log.q, log.tensions)
    between = declared_friction(robot, log.q, log.tensions, t=log.t, dq=log.dq)
    assert rms(row_rate - truth) > 0.05
    assert rms(between - truth) < 0.01, rms(between - truth)
    theta = np.hypot(log.q[:, 0], log.q[:, 1]) / robot.R
    pull = np.maximum(log.tensions[:, :2], log.tensions[:, 2:])
    f_c = pull * (1.0 - np.exp(-robot.friction.mu * theta))[:, None]
    assert np.all(np.abs(between[1:]) <= f_c[1:] + 1e-9)  # rows 1..: each row's own tension


def test_velocity_lag_is_recovered_from_a_held_force_path():
    """Piecewise-constant acceleration per row (a held force), velocities read 2.5 ms late
    (a 5 ms difference window): the lag is found from the positions' consistency alone."""
    from control_core.residuals.friction_path import velocity_lag

    rng = np.random.default_rng(4)
    h, n, tau = 1.0 / 60.0, 400, 2.5e-3
    acc = rng.normal(0.0, 0.3, (n, 2))  # m/s^2, a chattering force's accelerations
    t = np.arange(n) * h
    v, q = np.zeros((n, 2)), np.zeros((n, 2))
    for k in range(n - 1):
        v[k + 1] = v[k] + acc[k] * h
        q[k + 1] = q[k] + v[k] * h + 0.5 * acc[k] * h * h
    late = np.vstack([v[:1], v[1:] - tau * acc[:-1]])  # v(t_k - tau), in row k-1's quadratic
    assert velocity_lag(t, q, late) == pytest.approx(tau, abs=2e-4)
    assert velocity_lag(t, q, v) == pytest.approx(0.0, abs=2e-4)


# ------------------------------------------------------- a play set by the direction of motion


def test_encoder_play_follows_the_direction_of_motion(robot, ideal):
    """The simulator's encoder_play: the reading follows q through a play operator of width b
    (never more than b / 2 from q; where it moves, b / 2 behind the motion); the declared
    correction (declared_q) takes most of it out of the kinematic residual (measured in the
    comments), where a force-sided backlash of the same width does not."""
    b = 3e-4
    sim = Simulator(robot, ideal.with_effects(encoder_play=b), rate=RATE)
    frame = sim.reset()
    rows = []
    for _ in range(int(6 * RATE)):
        rows.append((frame.q.copy(), sim.truth.q.copy(), frame.tip.copy(), frame.tensions.copy()))
        frame = sim.step(allocate(program(frame.t), 1.0, 30.0).tensions)
    e, q, tip, tensions = (np.array(c) for c in zip(*rows))
    assert np.all(np.abs(e[:, 0] - q[:, 0]) <= 0.5 * b + 1e-12)
    np.testing.assert_array_equal(e[:, 1], q[:, 1])  # pair 2 has no play
    moved = np.flatnonzero(np.abs(np.diff(e[:, 0])) > 1e-9) + 1
    behind = np.abs(e[moved, 0] - q[moved, 0]
                    + 0.5 * b * np.sign(np.diff(e[:, 0]))[moved - 1]) < 1e-9
    assert behind.mean() > 0.9  # the others: q turned back within the row after e moved
    undeclared = rms(kinematic_residual(robot, e, tip))
    played = robot.replace(effects=ModelEffects(encoder_play=b))
    declared = rms(kinematic_residual(played, e, tip))
    force_sided = rms(kinematic_residual(robot.replace(effects=ModelEffects(backlash=b)), e, tip,
                                         tensions=tensions))
    assert declared < 0.4 * undeclared, (declared, undeclared)  # measured 0.31
    assert force_sided > 0.7 * undeclared, (force_sided, undeclared)
