"""Effects a model declares (robot file [model_effects]): model terms, controller, simulator,
run-log sidecar."""

import numpy as np
import pytest

from app.records.runlog import read_run, write_run
from control_core import load_robot, model_terms, tip_position
from control_core.config import assets_dir
from control_core.kinematics import point_jacobian, tip_point
from control_core.robot import ModelEffects
from drivers.simulator import Simulator, load_plant


@pytest.fixture(scope="module")
def robot():
    return load_robot("experiment")


def test_robot_file_declares_effects(tmp_path):
    text = (assets_dir() / "robots" / "experiment.toml").read_text()
    path = tmp_path / "corrected.toml"
    path.write_text(text + '\n[model_effects]\ntip_payload = "20 g"\nbackbone_damping = 5.0\n')
    corrected = load_robot(path)
    assert corrected.effects.tip_payload == pytest.approx(0.02)
    assert corrected.effects.backbone_damping == 5.0
    assert corrected.sidecar()["model_effects"] == {"tip_payload": pytest.approx(0.02),
                                                    "backbone_damping": 5.0}
    assert "model_effects" not in load_robot("experiment").sidecar()


def test_tip_payload_enters_m_and_n(robot):
    payload = 0.02
    heavy = robot.replace(effects=ModelEffects(tip_payload=payload))
    q, dq = np.array([-3e-3, 2e-3]), np.zeros(2)
    M0, _, N0 = model_terms(robot, q, dq)
    M1, _, N1 = model_terms(heavy, q, dq)
    jac = point_jacobian(robot, tip_point(robot), q)
    np.testing.assert_allclose(M1 - M0, payload * jac.T @ jac, rtol=1e-12)
    np.testing.assert_allclose(N1 - N0, -payload * jac.T @ robot.gravity, rtol=1e-12)


def test_simulator_applies_declared_effects_like_plant_effects(robot):
    declared = robot.replace(effects=ModelEffects(tip_payload=0.02, backbone_damping=3.0))
    plant = load_plant("ideal")
    command = np.array([4.0, 1.0, 0.0, 0.5])
    a = Simulator(declared, plant)
    b = Simulator(robot, plant.with_effects(tip_payload=0.02, backbone_damping=3.0))
    for _ in range(30):
        fa, fb = a.step(command), b.step(command)
    np.testing.assert_array_equal(fa.q, fb.q)
    assert not np.allclose(fa.q, Simulator(robot, plant).step(command).q)


def test_sidecar_round_trip_keeps_the_declared_effects(robot, tmp_path):
    declared = robot.replace(effects=ModelEffects(tendon_compliance=2e4))
    n = 20
    t = np.arange(n) / 60.0
    columns = {"t": t, "q1": np.zeros(n), "q2": np.zeros(n), "dq1": np.zeros(n),
               "dq2": np.zeros(n), "f1": np.ones(n), "f2": np.zeros(n), "f3": np.zeros(n),
               "f4": np.zeros(n), "x": np.zeros(n), "y": np.zeros(n), "xd": np.zeros(n),
               "yd": np.zeros(n)}
    write_run(tmp_path / "run", {**declared.sidecar(), "name": "experiment"}, columns)
    run = read_run(tmp_path / "run.csv")
    assert run.robot.effects.tendon_compliance == 2e4
    np.testing.assert_allclose(tip_position(run.robot, np.array([-1e-3, 0.0])),
                               tip_position(robot, np.array([-1e-3, 0.0])))
