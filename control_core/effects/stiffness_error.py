"""``stiffness_error``: the backbone's bending stiffness E I is not the declared one.

An error of the model's own constant, not an effect with parameters of its own: a simulated
world has it by its robot file's E, a model corrects it by its E. Here: its residual fit on
the force channel (the scale of E I) and its regressor.
"""

from __future__ import annotations

from typing import Any

from .base import Array, Effect, Fit, Signals

PHYSICS = (
    "The backbone's bending stiffness E I is s times the declared one: a Young's modulus "
    "other than the datasheet's, a backbone of another diameter, a sheath that stiffens it. "
    "The elastic generalized force E I q / (L R^2) of Eq. (8) is then s times the model's; "
    "the encoders and the tracker are unchanged. The force residual is about (s - 1) times the "
    "model's elastic force: proportional to the bending q, at rest as in motion.")

BOUNDS = (0.5, 2.0)  # of s
MIN_SIZE = 0.02  # 2 % of E I: a choice of the catalogue's, no physical floor argued


def build(robot: Any, x: float) -> Any:
    """The model with its E I scaled by x."""
    return robot.replace(E=robot.E * x)


def regressor(run: Any, signals: Signals) -> tuple[Array, str]:
    return run.q * run.robot.bending_stiffness / run.robot.R ** 2, "E I q / (L R^2) (N)"


EFFECT = Effect(
    name="stiffness_error", physics=PHYSICS, rank=60, parameters=(), declared=False,
    plant_file=False,
    fit=Fit("EI_scale", "force", BOUNDS, None, MIN_SIZE, build=build,
            size=lambda x: abs(x - 1.0), pin_low=True),
    regressor=regressor)
