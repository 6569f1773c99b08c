"""The compiled closed loop (app.loop.compiled_loop) against the step-by-step loop it replaces.

The two run the same compiled arithmetic in the same order and draw the same noise, but the
compiler may round one operation differently inside the larger function (the IK's Newton
iteration stops within 1e-13 of its target from a start that can differ in the last bit). So
on a plant without quantisation the logs agree to rounding; on the quantised rig, where one
flipped encoder count is a 0.5 um step, they agree statistically.
"""

from dataclasses import replace

import numpy as np
import pytest

from app.loop.allocators import Antagonistic, single_tendon
from app.loop.headless import RunLog, run_closed_loop
from control_core import load_controller, load_robot, load_trajectory, make_controller
from control_core.metrics import rmse
from drivers.simulator import PlantDivergedError, Simulator, load_plant

FIELDS = list(RunLog.__dataclass_fields__)
# agreement to rounding, per field: m, m/s, N, m/s for s
TOLERANCE = {"q": 1e-12, "dq": 1e-10, "tip": 1e-12, "true_tip": 1e-12, "tip_desired": 0.0,
             "t": 0.0, "tensions": 1e-8, "command": 1e-8, "f_hat": 1e-8, "switching": 1e-8,
             "s": 1e-10, "dynamic": 1e-8, "force": 1e-8, "true_friction": 1e-8}


@pytest.fixture(scope="module")
def robot():
    return load_robot("experiment")


@pytest.fixture(scope="module")
def params():
    return load_controller("experiment")


def both_loops(robot, params, kind, plant, *, trajectory="circle", duration=4.0, seed=2,
               allocator=None):
    """The log, controller and driver of each loop, from the same start."""
    results = {}
    for compiled in (False, True):
        controller = make_controller(kind, robot, params)
        driver = Simulator(robot, plant, rate=params.rate)
        log = run_closed_loop(robot, controller, load_trajectory(trajectory, robot), driver,
                              duration=duration, seed=seed, allocator=allocator,
                              compiled=compiled)
        results[compiled] = (log, controller, driver)
    return results


def assert_logs_agree(step_log, compiled_log):
    for name in FIELDS:
        expected, actual = getattr(step_log, name), getattr(compiled_log, name)
        assert expected.shape == actual.shape, name
        np.testing.assert_array_equal(np.isnan(expected), np.isnan(actual), err_msg=name)
        np.testing.assert_allclose(actual, expected, rtol=0.0, atol=TOLERANCE[name],
                                   err_msg=name, equal_nan=True)


def unquantised_rig():
    """The rig's noise, tracker rate and velocity window, without the encoder quantisation."""
    rig = load_plant("rig")
    return replace(rig, sensors=replace(rig.sensors, encoder_resolution=0.0,
                                        tracker_rate=20.0))


@pytest.mark.parametrize("kind", ["AFSMC", "SMC", "SMC+Fuzzy_f", "SMC+Fuzzy_s", "RMRC"])
def test_noise_free_plant_logs_agree(robot, params, kind):
    runs = both_loops(robot, params, kind, load_plant("ideal"))
    assert_logs_agree(runs[False][0], runs[True][0])


@pytest.mark.parametrize("case", ["noise", "pulley-load", "drive-effects", "single-tendon"])
def test_sensor_noise_loads_and_effects_agree(robot, params, case):
    plant, allocator = unquantised_rig(), None
    if case == "pulley-load":  # switched on inside a cycle
        plant = plant.with_load(0.05, "pulley", start=1.003)
    if case == "drive-effects":
        plant = plant.with_effects(tendon_compliance=20e3, backlash=0.3e-3, backlash_pair=2,
                                   tip_payload=0.01, backbone_damping=5.0)
    if case == "single-tendon":
        allocator = single_tendon
    # the single tendon is first asked to push after about 7 s of the circle
    duration = 10.0 if case == "single-tendon" else 3.0
    runs = both_loops(robot, params, "AFSMC", plant, allocator=allocator, duration=duration)
    (step_log, _, step_driver), (compiled_log, _, compiled_driver) = runs[False], runs[True]
    assert_logs_agree(step_log, compiled_log)
    # a tracker at 20 Hz: two of three frames have no tip, in the same cycles
    assert 0.6 < np.mean(np.isnan(compiled_log.tip[:, 0])) < 0.7
    assert compiled_driver.slack_count == step_driver.slack_count
    if case == "single-tendon":
        assert compiled_driver.slack_count > 0


@pytest.mark.parametrize("case", ["noise", "pulley-load", "single-tendon", "1kHz"])
def test_rmrc_agrees_with_noise_a_tracker_gap_and_loads(robot, params, case):
    """RMRC between tracker samples uses the encoders' kinematics: both loops switch alike."""
    plant, allocator, duration = unquantised_rig(), None, 3.0
    if case == "pulley-load":
        plant = plant.with_load(0.05, "pulley", start=1.003)
    if case == "single-tendon":
        allocator = single_tendon
    if case == "1kHz":
        params, duration = replace(params, rate=1000.0), 1.0
    runs = both_loops(robot, params, "RMRC", plant, allocator=allocator, duration=duration)
    (step_log, step_ctrl, step_sim), (compiled_log, compiled_ctrl, compiled_sim) = (
        runs[False], runs[True])
    assert_logs_agree(step_log, compiled_log)
    assert np.isnan(compiled_log.tip[:, 0]).any() and not np.isnan(compiled_log.tip[:, 0]).all()
    assert np.abs(compiled_log.force).max() > 0.1  # it does drive the arm
    # the commanded length it integrates is left as the object's
    np.testing.assert_allclose(compiled_ctrl.q_command, step_ctrl.q_command, atol=1e-12)
    assert compiled_sim.slack_count == step_sim.slack_count
    assert compiled_sim.rng.standard_normal() == step_sim.rng.standard_normal()


def test_objects_are_left_as_the_step_by_step_loop_leaves_them(robot, params):
    runs = both_loops(robot, params, "AFSMC", unquantised_rig(), duration=2.0)
    (_, step_ctrl, step_sim), (_, compiled_ctrl, compiled_sim) = runs[False], runs[True]
    assert compiled_sim.t == step_sim.t
    np.testing.assert_allclose(compiled_sim.state, step_sim.state, atol=1e-9)
    np.testing.assert_allclose(compiled_sim.q_history, step_sim.q_history, atol=1e-12)
    assert compiled_sim.next_tracker_sample == step_sim.next_tracker_sample
    # the generator has given exactly the draws the step-by-step loop took
    assert compiled_sim.rng.standard_normal() == step_sim.rng.standard_normal()
    np.testing.assert_allclose(compiled_ctrl.friction.theta, step_ctrl.friction.theta,
                               atol=1e-9)
    np.testing.assert_allclose(compiled_ctrl.switching_fuzzy.theta,
                               step_ctrl.switching_fuzzy.theta, atol=1e-9)
    np.testing.assert_allclose(compiled_ctrl.outer_loop.correction,
                               step_ctrl.outer_loop.correction, atol=1e-12)
    assert compiled_ctrl.outer_loop._theta == pytest.approx(step_ctrl.outer_loop._theta,
                                                            abs=1e-12)
    np.testing.assert_allclose(compiled_sim.applied, step_sim.applied, atol=1e-8)
    np.testing.assert_array_equal(compiled_sim.backlash_sign, step_sim.backlash_sign)
    assert compiled_sim.slack_count == step_sim.slack_count
    assert compiled_sim.tip_history[-1][0] == step_sim.tip_history[-1][0]
    np.testing.assert_allclose(compiled_sim.truth.tip, step_sim.truth.tip, atol=1e-12)
    # and both go on from there alike
    frames = [sim.step(np.array([1.0, 2.0, 1.5, 0.5])) for sim in (step_sim, compiled_sim)]
    np.testing.assert_allclose(frames[0].tensions, frames[1].tensions, atol=1e-8)


@pytest.mark.parametrize("kind", ["AFSMC", "SMC"])
def test_quantised_rig_agrees_statistically(robot, params, kind):
    runs = both_loops(robot, params, kind, load_plant("rig"), duration=20.0)
    errors = [rmse(log.true_tip, log.tip_desired) for log, _, _ in runs.values()]
    assert errors[1] == pytest.approx(errors[0], rel=0.05)
    # identical until the first flipped count, so the opening cycles are the same
    np.testing.assert_allclose(runs[True][0].q[:60], runs[False][0].q[:60], atol=1e-12)


def test_divergence_raises_the_same_error(robot, params):
    wild = replace(params, K=(1e5, 1e5))  # far beyond what 60 Hz sampling can hold
    messages = []
    for compiled in (False, True):
        driver = Simulator(robot, load_plant("ideal"), rate=params.rate)
        with pytest.raises(PlantDivergedError, match=r"at t = \d+\.\d{4} s") as error:
            run_closed_loop(robot, make_controller("SMC", robot, wild), load_trajectory(
                "circle", robot), driver, duration=5.0, compiled=compiled,
                allocator=Antagonistic(0.0, 1e9))
        messages.append(str(error.value))
        with pytest.raises(PlantDivergedError, match="reset"):  # and it stays diverged
            driver.step(np.zeros(4))
    assert messages[0].split(":")[0] == messages[1].split(":")[0]  # the same time


def test_non_finite_force_is_refused_by_both(robot, params):
    next_draws = []
    for compiled in (False, True):
        controller = make_controller("SMC", robot, params)
        gains, *rest = controller.law_arguments
        controller.reset = lambda seed=None: None  # keep the poisoned gains
        controller.law_arguments = ((gains[0], np.array([np.nan, 1.0]), gains[2]), *rest)
        driver = Simulator(robot, load_plant("rig"), rate=params.rate)
        with pytest.raises(ValueError, match="generalized force is not finite"):
            run_closed_loop(robot, controller, load_trajectory("circle", robot), driver,
                            duration=1.0, compiled=compiled)
        next_draws.append(driver.rng.standard_normal())  # the generator is left alike
    assert next_draws[0] == next_draws[1]


@pytest.mark.parametrize("case", ["compound-100Hz", "sign-start-leakage"])
def test_other_paths_rates_and_fuzzy_options_agree(robot, params, case):
    kind = "AFSMC"
    if case == "compound-100Hz":
        params = replace(params, rate=100.0)
    if case == "sign-start-leakage":
        params = replace(params, fuzzy_s=replace(params.fuzzy_s, initial_shape="sign",
                                                 leakage=0.3))
    runs = both_loops(robot, params, kind, unquantised_rig(), duration=3.0,
                      trajectory="compound" if case.startswith("compound") else "circle")
    assert_logs_agree(runs[False][0], runs[True][0])
    assert len(runs[True][0].t) == round(3.0 * params.rate)


class Halved(Antagonistic):
    def __call__(self, force):
        return 0.5 * super().__call__(force)


@pytest.mark.parametrize("case, reason", [
    ("patched-rmrc", "the controller's step is replaced"),
    ("delay", "the plant has an actuation delay"),
    ("latency", "the plant has a tracker latency"),
    ("allocator", "neither Antagonistic nor single_tendon"),
    ("subclassed-allocator", "neither Antagonistic nor single_tendon"),
    ("patched-driver", "the driver's step is replaced"),
])
def test_what_it_cannot_run_is_refused_when_required_and_stepped_otherwise(robot, params, case,
                                                                            reason):
    kind, plant, allocator = "AFSMC", load_plant("ideal"), None
    if case == "delay":
        plant = plant.with_effects(actuation_delay=0.02)
    if case == "latency":
        plant = plant.with_effects(tracker_latency=0.02)
    if case == "allocator":
        allocator = lambda force: np.array([0.0, 0.0, *np.maximum(force, 0.0)])  # noqa: E731
    if case == "subclassed-allocator":
        allocator = Halved(robot.limits.pretension, robot.limits.tension_max)
    trajectory = load_trajectory("circle", robot)

    def run(compiled):
        controller = make_controller("RMRC" if case == "patched-rmrc" else kind, robot, params)
        if case == "patched-rmrc":
            plain_step = controller.step
            controller.step = lambda *args: plain_step(*args)
        driver = Simulator(robot, plant, rate=params.rate)
        if case == "patched-driver":
            plain = driver.step
            driver.step = lambda tensions: plain(0.9 * np.asarray(tensions))
        return run_closed_loop(robot, controller, trajectory, driver, duration=0.5,
                               allocator=allocator, compiled=compiled)

    with pytest.raises(ValueError, match=reason):
        run(True)
    assert_logs_agree(run(False), run(None))  # the default steps it


def test_a_velocity_window_longer_than_the_cycle_agrees_at_1_khz(robot, params):
    """The rig's 5 ms differentiator at 1 kHz spans five cycles: both loops keep the steps."""
    fast = replace(params, rate=1000.0)
    runs = both_loops(robot, fast, "AFSMC", unquantised_rig(), duration=1.0)
    assert runs[False][2].window_steps > runs[False][2].substeps
    assert_logs_agree(runs[False][0], runs[True][0])
