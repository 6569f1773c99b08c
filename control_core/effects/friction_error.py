"""``friction_error``: the tendons' friction is not the declared Dahl/capstan friction.

An error of the model's declared friction (CONVENTIONS.md, Appendix B), not an effect with
parameters of its own: its residual fits (the capstan coefficient's scale, or the presliding
stiffness's), the check that the friction has the declared law's shape, and its regressor.
Only a model that declares a friction has one to scale.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from .base import Array, Definition, Effect, Evidence, Fit, Signals

PHYSICS = (
    "The tendons' friction differs from the declared Dahl/capstan law f_c = T_pull (1 - "
    "exp(-mu theta)) with presliding stiffness sigma (Eqs. B.1, B.2): a coefficient mu s times "
    "the declared one (a lubricant, a worn sheath, another routing), or a stiffness sigma s "
    "times it. The force residual then follows the declared friction's own shape, scaled: "
    "largest where the arm reverses, and growing with the pulling tension as the capstan "
    "law's level does. A friction whose level grows otherwise with the load is another law, "
    "which the check below tells apart.")

MIN_SIZE = 0.1  # 10 % of mu; of sigma's log10 scale, +26 % or -21 % (a choice of the catalogue's)
SHARE = 0.25  # the two tension halves' scales may differ by 25 % of the whole run's


def _scaled(robot: Any, **scales: float) -> Any:
    """The declared Dahl/capstan friction with ``mu`` and / or ``sigma`` scaled."""
    f = robot.friction
    return robot.replace(friction=replace(f, **{k: getattr(f, k) * v for k, v in scales.items()}))


def declares_friction(robot: Any) -> bool:
    return robot.friction is not None


def sigma_scale(period: float) -> tuple[Fit, ...]:
    """The presliding stiffness's scale, fitted as log10 of it (0.1 .. 10)."""
    return (Fit("sigma_scale", "force", (-1.0, 1.0), None, MIN_SIZE,
                build=lambda r, x: _scaled(r, sigma=10.0 ** x), to_si=lambda x: 10.0 ** x,
                size=abs, pin_low=True, applies=declares_friction),)


def check(evidence: Evidence, x: float) -> Definition:
    """The declared law's shape: the scale fitted on the rows below and above the median
    pulling tension; the capstan law's level grows with the tension, so a right shape gives the
    same scale on both. It fails where they differ by more than ``max(0.1, SHARE x`` the whole
    run's scale``)``: then the friction *law* differs (a larger scale at low tension: a level
    that grows less with the load than the capstan law's, e.g. one that does not depend on
    it)."""
    runs, scale = evidence.runs, evidence.to_si
    pulling = [np.maximum(r.tensions[:, :2], r.tensions[:, 2:]).mean(axis=1) for r in runs]
    median = float(np.median(np.concatenate(pulling)))
    low = [p <= median for p in pulling]
    high = [p > median for p in pulling]
    at = {part: scale(float(evidence.fit(masks))) for part, masks in (("low", low),
                                                                       ("high", high))}
    tolerance = max(0.1, SHARE * abs(scale(float(x))))
    parts = {"median_pulling_tension_N": median, "scale_low_tension": at["low"],
             "scale_high_tension": at["high"], "parameter": evidence.parameter}
    said = (f"{evidence.parameter} {at['low']:.3g} below the median pulling tension "
            f"({median:.3g} N), {at['high']:.3g} above it")
    if abs(at["low"] - at["high"]) <= tolerance:
        return Definition("friction_error", True, "the declared friction law's shape",
                          f"the declared law's shape ({said})", parts)
    how = ("its level grows less with the tension than the capstan law's (closer to a "
           "load-independent friction)" if at["low"] > at["high"] else
           "its level grows more with the tension than the capstan law's")
    return Definition("friction_error", False, "the declared friction law's shape",
                      f"the friction law differs from the declared one: {how}; {said}", parts)


def regressor(run: Any, signals: Signals) -> tuple[Array, str]:
    return signals.declared_friction(), "declared friction f (N)"


EFFECT = Effect(
    name="friction_error", physics=PHYSICS, rank=200, parameters=(), declared=False,
    plant_file=False,
    fit=Fit("mu_scale", "force", (0.0, 5.0), None, MIN_SIZE,
            build=lambda r, x: _scaled(r, mu=x), size=lambda x: abs(x - 1.0),
            applies=declares_friction),
    variants=sigma_scale, check=check, regressor=regressor)
