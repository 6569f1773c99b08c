"""``stiffness_anisotropy`` (control_core/effects/stiffness_anisotropy.py): the extra restoring
force on pair 2, and the arm it makes in a simulated world. (What the residual analysis leaves of
it: tests/test_residual_remainder.py.)"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from control_core import load_robot
from control_core.dynamics import model_terms
from control_core.effects import EFFECTS
from drivers.simulator import Simulator, load_plant

A = 0.3


def test_the_extra_force_is_pair_2_s_and_grows_with_its_bend():
    robot = load_robot("experiment")
    effects = load_plant("ideal").with_effects(stiffness_anisotropy=A).effects
    force = EFFECTS["stiffness_anisotropy"].arm_force(effects, np.array([2e-3, -1e-3]), robot)
    k = robot.E * robot.I / (robot.L * robot.R ** 2)
    assert force == pytest.approx([0.0, -A * k * 1e-3])


def test_the_arm_rests_where_the_stiffer_plane_balances_the_tendons_unseen_by_the_cells():
    robot = load_robot("experiment").replace(gravity=np.zeros(3))
    ideal = load_plant("ideal")
    spec = replace(ideal, friction=replace(ideal.friction, enabled=False)).with_effects(
        stiffness_anisotropy=A, backbone_damping=20.0)
    sim = Simulator(robot, spec, rate=60.0)
    command = np.array([1.0, 1.0, 0.0, 0.0])  # both pairs pulled by 1 N: Q = (-1, -1) N
    for _ in range(300):
        frame = sim.step(command)
    q = sim.truth.q
    assert np.abs(sim.truth.dq).max() < 1e-6  # at rest
    _, _, N = model_terms(robot, q, np.zeros(2))
    k = robot.E * robot.I / (robot.L * robot.R ** 2)
    # at rest N(q) + F = Q: pair 2 bends (1 + a) times less far against its stiffer plane
    assert N + np.array([0.0, A * k * q[1]]) == pytest.approx([-1.0, -1.0], rel=1e-4)
    assert abs(q[1]) < abs(q[0]) / (1 + A / 2)
    np.testing.assert_array_equal(frame.tensions, command)  # the cells read the tendons' only
