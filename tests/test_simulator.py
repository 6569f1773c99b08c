"""The simulator driver (drivers/simulator): physics, Dahl/capstan friction, effects, sensors,
plant files.

Signs (CONVENTIONS.md): Q_i = T_{i+2} - T_i; a pulled tendon i makes q_i negative; gravity is
[0, -9.8, 0], so the unloaded arm sags toward -y, i.e. q2 > 0 at rest. The friction f in
``truth.friction`` enters M ddq + C dq + N + f = Q; Dahl drives it toward +f_c sgn(dq) with
f_c = max(T_i, T_{i+2}) (1 - exp(-mu theta)), theta = |q| / R (Appendix B, Eqs. B.1-B.2).

Reference runs at 1020 Hz use the same integration step as the 60 Hz loop (1/60 s in 17 steps
of 1/1020 s), so their states at the integration grid equal the 60 Hz run's bit for bit: they
expose what happens inside a control cycle.
"""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import root

from control_core import (ConfigError, kinetic_energy, load_robot, model_terms,
                          potential_energy, tip_position)
from control_core.config import assets_dir
from control_core.kinematics import point_jacobian, tip_point, tip_position_3d
from drivers.base import CommandError
from control_core import physics as kernel
from drivers.simulator import PlantDivergedError, Simulator, load_plant

RATE = 60.0
FINE = 1020.0  # 17 x 60 Hz: one control cycle per integration step of the 60 Hz run
ZERO = np.zeros(4)


@pytest.fixture(scope="module")
def robot():
    return load_robot("experiment")


@pytest.fixture(scope="module")
def ideal():
    return load_plant("ideal")


@pytest.fixture(scope="module")
def rig():
    return load_plant("rig")


def no_friction(spec):
    return replace(spec, friction=replace(spec.friction, enabled=False))


def run(sim, commands):
    """Step ``sim`` through ``commands``; the frames and the truths after each step."""
    frames, truths = [], []
    for command in commands:
        frames.append(sim.step(np.asarray(command, dtype=float)))
        truths.append(sim.truth)
    return frames, truths


def energy(robot, truth):
    return potential_energy(robot, truth.q) + kinetic_energy(robot, truth.q, truth.dq)


# -- sign conventions ----------------------------------------------------------------------------
def test_rest_sag_is_positive_q2_and_pull_makes_q_negative(robot, ideal):
    spec = no_friction(ideal).with_effects(backbone_damping=100.0)
    rest = run(Simulator(robot, spec, RATE), [ZERO] * 90)[1][-1]
    assert rest.q[1] > 1e-3 and abs(rest.q[0]) < 1e-12  # sags toward -y: q2 > 0
    assert rest.tip[1] < 0.0
    # static balance with no tension: N(q) = 0 (elastic E I q / (L R^2) against gravity)
    np.testing.assert_allclose(model_terms(robot, rest.q, np.zeros(2))[2], 0.0, atol=1e-9)
    pulled = run(Simulator(robot, spec, RATE), [[3.0, 0.0, 0.0, 0.0]] * 90)[1][-1]
    assert pulled.q[0] < -1e-3 and pulled.tip[0] > 1e-3  # tendon 1 on +x pulls q1 < 0, bends to +x
    np.testing.assert_allclose(model_terms(robot, pulled.q, np.zeros(2))[2], [-3.0, 0.0],
                               atol=1e-9)  # N(q) = Q = [T3 - T1, T4 - T2]


# -- 1. energy -----------------------------------------------------------------------------------
@pytest.mark.parametrize("tensions", [ZERO, np.array([1.0, 0.0, 0.0, 0.5])],
                         ids=["no-tension", "constant-tension"])
def test_energy_is_conserved_without_friction(robot, ideal, tensions):
    """T + U - Q.q is constant (a constant Q has potential -Q.q): drift over 2 s below 1e-6 of the
    energy exchanged (the largest kinetic energy). RK4 at 1 ms gives ~1e-8."""
    sim = Simulator(robot, no_friction(ideal), RATE)
    Q = tensions[2:] - tensions[:2]
    first = sim.truth
    _, truths = run(sim, [tensions] * int(2 * RATE))
    truths = [first] + truths
    total = np.array([energy(robot, tr) - Q @ tr.q for tr in truths])
    exchanged = max(kinetic_energy(robot, tr.q, tr.dq) for tr in truths)
    assert exchanged > 1e-4  # J: the arm really swings
    qs = np.array([tr.q for tr in truths])
    if Q.any():
        assert np.ptp(qs[:, 0]) > 1e-3 and np.ptp(qs[:, 1]) > 1e-4  # both pairs move
    assert np.ptp(total) < 1e-6 * exchanged


def test_backbone_damping_dissipates_exactly_d_dq_squared(robot, ideal):
    """With D dq, T + U - Q.q never rises (beyond 1e-6 of the exchange) and falls by
    int D |dq|^2 dt (trapezoid at the integration step, ~1e-4 relative)."""
    D = 0.5
    tensions = np.array([1.0, 0.0, 0.0, 0.5])
    Q = tensions[2:] - tensions[:2]
    spec = no_friction(ideal).with_effects(backbone_damping=D)
    sim = Simulator(robot, spec, FINE)
    first = sim.truth
    _, truths = run(sim, [tensions] * int(2 * FINE))
    truths = [first] + truths
    E = np.array([energy(robot, tr) - Q @ tr.q for tr in truths])
    exchanged = max(kinetic_energy(robot, tr.q, tr.dq) for tr in truths)
    assert np.max(np.diff(E)) <= 1e-6 * exchanged
    power = np.array([D * tr.dq @ tr.dq for tr in truths])
    dissipated = np.trapezoid(power, dx=1.0 / FINE)
    assert E[0] - E[-1] > 0.2 * exchanged  # a visible decay
    for i in range(2):  # each pair's damping dissipates its own share
        assert np.trapezoid([D * tr.dq[i] ** 2 for tr in truths], dx=1 / FINE) > 0.05 * dissipated
    assert E[0] - E[-1] == pytest.approx(dissipated, rel=1e-3)
    # the undamped arm, same start, keeps its energy: the loss is the damping's
    undamped = run(Simulator(robot, no_friction(ideal), FINE), [tensions] * int(2 * FINE))[1][-1]
    assert abs(energy(robot, undamped) - Q @ undamped.q - E[0]) < 1e-6 * exchanged


# -- 2. Dahl friction, kernel.dahl_update --------------------------------------------------------
SIGMA = 5000.0


def b1_explicit(f, dx, f_c, sigma, alpha, n=4000):
    """Eq. B.1 (CONVENTIONS.md form) over a displacement dx at fixed f_c, explicit RK4, n steps."""
    d = 1.0 if dx > 0 else -1.0
    h = dx / n

    def rate(f):
        w = 1.0 - f * d / f_c
        return sigma * abs(w) ** alpha * math.copysign(1.0, w)

    for _ in range(n):
        k1 = rate(f)
        k2 = rate(f + 0.5 * h * k1)
        k3 = rate(f + 0.5 * h * k2)
        k4 = rate(f + h * k3)
        f += h * (k1 + 2 * k2 + 2 * k3 + k4) / 6.0
    return f


@pytest.mark.parametrize("alpha", [1.0, 0.5, 2.0])
def test_dahl_bound_holds_for_random_sequences(alpha):
    rng = np.random.default_rng(1)
    f, f_c, hits_zero = 0.0, 1.0, 0
    for _ in range(5000):
        r = rng.random()
        if r < 0.05:
            f_c = 0.0  # the pair switches tendons
        elif r < 0.15:
            f_c = float(rng.choice([0.01, 0.2, 3.0, 10.0]))  # jumps up and down
        elif r < 0.5:
            f_c = max(0.0, f_c * (1.0 + 0.2 * rng.standard_normal()))
        dx = float(rng.standard_normal() * 10.0 ** rng.uniform(-8, -3))
        f = kernel.dahl_update(f, dx, f_c, SIGMA, alpha)
        assert abs(f) <= f_c * (1.0 + 1e-12)
        if f_c == 0.0:
            hits_zero += 1
            assert f == 0.0
    assert hits_zero > 100


@pytest.mark.parametrize("alpha", [1.0, 0.5, 2.0])
@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_dahl_steady_sliding_converges_to_fc(alpha, direction):
    f_c, f = 0.5, -0.3 * direction
    step = direction * 1e-5  # kappa = sigma |dx| / f_c = 0.1 per step
    history = []
    for _ in range(20000):  # kappa 2000 in all
        f = kernel.dahl_update(f, step, f_c, SIGMA, alpha)
        history.append(f * direction)
    history = np.array(history)
    assert np.all(np.diff(history) >= -1e-15)  # monotone toward the Coulomb level
    assert history[-1] == pytest.approx(f_c, rel=1e-3)
    if alpha == 1.0:
        assert history[250] == pytest.approx(f_c, rel=1e-9)  # exponential: e^-25 after kappa 25


def test_dahl_initial_slope_after_reversal_is_two_sigma():
    f_c = 0.5
    for dx in (1e-9, -1e-9):
        start = -math.copysign(f_c, dx)  # saturated against the new direction of travel
        slope = (kernel.dahl_update(start, dx, f_c, SIGMA, 1.0) - start) / dx
        assert slope == pytest.approx(2.0 * SIGMA, rel=1e-4)
        # continuing in the saturated direction: no change
        assert kernel.dahl_update(start, -dx, f_c, SIGMA, 1.0) == pytest.approx(start, abs=1e-15)
    # from f = 0 the slope is sigma
    assert kernel.dahl_update(0.0, 1e-9, f_c, SIGMA, 1.0) / 1e-9 == pytest.approx(SIGMA, rel=1e-4)


def test_dahl_alpha_one_is_exact_solution_of_b1():
    """A sequence of steps with reversals and a changing f_c, each step against a fine explicit
    integration of Eq. B.1 from the same state; and splitting a step changes nothing."""
    rng = np.random.default_rng(3)
    f = 0.0
    for _ in range(40):
        f_c = float(rng.uniform(0.05, 1.0))
        dx = float(rng.choice([-1, 1]) * 10.0 ** rng.uniform(-6.5, -4))
        new = kernel.dahl_update(f, dx, f_c, SIGMA, 1.0)
        start = min(max(f, -f_c), f_c)
        assert new == pytest.approx(b1_explicit(start, dx, f_c, SIGMA, 1.0, n=400),
                                    abs=1e-9 * f_c)
        half = kernel.dahl_update(kernel.dahl_update(f, dx / 2, f_c, SIGMA, 1.0), dx / 2, f_c,
                                  SIGMA, 1.0)
        assert half == pytest.approx(new, abs=1e-12 * f_c)  # rate independent, exact
        f = new


@pytest.mark.parametrize("alpha", [0.5, 2.0])
def test_dahl_alpha_not_one_follows_b1_over_a_step(alpha):
    f_c = 0.3
    for f0, dx in [(0.0, 6e-5), (-0.3, 6e-5), (0.1, -3e-5)]:
        exact = b1_explicit(f0, dx, f_c, SIGMA, alpha)
        assert kernel.dahl_update(f0, dx, f_c, SIGMA, alpha) == pytest.approx(exact,
                                                                              abs=1e-3 * f_c)


@pytest.mark.parametrize("alpha", [0.5, 2.0])
def test_dahl_alpha_not_one_is_consistent_with_b1(alpha):
    """For alpha != 1 one update is a first-order step of Eq. B.1: its error is at most
    |u''| kappa^2 / 2 <= alpha 2^(2 alpha - 1) kappa^2 / 2 (u = f sgn(dx) / f_c, derivatives in
    kappa = sigma |dx| / f_c), so n steps over a fixed travel converge to the B.1 solution as
    1/n."""
    f_c = 0.3
    for f0, direction in [(0.0, 1.0), (-0.3, 1.0), (0.1, -1.0), (0.25, 1.0)]:
        for kappa in (1e-2, 1e-3):
            dx = direction * kappa * f_c / SIGMA
            exact = b1_explicit(f0, dx, f_c, SIGMA, alpha, n=200)
            bound = 1.25 * alpha * 2 ** (2 * alpha - 1) * kappa ** 2 / 2 * f_c
            assert abs(kernel.dahl_update(f0, dx, f_c, SIGMA, alpha) - exact) <= bound
    travel = 0.5 * f_c / SIGMA  # kappa 0.5 in all, from the opposite saturation
    exact = b1_explicit(-f_c, travel, f_c, SIGMA, alpha)
    errors = []
    for n in (50, 500):
        f = -f_c
        for _ in range(n):
            f = kernel.dahl_update(f, travel / n, f_c, SIGMA, alpha)
        errors.append(abs(f - exact))
    # the closed-form update is exact: many small steps and one large one agree with B.1
    assert max(errors) < 1e-9 * f_c


def test_dahl_hysteresis_loop_dissipates_and_closes():
    """dx: 0 -> +A, then cycles +A -> -A -> +A. The first cycle starts on the virgin curve; from
    the second on the loop is closed, retraces itself, and its area (the work done against the
    friction) is the closed form of the steady alpha = 1 loop,
    4 f_c [A - (1 + r) (f_c / sigma) (1 - e^-2k) / 2],  r = tanh(k),  k = sigma A / f_c."""
    f_c, n = 0.4, 2000
    A = 3.0 * f_c / SIGMA
    cycle_x = np.concatenate([np.linspace(A, -A, 2 * n + 1), np.linspace(-A, A, 2 * n + 1)[1:]])
    f = 0.0
    for dx in np.diff(np.linspace(0, A, n + 1)):
        f = kernel.dahl_update(f, float(dx), f_c, SIGMA, 1.0)
    virgin_top = f
    assert virgin_top == pytest.approx(f_c * (1 - math.exp(-3.0)), rel=1e-12)
    cycles = []
    for _ in range(3):
        fs = [f]
        for dx in np.diff(cycle_x):
            f = kernel.dahl_update(f, float(dx), f_c, SIGMA, 1.0)
            fs.append(f)
        cycles.append(np.array(fs))
    k = SIGMA * A / f_c
    r = math.tanh(k)
    expected = 4 * f_c * (A - (1 + r) * (f_c / SIGMA) * (1 - math.exp(-2 * k)) / 2)
    areas = [np.trapezoid(fs, cycle_x) for fs in cycles]
    assert all(0.0 < area < 4 * f_c * A for area in areas)  # dissipative, below Coulomb's box
    assert abs(cycles[0][-1] - cycles[0][0]) > 0.01 * f_c  # the first one is not closed ...
    for fs, area in zip(cycles[1:], areas[1:]):  # ... the later ones are
        assert fs[-1] == pytest.approx(fs[0], abs=1e-4 * f_c)
        assert fs[0] == pytest.approx(f_c * r, abs=1e-4 * f_c)  # the steady loop's tip
        assert area == pytest.approx(expected, rel=1e-5)
    np.testing.assert_allclose(cycles[2], cycles[1], atol=1e-6 * f_c)


# -- 3. friction in closed conditions ------------------------------------------------------------
def test_plant_friction_within_capstan_bound_and_opposes_sliding(robot, ideal):
    """Pair 1 alternates its pulling tendon (f_c passes through zero); pair 2 keeps both tendons
    taut (T_pull is the larger, not the sum) and oscillates. Every
    integration step (1020 Hz reference run): |f_i| <= max(T_i, T_i+2) (1 - e^-mu theta), and
    once a pair has slid one way by 5 f_c / sigma, f_i sgn(dq_i) > 0.9 f_c."""
    sim = Simulator(robot, ideal, FINE)
    mu, sigma = robot.friction.mu, robot.friction.sigma
    assert (sim.mu, sim.sigma, sim.alpha) == (mu, sigma, robot.friction.alpha)
    times = np.arange(1, int(1.5 * FINE) + 1) / FINE
    commands = []
    for t in times:
        s = 5.0 * math.sin(2 * math.pi * 1.5 * t)
        commands.append([max(s, 0.0), 2.0 + math.sin(2 * math.pi * 2.5 * t), max(-s, 0.0), 1.0])
    _, truths = run(sim, commands)
    q = np.array([tr.q for tr in truths])
    dq = np.array([tr.dq for tr in truths])
    f = np.array([tr.friction for tr in truths])
    T = np.array([tr.tensions for tr in truths])
    np.testing.assert_array_equal(T, commands)
    theta = np.hypot(q[:, 0], q[:, 1]) / robot.R
    f_c = np.maximum(T[:, :2], T[:, 2:]) * (1.0 - np.exp(-mu * theta))[:, None]
    assert np.all(np.abs(f) <= f_c * (1 + 1e-12) + 1e-15)
    assert np.min(f_c[:, 0]) < 1e-3 * np.max(f_c[:, 0]) and np.ptp(q[:, 0]) > 4e-3  # switches
    sliding_checked = 0
    window = 10
    for j in range(window, len(truths)):
        for i in range(2):
            travel = q[j, i] - q[j - window, i]
            monotone = np.all(np.sign(np.diff(q[j - window:j + 1, i])) == np.sign(travel))
            if monotone and abs(travel) > 5 * f_c[j, i] / sigma and f_c[j, i] > 0.05:
                assert f[j, i] * np.sign(dq[j, i]) > 0.9 * f_c[j, i]
                sliding_checked += 1
    assert sliding_checked > 200


# -- 4. slack and command errors ----------------------------------------------------------------
def test_negative_command_is_slack_and_counted(robot, rig):
    pushing, taut = Simulator(robot, rig, RATE), Simulator(robot, rig, RATE)
    command = np.array([-2.0, 3.0, 1.0, -0.5])
    a = run(pushing, [command] * 30)
    b = run(taut, [np.maximum(command, 0.0)] * 30)
    for (fa, ta), (fb, tb) in zip(zip(*a), zip(*b)):
        np.testing.assert_array_equal(ta.q, tb.q)
        np.testing.assert_array_equal(ta.dq, tb.dq)
        np.testing.assert_array_equal(ta.friction, tb.friction)
        np.testing.assert_array_equal(ta.tensions, [0.0, 3.0, 1.0, 0.0])
        np.testing.assert_array_equal(fa.tensions, fb.tensions)  # same noise draws too
    assert pushing.slack_count == 2 * 30 and taut.slack_count == 0
    pushing.reset()
    assert pushing.slack_count == 0


@pytest.mark.parametrize("bad", [[math.nan, 0, 0, 0], [0, math.inf, 0, 0], [0, 0, -math.inf, 0],
                                 [1.0, 2.0, 3.0], np.zeros((2, 2)), [0, 0, 0, 0, 0]])
def test_bad_command_raises_and_changes_nothing(robot, ideal, bad):
    sim = Simulator(robot, ideal, RATE)
    sim.step([1.0, 0.0, 0.0, 0.0])
    before = sim.truth
    with pytest.raises(CommandError):
        sim.step(np.asarray(bad, dtype=float))
    after = sim.truth
    assert after.t == before.t
    np.testing.assert_array_equal(after.q, before.q)
    np.testing.assert_array_equal(after.dq, before.dq)


# -- 5. effects' signatures ---------------------------------------------------------------------
def test_actuation_delay_shifts_the_response_by_the_delay(robot, ideal):
    """Weightless arm at rest: nothing moves until the delay, then it moves exactly as the
    undelayed arm did `delay` earlier (1 kHz loop: 1 integration step per cycle)."""
    weightless = robot.replace(gravity=np.zeros(3))
    delay, rate = 0.020, 1000.0
    steps = round(delay * rate)
    command = np.array([2.0, 0.0, 0.0, 1.0])
    late = run(Simulator(weightless, ideal.with_effects(actuation_delay=delay), rate),
               [command] * 80)[1]
    prompt = run(Simulator(weightless, ideal, rate), [command] * 80)[1]
    for tr in late[:steps]:  # t <= delay
        np.testing.assert_array_equal(tr.q, 0.0)
        np.testing.assert_array_equal(tr.tensions, 0.0)
    assert np.all(np.abs(late[steps].q) > 1e-9)  # moving right after the delay
    for j in range(steps, 80):
        assert late[j].t == pytest.approx(prompt[j - steps].t + delay, abs=1e-9)
        np.testing.assert_allclose(late[j].q, prompt[j - steps].q, rtol=1e-12, atol=1e-18)


def test_a_delayed_command_is_the_one_sent_even_if_the_caller_reuses_its_array(robot, ideal):
    sim = Simulator(robot, ideal.with_effects(actuation_delay=0.050), RATE)
    buffer = np.array([2.0, 0.0, 0.0, 0.0])
    for _ in range(3):
        sim.step(buffer)
    buffer[:] = 0.0  # rewritten in place while the 2 N commands are still queued
    for _ in range(3):
        sim.step(buffer)
    assert sim.truth.q[0] < -1e-6  # the queued 2 N acted


def test_actuation_delay_at_60hz(robot, ideal):
    weightless = robot.replace(gravity=np.zeros(3))
    sim = Simulator(weightless, ideal.with_effects(actuation_delay=0.020), RATE)
    _, truths = run(sim, [[2.0, 0.0, 0.0, 0.0]] + [ZERO] * 3)
    np.testing.assert_array_equal(truths[0].q, 0.0)  # t = 16.7 ms < 20 ms
    assert truths[1].q[0] < -1e-7  # the command acted from 20 ms
    np.testing.assert_array_equal(truths[1].tensions, [2.0, 0.0, 0.0, 0.0])  # still held
    np.testing.assert_array_equal(truths[2].tensions, 0.0)  # the zero command from 36.7 ms


def test_tendon_compliance_offsets_the_encoder_by_q_over_2k(robot, ideal):
    k = 20e3
    commands = [[5.0, 0.0, 0.0, 2.0]] * 10 + [[0.0, 1.0, 4.0, 0.0]] * 10 + [ZERO] * 5
    soft = run(Simulator(robot, ideal.with_effects(tendon_compliance=k), RATE), commands)
    rigid = run(Simulator(robot, ideal, RATE), commands)
    for frame, tr, tr_rigid in zip(*soft, rigid[1]):
        Q = tr.tensions[2:] - tr.tensions[:2]
        np.testing.assert_allclose(frame.q - tr.q, Q / (2 * k), rtol=1e-9, atol=1e-15)
        np.testing.assert_array_equal(tr.q, tr_rigid.q)  # the dynamics are unchanged
    assert abs(soft[0][0].q[0] - soft[1][0].q[0] - (-5.0 / (2 * k))) < 1e-12  # pulled: reads short


@pytest.mark.parametrize("pair", [1, 2])
def test_backlash_offsets_one_pair_by_half_play_with_sign_of_q(robot, ideal, pair):
    b, i, other = 3e-4, pair - 1, 2 - pair
    pull_i = np.zeros(4)
    pull_i[i] = 2.0  # Q_i < 0
    push_i = np.zeros(4)
    push_i[i + 2] = 2.0  # Q_i > 0
    commands = [push_i] * 5 + [pull_i] * 5 + [ZERO] * 5 + [push_i] * 5
    expected_sign = [1] * 5 + [-1] * 5 + [-1] * 5 + [1] * 5  # Q_i = 0 keeps the last side
    spec = ideal.with_effects(backlash=b, backlash_pair=pair)
    frames, truths = run(Simulator(robot, spec, RATE), commands)
    plain = run(Simulator(robot, ideal, RATE), commands)[1]
    for frame, tr, tr_plain, sign in zip(frames, truths, plain, expected_sign):
        offset = frame.q - tr.q
        assert offset[i] == pytest.approx(sign * b / 2, abs=1e-15)
        assert offset[other] == 0.0
        np.testing.assert_array_equal(tr.q, tr_plain.q)


def static_equilibrium(robot, q0, extra):
    """q with N(q) + extra(q) = 0 (no tension), extra the generalized force of a load."""
    def residual(q):
        return model_terms(robot, q, np.zeros(2))[2] + extra(q)

    q = root(residual, q0, tol=1e-13).x
    assert np.max(np.abs(residual(q))) < 1e-9  # N; the stiffness is ~2000 N/m
    return q


def settled(robot, spec, seconds=2.0):
    """The true state after ``seconds`` of no tension, friction off, damped near critically."""
    spec = no_friction(spec).with_effects(backbone_damping=150.0)
    sim = Simulator(robot, spec, RATE)
    return run(sim, [ZERO] * int(seconds * RATE))[1][-1]


def test_tip_payload_sags_like_a_tip_weight_and_like_a_constant_load(robot, ideal):
    m = 0.02
    g = robot.gravity
    none = settled(robot, ideal)
    payload = settled(robot, ideal.with_effects(tip_payload=m))
    load = settled(robot, ideal.with_load(m, "constant"))
    tip = tip_point(robot)
    expected = static_equilibrium(robot, payload.q,
                                  lambda q: -m * point_jacobian(robot, tip, q).T @ g)
    np.testing.assert_allclose(payload.q, expected, rtol=0, atol=1e-10)
    assert payload.q[1] > none.q[1] + 0.5e-3 and payload.tip[1] < none.tip[1]
    np.testing.assert_array_equal(payload.q, load.q)
    np.testing.assert_array_equal(payload.tip, load.tip)


def test_tracker_latency_reports_the_tip_latency_earlier(robot, ideal):
    latency = 0.030
    spec = ideal.with_effects(tracker_latency=latency)
    command = np.array([4.0, 0.0, 0.0, 1.0])
    frames, truths = run(Simulator(robot, spec, RATE), [command] * 60)
    fine_sim = Simulator(robot, ideal, FINE)
    grid = [fine_sim.truth.tip] + [tr.tip for tr in run(fine_sim, [command] * 60 * 17)[1]]
    grid = np.array(grid)  # the true tip at j / 1020 s
    np.testing.assert_array_equal(grid[17::17], [tr.tip for tr in truths])  # same grid
    lagged = 0
    for frame in frames:
        seen = frame.t - latency
        if seen <= 0:
            np.testing.assert_allclose(frame.tip, grid[0], atol=1e-15)
            continue
        x = seen * FINE
        j = int(math.floor(x))
        true_then = grid[j] + (x - j) * (grid[j + 1] - grid[j])
        one_step = np.max(np.abs(grid[j + 1] - grid[j]))
        assert np.max(np.abs(frame.tip - true_then)) <= one_step + 1e-15
        np.testing.assert_array_equal(frame.tip, grid[j])  # the last sample at or before, no later
        true_now = grid[round(frame.t * FINE)]
        if np.max(np.abs(true_now - true_then)) > 10 * one_step:
            assert np.max(np.abs(frame.tip - true_now)) > 5 * one_step
            lagged += 1
    assert lagged > 10


def test_a_tip_offset_moves_the_arm_s_tip_off_the_arc_and_nothing_else(robot, ideal):
    """The tip sits d from the CC arc's end of the true q (true tip and tracker alike); q, the
    encoders and the dynamics are those of the arm without it."""
    from control_core import tip_position

    d = (1e-3, -2.5e-3)
    commands = [np.array([4.0, 0.0, 0.0, 1.0])] * 30
    plain, plain_truth = run(Simulator(robot, ideal, RATE), commands)
    sim = Simulator(robot, ideal.with_effects(tip_offset_x=d[0], tip_offset_y=d[1]), RATE)
    assert sim.compiled_step_refusal() == "the plant has a tip offset"
    frames, truths = run(sim, commands)
    assert sum(frame.tip is not None for frame in frames) >= 10
    for frame, truth, before, before_truth in zip(frames, truths, plain, plain_truth):
        np.testing.assert_array_equal(frame.q, before.q)
        np.testing.assert_allclose(truth.tip, tip_position(robot, truth.q) + d, atol=1e-12)
        np.testing.assert_allclose(truth.tip - before_truth.tip, d, atol=1e-12)
        if frame.tip is not None:
            np.testing.assert_allclose(frame.tip, truth.tip, atol=1e-12)  # (ideal: no noise)


def test_tracker_without_latency_is_the_true_tip(robot, ideal):
    frames, truths = run(Simulator(robot, ideal, RATE), [[4.0, 0.0, 0.0, 1.0]] * 20)
    for frame, tr in zip(frames, truths):
        np.testing.assert_array_equal(frame.tip, tr.tip)
        np.testing.assert_allclose(tr.tip, tip_position(robot, tr.q), rtol=1e-12, atol=1e-15)


def test_constant_load_acts_from_its_start(robot, ideal):
    start = 0.5
    spec = no_friction(ideal).with_effects(backbone_damping=100.0)
    loaded = run(Simulator(robot, spec.with_load(0.05, "constant", start), RATE), [ZERO] * 120)[1]
    free = run(Simulator(robot, spec, RATE), [ZERO] * 120)[1]
    n = round(start * RATE)
    for a, b in zip(loaded[:n], free[:n]):  # up to t = 0.5 s
        np.testing.assert_array_equal(a.q, b.q)
    assert loaded[n].q[1] > free[n].q[1] + 1e-6  # the next frame already sags more
    assert loaded[-1].q[1] > free[-1].q[1] + 1e-3


def test_constant_load_starting_inside_a_cycle_acts_within_that_cycle(robot, ideal):
    spec = no_friction(ideal)
    start = 0.51  # inside the cycle [0.5, 0.5167]
    loaded = run(Simulator(robot, spec.with_load(0.05, "constant", start), RATE), [ZERO] * 31)[1]
    free = run(Simulator(robot, spec, RATE), [ZERO] * 31)[1]
    assert loaded[-1].t > start
    assert loaded[-1].q[1] > free[-1].q[1]


def test_pulley_load_pulls_the_tip_toward_the_pulley(robot, ideal):
    m = 0.05
    spec = ideal.with_load(m, "pulley")
    pulley = np.array(spec.load.pulley)
    none = settled(robot, ideal)
    pulled = settled(robot, spec)
    shift = pulled.tip - none.tip
    toward = pulley[:2] - none.tip
    assert shift @ toward > 0.0 and shift[0] > 1e-3  # the pulley is at +x
    tip = tip_point(robot)
    g = float(np.linalg.norm(robot.gravity))

    def string(q):
        direction = pulley - tip_position_3d(robot, q)
        force = m * g * direction / np.linalg.norm(direction)
        return -point_jacobian(robot, tip, q).T @ force

    np.testing.assert_allclose(pulled.q, static_equilibrium(robot, pulled.q, string), atol=1e-10)


# -- 6. sensors (plant "rig") -------------------------------------------------------------------
def rig_commands(n):
    t = np.arange(n) / RATE
    s = 4.0 * np.sin(2 * np.pi * 0.5 * t)
    return np.stack([np.maximum(s, 0) + 1.0, np.full(n, 3.0), np.maximum(-s, 0) + 1.0,
                     np.zeros(n)], axis=1)


@pytest.fixture(scope="module")
def rig_run(robot, rig):
    sim = Simulator(robot, rig, RATE)
    first = sim.reset()
    frames, truths = run(sim, rig_commands(600))
    return first, frames, truths


def test_encoder_reads_whole_counts(rig, rig_run):
    _, frames, truths = rig_run
    res = rig.sensors.encoder_resolution
    assert res == pytest.approx(0.5e-6)
    q = np.array([f.q for f in frames])
    counts = q / res
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    true = np.array([tr.q for tr in truths])
    assert np.max(np.abs(q - true)) <= res / 2 * (1 + 1e-9)
    assert len(np.unique(np.round(counts[:, 0]))) > 100


def test_tracker_noise_has_the_spec_rms(rig, rig_run):
    _, frames, truths = rig_run
    error = np.array([f.tip - tr.tip for f, tr in zip(frames, truths)])
    sd = rig.sensors.tracker_noise
    assert len(error) == 600
    rms = np.sqrt(np.mean(error ** 2, axis=0))
    np.testing.assert_allclose(rms, sd, rtol=0.2)
    assert np.all(np.abs(error.mean(axis=0)) < 4 * sd / math.sqrt(len(error)))


def test_tracker_at_half_the_loop_rate_skips_every_other_frame(robot, rig):
    spec = replace(rig, sensors=replace(rig.sensors, tracker_rate=30.0))
    sim = Simulator(robot, spec, RATE)
    frames = [sim.reset()] + run(sim, [ZERO] * 300)[0]
    present = [f.tip is not None for f in frames]
    assert present == [k % 2 == 0 for k in range(len(frames))]


def test_tracker_rate_not_dividing_the_loop_rate_keeps_its_mean_rate(robot, rig):
    spec = replace(rig, sensors=replace(rig.sensors, tracker_rate=45.0))
    sim = Simulator(robot, spec, RATE)
    frames = [sim.reset()] + run(sim, [ZERO] * 599)[0]
    present = np.array([f.tip is not None for f in frames])
    assert present.sum() == 450  # 45 Hz over 10 s: three frames in four
    assert present.reshape(-1, 4).sum(axis=1).tolist() == [3] * 150


def test_tension_readings_are_nonnegative_with_spec_noise(rig, rig_run):
    _, frames, truths = rig_run
    measured = np.array([f.tensions for f in frames])
    applied = np.array([tr.tensions for tr in truths])
    np.testing.assert_array_equal(applied, rig_commands(600))
    assert np.all(measured >= 0.0)
    sd = rig.sensors.tension_noise
    taut = applied > 20 * sd  # where the clip at 0 cannot act
    error = (measured - applied)[taut]
    assert error.size > 1000
    assert np.sqrt(np.mean(error ** 2)) == pytest.approx(sd, rel=0.2)
    assert abs(error.mean()) < 4 * sd / math.sqrt(error.size)
    slack = measured[applied == 0.0]  # T4: a slack tendon's tared cell reads exactly 0, so the
    assert slack.size == 600 and np.all(slack == 0.0)  # log's T >= 0 clip cannot bias Q


def test_velocity_is_the_encoder_difference_over_the_window(robot, rig, rig_run):
    """dq = (count(t) - count(t - n h)) res / (n h), n h the window rounded to whole steps. The
    encoder history inside each cycle comes from a 1020 Hz reference run (same grid)."""
    _, frames, truths = rig_run
    res, window = rig.sensors.encoder_resolution, rig.sensors.velocity_window
    h = 1.0 / FINE
    n = round(window / h)
    assert abs(n * h - window) <= h / 2
    reference = replace(rig, sensors=replace(rig.sensors, velocity_window=0.0))
    fine_sim = Simulator(robot, reference, FINE)
    fine_commands = np.repeat(rig_commands(600), 17, axis=0)
    grid = np.array([fine_sim.truth.q] + [tr.q for tr in run(fine_sim, fine_commands)[1]])
    np.testing.assert_array_equal(grid[17::17], [tr.q for tr in truths])
    counts = np.round(grid / res)
    for k, frame in enumerate(frames, start=1):
        j = 17 * k
        expected = (counts[j] - counts[j - n]) * res / (n * h)
        np.testing.assert_allclose(frame.dq, expected, rtol=1e-9, atol=1e-12)
    # and it tracks the true velocity to about a count per window
    dq = np.array([f.dq for f in frames])
    true = np.array([tr.dq for tr in truths])
    assert np.sqrt(np.mean((dq - true) ** 2)) < 0.1 * np.sqrt(np.mean(true ** 2))


def test_a_window_longer_than_the_cycle_differences_over_earlier_cycles(robot, rig):
    """At about 1 kHz the rig's 5 ms window spans five cycles: dq is still the count difference
    over the window, the counts before the reset those of the arm at rest where it started."""
    res, window = rig.sensors.encoder_resolution, rig.sensors.velocity_window
    n = round(window * FINE)
    assert n > 1
    commands = np.repeat(rig_commands(60), 17, axis=0)
    windowed = Simulator(robot, rig, FINE)
    windowed.reset()
    frames = run(windowed, commands)[0]
    reference = Simulator(robot, replace(rig, sensors=replace(rig.sensors, velocity_window=0.0)),
                          FINE)
    grid = np.array([reference.truth.q] + [tr.q for tr in run(reference, commands)[1]])
    counts = np.round(grid / res)
    for k, frame in enumerate(frames, start=1):
        expected = (counts[k] - counts[max(k - n, 0)]) * res * FINE / n
        np.testing.assert_allclose(frame.dq, expected, rtol=1e-9, atol=1e-12)
    assert np.abs([f.dq for f in frames]).max() > 0.0  # it moved


def test_rig_first_frame_is_the_straight_arm_at_rest(rig, rig_run):
    first, _, _ = rig_run
    assert first.t == 0.0
    np.testing.assert_array_equal(first.q, 0.0)
    np.testing.assert_array_equal(first.dq, 0.0)
    assert first.tip is not None and np.all(np.abs(first.tip) < 5 * rig.sensors.tracker_noise)
    assert np.all(first.tensions >= 0.0)


# -- 7. divergence ------------------------------------------------------------------------------
@pytest.mark.parametrize("force, why", [(1e3, "ran away"), (1e300, "not finite")])
def test_huge_command_raises_diverged_naming_the_time(robot, ideal, force, why):
    sim = Simulator(robot, ideal, RATE)
    with pytest.raises(PlantDivergedError, match=r"ran away or became non-finite at t = 0\.0\d+ s"):
        sim.step([force, 0.0, 0.0, 0.0])
    frame = sim.reset()  # reset recovers
    assert frame.t == 0.0 and np.all(frame.q == 0.0)
    assert np.all(np.isfinite(sim.step(ZERO).q))


@pytest.mark.parametrize("commands", [[[2e3, 0, 0, 0]], [[1e4, 0, 0, 0]], [[1e7, 0, 0, 0]],
                                      [[1e3, 0, 0, 0], [0, 0, 0, 0]]],
                         ids=["2e3", "1e4", "1e7", "after-runaway"])
def test_any_runaway_raises_plant_diverged(robot, ideal, commands):
    sim = Simulator(robot, ideal, RATE)
    for k, command in enumerate(commands):
        # the time of the integration step that ran away, inside the first cycle; once diverged,
        # every further step refuses until reset()
        message = r"at t = 0\.0\d+ s" + (r".*reset\(\) before stepping again" if k else "")
        with pytest.raises(PlantDivergedError, match=message):
            sim.step(np.array(command, dtype=float))


def test_plant_never_returns_a_nan_frame(robot, rig):
    rng = np.random.default_rng(5)
    for _ in range(6):
        sim = Simulator(robot, rig, RATE)
        scale = 10.0 ** rng.uniform(0, 3)  # a wide range of magnitudes
        for _ in range(40):
            try:
                frame = sim.step(rng.uniform(-1, 1, 4) * scale)
            except PlantDivergedError:
                break
            values = [frame.t, *frame.q, *frame.dq, *frame.tensions]
            if frame.tip is not None:
                values += list(frame.tip)
            assert all(math.isfinite(v) for v in values)


# -- 8. determinism -----------------------------------------------------------------------------
def frames_equal(a, b):
    return (a.t == b.t and np.array_equal(a.q, b.q) and np.array_equal(a.dq, b.dq)
            and np.array_equal(a.tensions, b.tensions)
            and ((a.tip is None and b.tip is None) or np.array_equal(a.tip, b.tip)))


def test_same_seed_same_frames_other_seed_other_noise(robot, rig):
    commands = rig_commands(60)
    a, b, c = (Simulator(robot, rig, RATE) for _ in range(3))
    run(a, commands[:13])  # a has been used before: reset must forget it
    fa, ta = run_from_reset(a, 7, commands)
    fb, _ = run_from_reset(b, 7, commands)
    assert all(frames_equal(x, y) for x, y in zip(fa, fb))
    fresh = Simulator(robot, replace(rig, seed=7), RATE)  # the spec's seed is the default
    assert all(frames_equal(x, y) for x, y in zip(fa, run_from_reset(fresh, None, commands)[0]))
    fc, tc = run_from_reset(c, 8, commands)
    assert all(np.all(x.tip != y.tip) for x, y in zip(fa, fc))
    assert any(np.any(x.tensions != y.tensions) for x, y in zip(fa, fc))
    for x, y in zip(ta, tc):  # the noise never feeds the physics
        np.testing.assert_array_equal(x.q, y.q)
        np.testing.assert_array_equal(x.friction, y.friction)


def run_from_reset(sim, seed, commands):
    first = sim.reset(seed)
    frames, truths = run(sim, commands)
    return [first] + frames, [sim.truth] + truths


# -- 9. plant file validation -------------------------------------------------------------------
RIG_TOML = (assets_dir() / "plants" / "rig.toml").read_text()


def write(tmp_path, text, name="plant.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def config_error(path):
    with pytest.raises(ConfigError) as info:
        load_plant(path)
    return info.value


def test_bundled_rig_reads_as_documented(rig):
    assert rig.step == 1e-3 and rig.friction.enabled and rig.friction.mu is None
    assert rig.sensors.tracker_noise == pytest.approx(0.15e-3)
    assert rig.sensors.velocity_window == pytest.approx(5e-3)
    assert rig.load.pulley == pytest.approx((0.25, 0.0, 0.15))
    assert rig.effects == type(rig.effects)()  # every effect off


def test_enabled_effect_is_read_in_si(tmp_path):
    text = RIG_TOML.replace('[effects.backlash]\nenabled = false',
                            '[effects.backlash]\nenabled = true')
    text = text.replace('[effects.actuation_delay]\nenabled = false',
                        '[effects.actuation_delay]\nenabled = true')
    spec = load_plant(write(tmp_path, text))
    assert spec.effects.backlash == pytest.approx(0.3e-3) and spec.effects.backlash_pair == 1
    assert spec.effects.actuation_delay == pytest.approx(0.020)
    assert spec.effects.tracker_latency == 0.0
    text = RIG_TOML.replace('[effects.tip_offset]\nenabled = false',
                            '[effects.tip_offset]\nenabled = true')
    spec = load_plant(write(tmp_path, text))
    assert (spec.effects.tip_offset_x, spec.effects.tip_offset_y) == (0.0, pytest.approx(-2e-3))


def test_unknown_effect_table_is_rejected(tmp_path):
    path = write(tmp_path, RIG_TOML + '\n[effects.friction_boost]\nenabled = true\n')
    error = config_error(path)
    assert str(path) in str(error) and "friction_boost" in error.key


def test_unknown_effect_table_error_names_the_dotted_key(tmp_path):
    error = config_error(write(tmp_path, RIG_TOML + '\n[effects.friction_boost]\nenabled = true\n'))
    assert error.key == "effects.friction_boost"


def test_effect_with_bad_unit_is_rejected(tmp_path):
    text = RIG_TOML.replace('[effects.actuation_delay]\nenabled = false\ndelay = "20 ms"',
                            '[effects.actuation_delay]\nenabled = true\ndelay = "20 mm"')
    assert text != RIG_TOML
    path = write(tmp_path, text)
    error = config_error(path)
    assert error.source == str(path) and error.key == "effects.actuation_delay.delay"
    assert str(path) in str(error) and "effects.actuation_delay.delay" in str(error)


def test_effect_with_unknown_or_missing_key_is_rejected(tmp_path):
    typo = RIG_TOML.replace('[effects.backlash]\nenabled = false\nplay = "0.3 mm"',
                            '[effects.backlash]\nenabled = true\nplya = "0.3 mm"')
    assert typo != RIG_TOML
    assert config_error(write(tmp_path, typo)).key == "effects.backlash.plya"
    missing = RIG_TOML.replace('[effects.backlash]\nenabled = false\nplay = "0.3 mm"',
                               '[effects.backlash]\nenabled = true')
    assert config_error(write(tmp_path, missing, "missing.toml")).key == "effects.backlash.play"
    flag = RIG_TOML.replace('[effects.backlash]\nenabled = false',
                            '[effects.backlash]\nenabled = "yes"')
    assert config_error(write(tmp_path, flag, "flag.toml")).key == "effects.backlash.enabled"


@pytest.mark.parametrize("step", ['"2 ms"', '"1.5 ms"', "0.0011"])
def test_step_above_one_millisecond_is_rejected(tmp_path, step):
    path = write(tmp_path, RIG_TOML.replace('step = "1 ms"', f"step = {step}"))
    error = config_error(path)
    assert error.key == "plant.step" and str(path) in str(error)


@pytest.mark.parametrize("old, new", [('delay = "20 ms"', 'delay = "20 mm"'),
                                      ('play = "0.3 mm"', 'plya = "0.3 mm"')])
def test_disabled_effect_table_is_still_validated(tmp_path, old, new):
    assert RIG_TOML.count(old) == 1  # the bundled file has this disabled table
    path = write(tmp_path, RIG_TOML.replace(old, new))
    config_error(path)


@pytest.mark.parametrize("text", ['[plant]\nname = "x"\nstep = "1 ms"\n[effects]\nbacklash = 3\n',
                                  'effects = 3\n[plant]\nname = "x"\nstep = "1 ms"\n'])
def test_effect_that_is_not_a_table_is_a_config_error(tmp_path, text):
    error = config_error(write(tmp_path, text))
    assert "effects" in error.key


def test_a_load_switched_on_acts_from_the_next_step_like_one_there_from_the_start():
    """Simulator.set_load (the console's load switch): from the switch on, the plant is the one
    built with that load, and 0 kg takes it off again."""
    robot = load_robot("experiment")
    ideal = load_plant("ideal")
    hold = np.array([0.0, 2.0, 0.0, 0.0])
    switched = Simulator(robot, ideal)
    for _ in range(30):
        switched.step(hold)
    loaded = Simulator(robot, ideal.with_load(0.1, "constant", start=0.0))
    loaded.state[:] = switched.state  # the same state, with the load built in
    loaded.t = switched.t
    unloaded = Simulator(robot, ideal)
    unloaded.state[:], unloaded.t = switched.state, switched.t
    switched.set_load(0.1, "constant")
    for _ in range(30):
        a, b, c = switched.step(hold), loaded.step(hold), unloaded.step(hold)
    np.testing.assert_allclose(a.q, b.q, atol=1e-12)
    assert np.abs(a.q - c.q).max() > 1e-5  # (the load moves the arm: the test can fail)
    free = Simulator(robot, ideal)
    free.state[:] = switched.state
    free.t = switched.t
    switched.set_load(0.0)
    for _ in range(30):
        a, b = switched.step(hold), free.step(hold)
    np.testing.assert_allclose(a.q, b.q, atol=1e-12)
    with pytest.raises(ValueError, match="mode constant or pulley"):
        switched.set_load(0.05, "string")


@pytest.mark.parametrize("case", ["rig", "rig-1kHz", "effects-load", "slack-diverges"])
def test_the_compiled_step_gives_the_python_steps_frames(robot, rig, case):
    """``Simulator.step`` as one compiled call (``kernels.plant_cycle``) against the Python
    steps it replaces, on the same commands: the same frames, draws and state."""
    plant, rate, steps = rig, 60.0, 400
    if case == "rig-1kHz":  # the 5 ms velocity window spans five cycles
        rate, steps = 1000.0, 2000
    if case == "effects-load":
        plant = rig.with_effects(tendon_compliance=20e3, backlash=0.3e-3, backlash_pair=2,
                                 tip_payload=0.01).with_load(0.05, "pulley", start=1.003)
    sims = [Simulator(robot, plant, rate=rate) for _ in range(2)]
    assert all(sim._compiled_step for sim in sims)
    sims[0]._compiled_step = False  # the Python steps
    commands = np.random.default_rng(4).uniform(-0.5, 3.0, size=(steps, 4))
    if case == "slack-diverges":
        commands[150:] = [0.0, 0.0, 1e6, 0.0]
    frames = [[sim.reset(3)] for sim in sims]
    errors = [None, None]
    for command in commands:
        for i, sim in enumerate(sims):
            if errors[i] is None:
                try:
                    frames[i].append(sim.step(command))
                except PlantDivergedError as error:
                    errors[i] = str(error)
    assert errors[0] == errors[1]
    assert (errors[0] is None) == (case != "slack-diverges")
    assert len(frames[0]) == len(frames[1])
    for python, compiled in zip(*frames):
        assert compiled.t == python.t
        assert (compiled.tip is None) == (python.tip is None)
        for name in ("q", "dq", "tensions", "tip", "true_friction", "true_tip"):
            if getattr(python, name) is not None:
                np.testing.assert_allclose(getattr(compiled, name), getattr(python, name),
                                           rtol=0.0, atol=1e-12, err_msg=name)
    assert sims[1].slack_count == sims[0].slack_count > 0
    assert sims[1].rng.standard_normal() == sims[0].rng.standard_normal()
    np.testing.assert_array_equal(sims[1].state, sims[0].state)
    np.testing.assert_array_equal(sims[1].truth.tip, sims[0].truth.tip)
    assert sims[1].next_tracker_sample == sims[0].next_tracker_sample


def test_a_plant_the_compiled_step_does_not_model_steps_in_python(robot, rig):
    for effects in ({"actuation_delay": 0.01}, {"tracker_latency": 0.01},
                    {"encoder_play": 0.2e-3}):
        sim = Simulator(robot, rig.with_effects(**effects), rate=60.0)
        assert not sim._compiled_step and sim.compiled_step_refusal() is not None
