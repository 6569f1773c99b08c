"""``tracker_latency`` (control_core/effects/tracker_latency.py): its delay as the registry gives it
to the simulated tracker, the declared model and the correction layer; the regressor. (In a
simulated run: tests/test_simulator.py; the correction's shift: tests/test_residual_corrections.py;
its attribution: tests/test_residual.py.)"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from control_core import load_robot, tip_position
from control_core.corrections import needs_correction_layer
from control_core.effects import EFFECTS, tracker_delay
from control_core.residuals.model_residuals import kinematic_residual
from control_core.robot import ModelEffects
from drivers.simulator import Simulator, load_plant

L = 0.03


def test_the_registry_gives_its_delay_to_the_world_the_model_and_the_layer():
    assert tracker_delay(ModelEffects()) == 0.0 and not needs_correction_layer(ModelEffects())
    declared = ModelEffects(tracker_latency=L)
    assert tracker_delay(declared) == L and needs_correction_layer(declared)
    robot = load_robot("experiment").replace(effects=declared)
    world = Simulator(robot, load_plant("ideal").with_effects(tracker_latency=0.01))
    assert world.latency == L + 0.01  # a world's and a model's latencies add


def test_a_model_declaring_it_predicts_the_tip_of_l_earlier():
    robot = load_robot("experiment")
    t = np.arange(0.0, 1.0, 1 / 60)
    q = 2e-3 * np.column_stack([np.cos(2 * np.pi * t), np.sin(2 * np.pi * t)])
    seen = np.array([tip_position(robot, 2e-3 * np.array([np.cos(2 * np.pi * s),
                                                          np.sin(2 * np.pi * s)]))
                     for s in t - L])
    model = robot.replace(effects=replace(robot.effects, tracker_latency=L))
    late = kinematic_residual(model, q, seen, t=t)[5:]  # (before t = l: the first row's tip)
    plain = kinematic_residual(robot, q, seen)[5:]
    assert np.abs(late).max() < 0.05 * np.abs(plain).max()  # linear between rows: ~v dt^2


def test_its_regressor_is_the_tip_velocity():
    @dataclass
    class Run:
        t: np.ndarray
        tip: np.ndarray

    t = np.linspace(0.0, 1.0, 61)
    tip = np.column_stack([np.sin(t), t ** 2])
    x, label = EFFECTS["tracker_latency"].regressor(Run(t, tip), None)
    np.testing.assert_allclose(x, np.gradient(tip, t, axis=0))
    assert label == "tip velocity (m/s)"
