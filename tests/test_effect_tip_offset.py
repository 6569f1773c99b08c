"""``tip_offset`` (control_core/effects/tip_offset.py), piece by piece: the declared model's tip,
the closed-form fit, the check of its defining property, the correction term and the regressor.
(Its simulated world: tests/test_simulator.py; its correction in closed loop:
tests/test_residual_corrections.py; its attribution: tests/test_residual.py.)"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest

from control_core import load_robot, tip_position
from control_core.effects import EFFECTS, Evidence
from control_core.effects import tip_offset
from control_core.residuals.model_residuals import kinematic_residual

D = np.array([1.2e-3, -0.7e-3])


@dataclass
class _Run:
    q: np.ndarray


def _circle(n: int = 600, turns: float = 2.0) -> np.ndarray:
    angle = np.linspace(0.0, 2 * np.pi * turns, n)
    return 2e-3 * np.column_stack([np.cos(angle), np.sin(angle)])


def test_a_model_declaring_it_predicts_the_tip_d_off_the_arc():
    robot = load_robot("experiment")
    q = _circle(50)
    tips = np.array([tip_position(robot, qk) for qk in q]) + D
    model = robot.replace(effects=replace(robot.effects, tip_offset_x=D[0], tip_offset_y=D[1]))
    assert np.abs(kinematic_residual(model, q, tips)).max() < 1e-12
    np.testing.assert_allclose(kinematic_residual(robot, q, tips), np.tile(D, (50, 1)),
                               atol=1e-12)


def test_its_fit_is_the_mean_residual_over_the_rows_with_a_sample_within_its_bounds():
    rng = np.random.default_rng(4)
    runs = [D + 1e-4 * rng.standard_normal((300, 2)) for _ in range(2)]
    runs[0][::7] = np.nan  # rows without a tracker sample
    every = np.vstack(runs)
    expected = every[np.isfinite(every).all(axis=1)].mean(axis=0)
    np.testing.assert_allclose(tip_offset.solve(runs), expected, rtol=1e-12)
    assert tuple(tip_offset.solve([np.full((10, 2), 0.5)])) == (0.02, 0.02)  # pinned


def _evidence(e: np.ndarray, q: np.ndarray) -> Evidence:
    n = len(q)
    blocks = [[(np.arange(n) >= k * n // 5) & (np.arange(n) < (k + 1) * n // 5)]
              for k in range(5)]
    return Evidence(runs=[_Run(q)], residual=lambda channel: [e], fit=None, blocks=blocks,
                    alpha=0.05)


def test_its_check_holds_for_one_vector_and_fails_where_one_bend_direction_differs():
    rng = np.random.default_rng(9)
    q = _circle()
    e = D + 0.1e-3 * rng.standard_normal(q.shape)
    holds = tip_offset.check(_evidence(e, q), D)
    assert holds.holds and holds.effect == "tip_offset"
    phi = np.arctan2(-q[:, 1], -q[:, 0])
    bent_to_plus_y = np.abs(np.angle(np.exp(1j * (phi - np.pi / 2)))) < np.pi / 4
    shaped = e.copy()
    shaped[bent_to_plus_y] += (0.0, 1.5e-3)  # a shape, not an offset: more where bent to +y
    fails = tip_offset.check(_evidence(shaped, q), shaped.mean(axis=0))
    assert not fails.holds and "bend direction part +y" in fails.says


def test_its_correction_moves_the_tracker_sample_and_the_reference_by_minus_d():
    robot = load_robot("experiment")
    effects = replace(robot.effects, tip_offset_x=D[0], tip_offset_y=D[1])
    term = EFFECTS["tip_offset"].correction(effects)
    tip, p = term.to_model_frame(np.array([0.01, 0.02]), np.array([0.03, 0.04]))
    np.testing.assert_allclose(tip, np.array([0.01, 0.02]) - D)
    np.testing.assert_allclose(p, np.array([0.03, 0.04]) - D)
    none, p = term.to_model_frame(None, np.zeros(2))
    assert none is None and p == pytest.approx(-D)


def test_its_regressor_is_the_bend_direction():
    q = _circle(8, turns=1.0)
    x, label = tip_offset.regressor(_Run(q), None)
    assert x.shape == (8, 2) and "bend direction" in label
    np.testing.assert_allclose(np.cos(x[:, 0]), -q[:, 0] / np.hypot(q[:, 0], q[:, 1]))
