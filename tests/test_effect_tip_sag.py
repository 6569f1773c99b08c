"""``tip_sag`` (control_core/effects/tip_sag.py): the tip below the arc's end, along gravity, more
where the arm bends toward it. (In a simulated run: tests/test_simulator.py; what the residual
analysis leaves of it: tests/test_residual_remainder.py.)"""

from __future__ import annotations

import numpy as np
import pytest

from control_core import load_robot
from control_core.effects import EFFECTS
from drivers.simulator import load_plant

S0, S1 = 1.0e-3, 0.8e-3


def _sag(q, robot):
    effects = load_plant("ideal").with_effects(tip_sag=S0, tip_sag_bend=S1).effects
    return EFFECTS["tip_sag"].tip_shift(effects, np.asarray(q, dtype=float), robot)


def test_the_tip_sags_along_gravity_more_where_the_arm_bends_toward_it():
    robot = load_robot("experiment")  # gravity -y
    straight = _sag([0.0, 0.0], robot)
    assert straight == pytest.approx([0.0, -S0])
    toward = _sag([0.0, 3e-3], robot)  # q2 > 0: bent toward -y, along gravity
    away = _sag([0.0, -3e-3], robot)
    sideways = _sag([3e-3, 0.0], robot)
    tanh = np.tanh(3e-3 / robot.R / 0.05)
    assert toward == pytest.approx([0.0, -(S0 + S1 * tanh)])
    assert away == pytest.approx([0.0, -(S0 - S1 * tanh)])
    assert sideways == pytest.approx([0.0, -S0])


def test_without_gravity_nothing_sags_and_no_model_declares_it():
    robot = load_robot("experiment")
    assert np.all(_sag([1e-3, 2e-3], robot.replace(gravity=np.zeros(3))) == 0.0)
    effect = EFFECTS["tip_sag"]
    assert not effect.declared and not effect.plant_file and effect.fit is None
