"""AFSMC-RA's outer-loop integral (control_core/outer_integral.py): its margin, its bound, that it
removes a steady tip offset, and that turned off it is Eq. (10) as before, bit for bit."""

import math
from dataclasses import replace

import numpy as np
import pytest

from app.loop.headless import run_closed_loop
from control_core import load_controller, load_robot, load_trajectory, make_controller
from control_core.dynamics import mass_matrix
from control_core.outer_integral import (delay_margin, gain_limit, inner_loop_rate, integral_gain,
                                         loop_matrix, spectral_radius)
from control_core.rate_aware import heaviest_mass, switching_slope_bound
from control_core.reference import JointReference, OuterLoop, joint_reference
from control_core.trajectories import Reference
from drivers.simulator import Simulator, load_plant

REF = Reference(p=np.array([0.03, 0.02]), v=np.zeros(2), a=np.zeros(2))


@pytest.fixture(scope="module")
def robot():
    return load_robot("experiment")


@pytest.fixture(scope="module")
def params():
    return load_controller("experiment")


def with_integral(params, **values):
    return replace(params, outer_integral=replace(params.outer_integral, **values))


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_the_loop_matrix_is_the_model_s_recursion(delay):
    """x_k+1 = a x_k + (1 - a) r_k, r_k = -k_p p_seen + z_k, z_k+1 = z_k - k_i dt p_seen,
    p_seen = x_{k - delay}: iterated by hand against the matrix's powers."""
    kp, ki, gamma, dt = 0.5, 7.0, 20.0, 1 / 60
    a = math.exp(-gamma * dt)
    rng = np.random.default_rng(0)
    history = list(rng.normal(size=delay + 1))  # x_{k - delay} .. x_k
    z = float(rng.normal())
    state = np.array([history[-1], z, *reversed(history[:-1])])
    A = loop_matrix(kp, ki, gamma, dt, delay)
    for _ in range(50):
        seen = history[-1 - delay]
        x = a * history[-1] + (1 - a) * (-kp * seen + z)
        z = z - ki * dt * seen
        history.append(x)
        state = A @ state
        assert state[0] == pytest.approx(x, abs=1e-12) and state[1] == pytest.approx(z, abs=1e-12)


@pytest.mark.parametrize("kp", [0.0, 0.5, 0.9])
@pytest.mark.parametrize("gamma", [5.0, 20.0, 100.0])
@pytest.mark.parametrize("rate", [30.0, 60.0, 250.0])
def test_the_gain_limit_is_where_the_model_turns_unstable(kp, gamma, rate):
    dt = 1 / rate
    limit = gain_limit(kp, dt)
    assert spectral_radius(kp, 0.98 * limit, gamma, dt) < 1.0
    assert spectral_radius(kp, 1.02 * limit, gamma, dt) > 1.0


def test_the_bundled_gain_has_its_stated_margins_at_60_hz(robot, params):
    dt = 1 / params.rate
    ki = integral_gain(robot, params)
    assert ki == pytest.approx((1 + params.outer_kp) * 20.0 / 10.0)  # k_i = 3 1/s
    assert gain_limit(params.outer_kp, dt) / ki == pytest.approx(30.0)
    assert spectral_radius(params.outer_kp, ki, 20.0, dt) < 1.0
    margin = delay_margin(params.outer_kp, ki, 20.0, dt)
    assert spectral_radius(params.outer_kp, ki, 20.0, dt, margin) < 1.0
    assert spectral_radius(params.outer_kp, ki, 20.0, dt, margin + 1) >= 1.0
    assert margin >= 10  # 1/6 s of tracker latency and unmodelled inner-loop lag, at least


def test_m_max_is_the_heaviest_direction_over_the_stroke():
    """heaviest_mass is M(q)'s largest eigenvalue over the stroke box: a value M reaches (a
    finer grid through the same points reaches it) and one that a finer grid and random
    points exceed by no more than 0.1 %."""
    robot = load_robot("long-arm")
    m_max = heaviest_mass(robot)
    stroke = robot.limits.stroke
    rng = np.random.default_rng(22)
    axis = np.linspace(-stroke, stroke, 41)  # holds the 9-point grid's points
    points = [np.array([a, b]) for a in axis for b in axis]
    points += list(rng.uniform(-stroke, stroke, size=(200, 2)))
    seen = [float(np.linalg.eigvalsh(mass_matrix(robot, q)).max()) for q in points]
    assert m_max <= max(seen) <= m_max * (1 + 1e-3)


# every bundled set at the suite's and the design's rates (the experiment set at 30 Hz: refused)
SET_RATES = [(name, rate) for name in ("experiment", "simulation", "long-arm")
             for rate in (30.0, 60.0, 120.0, 250.0) if (name, rate) != ("experiment", 30.0)]


@pytest.mark.parametrize("name, rate", SET_RATES)
def test_the_gain_separates_from_the_slower_inner_pole(name, rate):
    """k_i = (1 + k_p) min(gamma, (K + S) / m_max) / separation, computed here from its parts;
    where gamma is the slower pole it is the rule on gamma alone to the last bit (those runs
    are the old runs), and the model's loop at the slower pole keeps a delay margin."""
    robot, params = load_robot(name), replace(load_controller(name), rate=rate)
    kp, gamma, sep = params.outer_kp, float(min(params.gamma)), params.outer_integral.separation
    reaching = (float(min(params.K)) + switching_slope_bound(robot, params)) / heaviest_mass(robot)
    ki = integral_gain(robot, params)
    on_gamma = (1.0 + kp) * gamma / sep
    if reaching >= gamma:
        assert ki == on_gamma  # bit for bit
    else:
        assert ki == pytest.approx((1.0 + kp) * reaching / sep, rel=1e-12)
        assert ki < on_gamma
    omega = inner_loop_rate(robot, params)
    assert omega == min(gamma, reaching)
    assert (1.0 + kp) / ki == pytest.approx(sep / omega)  # the time constant: sep / omega
    # a margin of 0.5 s or more: stable at every extra delay up to that many cycles (the
    # search stops there; past it, the long arm at 30 Hz would go on to 274 cycles)
    cycles = math.ceil(0.5 * rate)
    assert delay_margin(kp, ki, omega, 1.0 / rate, most=cycles) == cycles
    assert make_controller("AFSMC-RA", robot, params).outer_loop.ki == ki


def test_the_rule_lowers_the_gain_where_the_held_out_suite_found_the_loss():
    """Long-arm at 30 Hz (docs/held-out.md: the integral cost 3.2-3.8 mm there): the reaching
    pole is far below gamma, and the gain follows it."""
    robot, params = load_robot("long-arm"), replace(load_controller("long-arm"), rate=30.0)
    assert inner_loop_rate(robot, params) < 0.1 * float(min(params.gamma))
    assert integral_gain(robot, params) < 0.1 * (1.0 + params.outer_kp) * 20.0 / 10.0


def test_the_integral_is_bounded_frozen_without_a_sample_and_when_clamped(robot):
    bound = 2e-3
    loop = OuterLoop(robot, kp=0.5, ki=3.0, bound=bound)
    tip = REF.p + np.array([0.02, -0.01])  # far more error than the bound allows for
    norms = []
    for _ in range(400):
        loop(REF, tip, 1 / 60)
        norms.append(np.linalg.norm(loop.integral))
    assert max(norms) <= bound * (1 + 1e-12)
    assert norms[-1] == pytest.approx(bound)  # reached, not only bounded
    direction = loop.integral / np.linalg.norm(loop.integral)
    np.testing.assert_allclose(direction, -(tip - REF.p) / np.linalg.norm(tip - REF.p))
    held = loop.integral
    loop(REF, None, 1 / 60)
    loop(REF, np.array([np.nan, np.nan]), 1 / 60)
    np.testing.assert_array_equal(loop.integral, held)
    # a target beyond reach: the IK clamps p_r, the integral does not wind up
    fresh = OuterLoop(robot, kp=0.5, ki=3.0, bound=0.05)
    far = Reference(p=np.array([0.118, 0.0]), v=np.zeros(2), a=np.zeros(2))
    out = fresh(far, np.array([0.09, 0.0]), 1 / 60)
    assert out.clamped
    np.testing.assert_array_equal(fresh.integral, 0.0)
    # the integral enters p_r: p_r = p_d + k_p (p_d - p) + z
    loop.state[3:5] = (1e-3, -2e-3)
    out = loop(REF, tip, 1 / 60)
    np.testing.assert_allclose(out.p_r, REF.p + 0.5 * (REF.p - tip) + [1e-3, -2e-3],
                               atol=1e-15)


class RecordingOuterLoop(OuterLoop):
    """The outer loop as it is, with z recorded after every cycle (stepped by the objects'
    path: the compiled loop refuses a subclass)."""

    def __call__(self, reference, tip, dt=0.0) -> JointReference:
        out = super().__call__(reference, tip, dt)
        self.seen.append(self.integral)
        return out


def tip_offset_run(robot, params, offset, *, enabled, seed=3):
    """Two circles on the rig plant with the arm's tip ``offset`` off the CC arc: the mean
    error (true tip - reference) and the mean z over the second pass. Seeds: 3 here, 5 below,
    fixed; the tolerances are several times the spread seen over seeds 0-9."""
    controller = make_controller("AFSMC-RA", robot, with_integral(params, enabled=enabled))
    loop = controller.outer_loop
    controller.outer_loop = RecordingOuterLoop(robot, loop.kp, loop.ki, loop.bound)
    controller.outer_loop.seen = []
    plant = load_plant("rig").with_effects(tip_offset_x=offset[0], tip_offset_y=offset[1])
    trajectory = load_trajectory("circle", robot, cycles=2)
    log = run_closed_loop(robot, controller, trajectory, Simulator(robot, plant, rate=60.0),
                          seed=seed)
    second = log.t >= trajectory.duration - 20.0  # the second pass of the circle
    mean_error = np.mean(log.true_tip[second] - log.tip_desired[second], axis=0)
    z = np.array(controller.outer_loop.seen)
    return mean_error, np.mean(z[second], axis=0), np.linalg.norm(z, axis=1).max()


def test_a_steady_tip_offset_is_removed_online(robot, params):
    """The arm's tip 3 mm off the CC arc (the rig plant's tip_offset: the true tip and the
    tracker both show it): Eq. (10) alone leaves d / (1 + k_p) of it, the integral removes it
    and holds -d."""
    offset = np.array([0.8e-3, -3.0e-3])
    without, _, _ = tip_offset_run(robot, params, offset, enabled=False)
    with_it, z, _ = tip_offset_run(robot, params, offset, enabled=True)
    np.testing.assert_allclose(without, offset / (1 + params.outer_kp), atol=0.05e-3)
    assert np.linalg.norm(with_it) < 0.05 * np.linalg.norm(without)
    np.testing.assert_allclose(z, -offset, atol=0.1e-3)  # over seeds 0-9: within 0.025 mm


def test_a_bound_below_the_offset_holds_and_leaves_the_rest(robot, params):
    offset = np.array([0.0, -3.0e-3])
    mean_error, z, largest = tip_offset_run(robot, with_integral(params, bound=1e-3), offset,
                                            enabled=True)
    assert largest <= 1e-3 * (1 + 1e-12)  # every cycle
    assert np.linalg.norm(z) > 0.98e-3  # and at the bound along the second pass
    # the loop takes 1 mm of the 3; Eq. (10) leaves (3 - 1) / (1 + k_p) of the rest
    np.testing.assert_allclose(mean_error, (offset + [0.0, 1e-3]) / (1 + params.outer_kp),
                               atol=0.05e-3)


class PrintedOuterLoop(OuterLoop):
    """Eq. (10) as the proportional loop computed it before the integral existed (a copy of
    that ``__call__``), stepped by the objects' path (the compiled loop refuses a subclass)."""

    def __call__(self, reference, tip, dt=0.0) -> JointReference:
        px, py = reference.p.tolist()
        state = self.state
        if tip is not None:
            tx, ty = tip.tolist()
            if math.isfinite(tx) and math.isfinite(ty):
                state[0], state[1] = self.kp * (px - tx), self.kp * (py - ty)
        cx, cy = state[:2].tolist()
        ref = joint_reference(self.robot, (px + cx, py + cy), reference.v, reference.a,
                              theta_start=self._theta)
        q1, q2 = ref.q.tolist()
        state[2] = math.hypot(q1, q2) / self.robot.R
        return ref


@pytest.mark.parametrize("plant", ["rig", "ideal"])
def test_turned_off_afsmc_ra_is_the_proportional_loop_bit_for_bit(robot, params, plant):
    off = with_integral(params, enabled=False)
    trajectory = load_trajectory("compound", robot, cycles=1)
    logs = []
    for printed in (False, True):
        controller = make_controller("AFSMC-RA", robot, off)
        assert controller.outer_loop.ki == 0.0
        if printed:
            controller.outer_loop = PrintedOuterLoop(robot, off.outer_kp)
        driver = Simulator(robot, load_plant(plant), rate=60.0)
        logs.append(run_closed_loop(robot, controller, trajectory, driver, seed=5,
                                    compiled=False))
        np.testing.assert_array_equal(controller.outer_loop.integral, 0.0)
    for name in ("q", "tensions", "command", "true_tip", "f_hat", "switching", "force"):
        np.testing.assert_array_equal(getattr(logs[0], name), getattr(logs[1], name))


def test_only_afsmc_ra_has_the_integral(robot, params):
    assert make_controller("AFSMC-RA", robot, params).outer_loop.ki == integral_gain(robot,
                                                                                      params)
    for kind in ("SMC", "AFSMC", "SMC+Fuzzy_f", "SMC+Fuzzy_s"):
        assert make_controller(kind, robot, params).outer_loop.ki == 0.0


@pytest.mark.parametrize("controller", ["AFSMC-RA", "AFSMC"])
def test_the_live_core_publishes_the_integral(tmp_path, controller):
    """What the console's "Controller insides" plots: State.integral, the core's z each cycle."""
    import msgspec

    from app.wire.messages import Mode
    from test_core import START, Harness

    plant = load_plant("rig").with_effects(tip_offset_y=-3e-3)
    h = Harness(tmp_path, plant=plant).at(5, msgspec.structs.replace(START,
                                                                     controller=controller))
    h.run(700)
    running = np.array([s.integral for s in h.states if s.mode == Mode.RUNNING])
    assert len(running) > 500
    if controller == "AFSMC":
        np.testing.assert_array_equal(running, 0.0)
        return
    np.testing.assert_allclose(h.states[-1].integral, h.core.controller.outer_loop.integral)
    # along the offset z holds -d; across it, the 6 s circle's (73 mm/s) lag, which turns with
    # the path, is in it too
    assert running[-1][1] == pytest.approx(3e-3, abs=0.4e-3)
    assert np.all(np.linalg.norm(running, axis=1) <= load_controller(
        "experiment").outer_integral.bound + 1e-12)


@pytest.mark.parametrize("flag", [False, True])
def test_the_core_s_switch_turns_the_integral_off(tmp_path, flag):
    from app.cli import _make_core, build_parser

    arguments = ["core", "--plant", "ideal", "--record", str(tmp_path)]
    core, driver = _make_core(build_parser().parse_args(
        arguments + (["--no-outer-integral"] if flag else [])))
    try:
        assert core.controller.name == "AFSMC-RA"
        assert (core.controller.outer_loop.ki == 0.0) == flag
        assert ("integral off" in core.message) == flag
    finally:
        driver.close()


def test_the_gain_rule_re_evaluation_covers_every_condition_the_rule_changes(monkeypatch):
    """experiments/held_out_suite.py's gain-rule block runs exactly the suite's (robot, rate)
    pairs where the new rule's k_i differs from the rule on gamma alone (elsewhere the runs
    are the old ones), and its AFSMC-RA/gamma-rule column has the old k_i."""
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).parent.parent / "experiments" / "held_out_suite.py"
    spec = importlib.util.spec_from_file_location("held_out_suite", path)
    suite = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, suite)  # its dataclasses look themselves up
    spec.loader.exec_module(suite)
    assert suite.changed_conditions() == set(suite.GAIN_RULE_CONDITIONS)
    assert {(c.robot, c.rate) for c in suite.cases(("gain-rule",))} == set(
        suite.GAIN_RULE_CONDITIONS)
    assert not set(suite.FRESH_SEEDS) & set(suite.SEEDS)
    params = replace(load_controller("long-arm"), rate=30.0)
    assert suite.gamma_rule_gain(params) == (1.0 + params.outer_kp) * 20.0 / 10.0
