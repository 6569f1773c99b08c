"""The live model health (control_core/residuals/health.py) on simulated runs of the rig
plant, whose sensors' noise is the plant file's: the last 10 s of each run, seeds 0-2 (the first three)."""

import pytest

from control_core.residuals.health import SensorNoise, assess
from residual_runs import recorded_run

RIG_NOISE = SensorNoise(tracker=0.15e-3, tension=0.05)  # assets/plants/rig.toml
SEEDS = (0, 1, 2)


def last_seconds(run, seconds=10.0):
    rows = slice(len(run) - int(seconds * run.rate), len(run))
    return run.t[rows], run.q[rows], run.tensions[rows], run.tip[rows]


@pytest.mark.parametrize("seed", SEEDS)
def test_a_run_of_the_declared_model_is_called_consistent(tmp_path, seed):
    run = recorded_run(tmp_path, "clean", seed=seed)
    health = assess(run.robot, *last_seconds(run), RIG_NOISE)
    assert health.verdict == "model consistent: the residuals are within the sensors' noise"
    assert health.kinematic.band == pytest.approx(2 ** 0.5 * 0.15e-3)


@pytest.mark.parametrize("seed", SEEDS)
def test_a_tip_off_the_arc_is_a_steady_kinematic_residual_beyond_noise(tmp_path, seed):
    run = recorded_run(tmp_path, "offset", effects={"tip_offset_y": -2.9e-3}, seed=seed)
    health = assess(run.robot, *last_seconds(run), RIG_NOISE)
    assert health.kinematic.beyond and health.kinematic.steady
    assert health.kinematic.mean[1] == pytest.approx(-2.9e-3, rel=0.1)
    assert health.verdict == (f"kinematic residual {health.kinematic.rms * 1e3:.2f} mm, steady: "
                              "beyond noise (0.21 mm)")
    assert not health.force.beyond  # the dynamics are the declared ones


@pytest.mark.parametrize("seed", SEEDS)
def test_an_undeclared_payload_is_a_steady_force_residual_beyond_noise(tmp_path, seed):
    run = recorded_run(tmp_path, "payload", effects={"tip_payload": 0.05}, seed=seed)
    health = assess(run.robot, *last_seconds(run), RIG_NOISE)
    assert health.force.beyond and health.force.steady
    assert health.verdict.startswith("force residual ") and "kinematic" not in health.verdict


def test_without_a_stated_noise_no_verdict_is_given_and_short_windows_wait(tmp_path):
    run = recorded_run(tmp_path, "clean", seed=0)
    health = assess(run.robot, *last_seconds(run), None)
    assert health.kinematic.p_value is None and health.force.p_value is None
    assert health.verdict == ("no stated sensor noise: the kinematic and force residual not "
                              "judged")
    short = assess(run.robot, *last_seconds(run, seconds=0.2), RIG_NOISE)
    assert (short.kinematic, short.force, short.verdict) == (None, None, "not enough data yet")
