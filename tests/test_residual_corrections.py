"""The correction layer (control_core/corrections.py): a controller given the drive and sensor
effects of a model sees the encoders and tracker as the arm is, and acts ahead of a delay;
and `tdcr residual --retrack` closes the loop on a loaded run's tracking."""

import json
from dataclasses import replace

import numpy as np
import pytest

from app.cli import main
from app.loop.headless import run_closed_loop
from control_core import load_controller, load_robot, load_trajectory, make_controller
from control_core.controllers import ControlOutput, Controller, Observation
from control_core.corrections import CorrectedController, corrected_controller
from control_core.kinematics import tip_position
from control_core.metrics import rmse
from control_core.reference import JointReference
from drivers.simulator import Simulator, load_plant
from residual_runs import recorded_run

FORCE = np.array([1.5, -0.8])


class Recorder(Controller):
    """Returns a constant force and keeps what it was shown."""

    name = "recorder"

    def __init__(self) -> None:
        self.seen: list[Observation] = []

    def reset(self, seed=None) -> None:
        self.seen = []

    def step(self, observation, reference, dt) -> ControlOutput:
        self.seen.append(observation)
        z = np.zeros(2)
        return ControlOutput(force=FORCE.copy(), reference=JointReference(z, z, z, z),
                             error=z, s=z)


class _Ref:
    p = v = a = np.zeros(2)


def _with(robot, **effects):
    return robot.replace(effects=replace(robot.effects, **effects))


def test_compliance_and_backlash_readings_are_undone():
    robot = load_robot("experiment")
    k, b = 2e4, 3e-4
    model = _with(robot, tendon_compliance=k, backlash=b, backlash_pair=2)
    inner = Recorder()
    wrapped = CorrectedController(inner, model)
    q = np.array([1e-3, -2e-3])
    # before any command nothing acts (Q = 0; the backlash's side +1); then FORCE acts
    for acting in (np.zeros(2), FORCE):
        reading = q + acting / (2 * k)
        reading[1] += 0.5 * b * (np.sign(acting[1]) if acting[1] else 1.0)
        wrapped.step(Observation(q=reading, dq=np.zeros(2)), _Ref(), 1 / 60)
        np.testing.assert_allclose(inner.seen[-1].q, q, atol=1e-12)


def test_a_late_tracker_sample_is_shifted_by_the_encoders_motion():
    robot = load_robot("experiment")
    latency, dt = 0.03, 1 / 60
    inner = Recorder()
    wrapped = CorrectedController(inner, _with(robot, tracker_latency=latency))
    velocity = np.array([4e-3, -3e-3])  # m/s, the tendons' motion
    for k in range(10):
        t = k * dt
        tip = tip_position(robot, velocity * max(t - latency, 0.0))  # what the tracker saw
        wrapped.step(Observation(q=velocity * t, dq=velocity, tip=tip), _Ref(), dt)
    np.testing.assert_allclose(inner.seen[-1].tip, tip_position(robot, velocity * 9 * dt),
                               atol=1e-9)


def test_a_tip_offset_moves_the_tracker_sample_and_the_reference_into_the_arc_s_frame():
    robot = load_robot("experiment")
    offset = np.array([1e-3, -2e-3])
    seen = []

    class Shown(Recorder):
        def step(self, observation, reference, dt):
            seen.append(np.asarray(reference.p, dtype=float))
            return super().step(observation, reference, dt)

    inner = Shown()
    wrapped = CorrectedController(inner, _with(robot, tip_offset_x=offset[0],
                                               tip_offset_y=offset[1]))
    tip, target = np.array([0.01, -0.02]), _Ref()
    target.p = np.array([0.012, -0.018])
    wrapped.step(Observation(q=np.zeros(2), dq=np.zeros(2), tip=tip), target, 1 / 60)
    np.testing.assert_allclose(inner.seen[-1].tip, tip - offset, atol=1e-15)
    np.testing.assert_allclose(seen[-1], target.p - offset, atol=1e-15)
    wrapped.step(Observation(q=np.zeros(2), dq=np.zeros(2), tip=None), target, 1 / 60)
    assert inner.seen[-1].tip is None  # no sample stays no sample


def test_a_model_s_drive_and_shape_effects_are_used_wherever_a_robot_file_is():
    """``make_controller`` (what tdcr track, core and experiment call) puts a model.toml's
    drive, sensor and shape effects into the controller through the correction layer; a
    controller is wrapped once."""
    from control_core.controllers import SlidingModeController

    robot, params = load_robot("experiment"), load_controller("experiment")
    model = _with(robot, tip_offset_y=-2e-3, tendon_compliance=2e4)
    controller = make_controller("AFSMC", model, params)
    assert isinstance(controller, CorrectedController)
    assert type(controller.inner) is SlidingModeController
    assert corrected_controller(controller, model) is controller
    assert type(make_controller("AFSMC", robot, params)) is SlidingModeController


def test_no_drive_effect_leaves_the_controller_as_it_is():
    robot = load_robot("experiment")
    inner = Recorder()
    assert corrected_controller(inner, _with(robot, tip_payload=0.05)) is inner


@pytest.mark.parametrize("effects", [{"actuation_delay": 0.02}, {"tendon_compliance": 2e4},
                                     {"tip_offset_x": 1e-3, "tip_offset_y": -2.5e-3}],
                         ids=["delay-20ms", "compliance-20N/mm", "tip-offset"])
def test_the_controller_that_uses_a_drive_effect_tracks_better(effects):
    """On the arm with the effect, the controller wrapped with it removes most of the tracking
    error the effect adds: at least 70 % of the excess over the arm without the effect (the
    same seed for all three runs)."""
    declared = load_robot("experiment")
    arm = _with(declared, **effects)
    params = load_controller("experiment")
    trajectory = load_trajectory("circle", declared, period=4.0, cycles=1)
    errors = []
    for controller, world in ((make_controller("AFSMC", declared, params), arm),
                              (corrected_controller(make_controller("AFSMC", arm, params), arm),
                               arm),
                              (make_controller("AFSMC", declared, params), declared)):
        log = run_closed_loop(declared, controller, trajectory,
                              Simulator(world, load_plant("rig"), rate=params.rate), seed=2)
        errors.append(rmse(log.true_tip, log.tip_desired))
    before, after, clean = errors
    assert before > 1.2 * clean  # the effect matters on this path
    assert after - clean <= 0.3 * (before - clean), errors


def test_retrack_of_a_loaded_run_cuts_the_tracking_error(tmp_path):
    """The issue's loop: a 50 g tip payload the controller is not told of; `tdcr residual
    --retrack` finds it, writes model.toml and reruns the trajectory with it in the controller:
    the tracking RMSE at least 30 % lower (measured over 10 seeds in
    experiments/residual_retrack.py)."""
    run = recorded_run(tmp_path, "loaded", effects={"tip_payload": 0.05}, seed=4, period=4.0)
    out = tmp_path / "analysis"
    assert main(["residual", str(run.path), "--out", str(out), "--retrack"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["effect"] == "tip_payload"
    assert report["parameters"]["mass_kg"] == pytest.approx(0.05, rel=0.05)
    r = report["retrack"]
    assert r["corrected_rmse_mm"] <= 0.7 * r["declared_rmse_mm"], r
    assert r["cut"] == pytest.approx(1 - r["corrected_rmse_mm"] / r["declared_rmse_mm"])
    assert load_robot(out / "model.toml").effects.tip_payload == report["parameters"]["mass_kg"]
    text = (out / "report.md").read_text()
    assert f"{r['declared_rmse_mm']:.3f} mm" in text and f"{r['corrected_rmse_mm']:.3f} mm" in text


def test_a_play_set_by_the_direction_of_motion_is_undone_while_the_reading_moves():
    """The encoder follows q through a play operator of width b; the corrected reading is q
    wherever the reading moves (it stands still for a travel b after each reversal, where the
    causal correction keeps the old side)."""
    robot = load_robot("experiment")
    b, dt = 3e-4, 1 / 60
    inner = Recorder()
    wrapped = CorrectedController(inner, _with(robot, encoder_play=b, encoder_play_pair=1))
    e, moving, errors = 0.0, [], []
    for k in range(240):
        q = 2e-3 * np.sin(2 * np.pi * k * dt / 2.0)
        previous, e = e, min(max(e, q - b / 2), q + b / 2)
        wrapped.step(Observation(q=np.array([e, 0.0]), dq=np.zeros(2)), _Ref(), dt)
        if k > 0 and e != previous:
            moving.append(abs(inner.seen[-1].q[0] - q))
        errors.append(abs(inner.seen[-1].q[0] - q))
    assert len(moving) > 150 and max(moving) < 1e-12
    assert max(errors) <= b + 1e-12  # never more than the play, even while crossing it
