"""Parameter files: the bundled sets carry the paper's values; bad files fail naming file and key."""

import re

import numpy as np
import pytest

from control_core import ConfigError, load_controller, load_robot
from control_core.config import assets_dir
from control_core.units import UnitError, to_si


def test_experiment_robot_is_table_1():
    robot = load_robot("experiment")
    assert (robot.L, robot.H, robot.R, robot.m1, robot.m2) == (0.148, 0.044, 0.01, 0.019, 0.025)
    assert robot.E == pytest.approx(56.278e9) and robot.I == pytest.approx(5.153e-13)
    np.testing.assert_array_equal(robot.gravity, [0.0, -9.8, 0.0])
    assert robot.friction is not None and robot.friction.model == "dahl_capstan"


def test_simulation_robot_is_table_b1():
    robot = load_robot("simulation")
    assert (robot.L, robot.H, robot.R, robot.m1, robot.m2) == (0.2, 0.03, 0.01, 0.02, 0.03)
    assert robot.E == pytest.approx(60e9)


def test_controller_sets_are_table_1_and_b1():
    experiment = load_controller("experiment")
    np.testing.assert_array_equal(experiment.gamma, [20, 20])
    np.testing.assert_array_equal(experiment.K, [4, 4])
    np.testing.assert_array_equal(experiment.W, [1, 1])
    np.testing.assert_array_equal(experiment.Gamma, [5e-4, 5e-4])
    np.testing.assert_array_equal(experiment.phi, [2e-3, 2e-3])
    assert experiment.rate == 60.0
    assert experiment.fuzzy_f.length_range == (-6e-3, 6e-3)
    assert experiment.fuzzy_f.velocity_range == (-15e-3, 15e-3)
    assert experiment.fuzzy_s.surface_range == (-0.1, 0.1)
    simulation = load_controller("simulation")
    np.testing.assert_array_equal(simulation.gamma, [15, 15])
    np.testing.assert_array_equal(simulation.K, [1.2, 1.2])  # "diag(1.2, 1, 2)" read as a typo
    np.testing.assert_array_equal(simulation.W, [0.5, 0.5])
    np.testing.assert_array_equal(simulation.phi, [5e-3, 5e-3])


def test_units_convert_and_check_dimension():
    assert to_si("148 mm", "length") == pytest.approx(0.148)
    assert to_si("56.278 GPa", "pressure") == pytest.approx(56.278e9)
    assert to_si("90 deg", "angle") == pytest.approx(np.pi / 2)
    assert to_si(0.2, "length") == 0.2
    with pytest.raises(UnitError, match="not a length"):
        to_si("5 GPa", "length")
    with pytest.raises(UnitError, match="cannot read"):
        to_si("five mm", "length")
    with pytest.raises(UnitError, match="boolean"):
        to_si(True, "length")


def bundled(kind, name):
    return (assets_dir() / kind / f"{name}.toml").read_text()


def write_variant(tmp_path, kind, name, old, new):
    text = bundled(kind, name)
    assert re.search(old, text, flags=re.M), f"pattern {old!r} not in the bundled file"
    path = tmp_path / f"{name}-variant.toml"
    path.write_text(re.sub(old, new, text, count=1, flags=re.M))
    return path


ROBOT_CASES = [
    (r'^L = "0.148 m"', 'L = "0.148 GPa"', "robot.L", "not a length"),
    (r'^L = "0.148 m"', 'L = "-0.148 m"', "robot.L", "outside"),
    (r'^L = "0.148 m"\n', "", "robot.L", "missing required key"),
    (r'^H = "0.044 m"', 'H = "0.044 m"\nHeight = 1', "robot.Height", "unknown key"),
    (r'^mu = 0.1', 'mu = "lots"', "friction.mu", "cannot read"),
    (r'^model = "dahl_capstan"', 'model = "lugre"', "friction.model", "not one of"),
    (r'^gravity = .*', "gravity = [0.0, -9.8]", "robot.gravity", "expected 3 values"),
    (r'^pretension = "0 N"', 'pretension = "30 N"', "limits.pretension", "below"),
    (r'^\[limits\]', "[limit]", "limit", "unknown section"),
]
CONTROLLER_CASES = [
    (r'^gamma = \[20.0, 20.0\]', "gamma = [20.0, -1.0]", "controller.gamma", "outside"),
    (r'^rate = "60 Hz"', 'rate = "60 mm"', "controller.rate", "not a frequency"),
    (r'^length_sets = 5', "length_sets = 2.5", "fuzzy_f.length_sets", "integer"),
    (r'^length_range = .*', 'length_range = ["6 mm", "-6 mm"]', "fuzzy_f.length_range", "hi > lo"),
    (r'^outer_kp = 0.5', "outer_kp = 1.5", "controller.outer_kp", "outside"),
    (r'^sets = 21 .*', "", "fuzzy_s.sets", "missing required key"),
    (r'^leakage = .*', 'leakage = "-0.1 1/s"', "fuzzy_s.leakage", "outside"),
    (r'^initial_shape = .*', 'initial_shape = "ramp"', "fuzzy_s.initial_shape", "not one of"),
]


@pytest.mark.parametrize("kind, loader, old, new, key, reason",
                         [("robots", load_robot, *case) for case in ROBOT_CASES]
                         + [("controllers", load_controller, *case) for case in CONTROLLER_CASES])
def test_bad_file_names_file_and_key(tmp_path, kind, loader, old, new, key, reason):
    path = write_variant(tmp_path, kind, "experiment", old, new)
    with pytest.raises(ConfigError) as info:
        loader(path)
    message = str(info.value)
    assert str(path) in message and key in message and reason in message, message


def test_syntax_error_and_unknown_set(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[robot\nL = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_robot(path)
    with pytest.raises(FileNotFoundError, match="bundled: experiment, long-arm, simulation"):
        load_robot("no-such-robot")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_robot(tmp_path / "missing.toml")
