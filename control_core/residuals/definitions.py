"""An effect must be what its name says: each fit checked, on parts of the run it was not
fitted on, for the property that defines it.

Called by :func:`.attribution.attribute` for a qualifying candidate before it is chosen and by
:func:`.greedy.greedy_search` before it adds a step; a fit that fails is not reported as that
effect (its part of the residual stays in the remainder, :mod:`.remainder`).

* a registered effect (``control_core.effects``), its module's ``check`` (``tip_offset``: one
  vector in every bend direction and time block), given the :class:`Evidence`.
* ``actuation_delay``, the same over the run: fitted on each half of the run in time (each
  run, with several); it fails where the halves differ by more than ``max(2 ms, 20 %, one log
  period)``: its smallest size, 20 %, or the resolution the data guarantees (the actuation
  channel gives the whole periods exactly; the phase within one is the force channel's,
  which a loop oscillating under the delay can leave unresolved in a part: 20 ms on the AFSMC
  circle, seed 3, is fitted 20.5 ms on the first half and 16.7 ms on the second).
* ``tip_payload``, one mass over the run: fitted on each half in time (each run, with
  several); it fails where they differ by more than ``max(2 g, 20 %)``. A load switched on
  during a run and not recorded is then not reported as its average.
* ``friction_error``, the declared law's shape: the scale fitted on the rows below and above
  the median pulling tension; the capstan law's level grows with the tension, so a right
  shape gives the same scale on both. It fails where they differ by more than ``max(0.1,
  25 %)`` of the whole run's scale: then the friction *law* differs (a larger scale at low
  tension: a level that grows less with the load than the capstan law's, e.g. one that does
  not depend on it).

Other effects have no check here (``None``): their parameters are the one property a fit has.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from control_core.effects import EFFECTS, Definition, Evidence

from .candidates import MIN_SIZE, Candidate, RunData, _fit, channel_residual
from .model_residuals import DEFAULT_WINDOW_S

__all__ = ["Definition", "check_definition"]

Array = np.ndarray
DELAY_SHARE = 0.2
FRICTION_SHARE = 0.25
PAYLOAD_SHARE = 0.2


def _halves(runs: Sequence[RunData]) -> list[list[Array]]:
    """Two parts of the data in time: each run's halves (one run), or the runs themselves."""
    if len(runs) > 1:
        return [[np.full(r.t.size, i == j) for j, r in enumerate(runs)] for i in range(len(runs))]
    n = runs[0].t.size
    index = np.arange(n)
    return [[index < n // 2], [index >= n // 2]]


def _one_value(effect: str, fits: list[float], tolerance: float, definition: str,
               scale: float, unit: str, what: str, key: str, hint: str = "") -> Definition:
    """Whether the fits on the run's parts in time are one value, within ``tolerance``."""
    spread = max(fits) - min(fits)
    said = ", ".join(f"{v * scale:.{2 if unit == 'ms' else 1}f} {unit}" for v in fits)
    if spread <= tolerance:
        return Definition(effect, True, definition, f"the same over the run ({said})",
                          {key: fits})
    digits = 2 if unit == "ms" else 1
    return Definition(effect, False, definition,
                      f"not {what}: fitted {said} on the parts of the run in time (they differ "
                      f"by {spread * scale:.{digits}f} {unit}, beyond "
                      f"{tolerance * scale:.{digits}f} {unit}){hint}", {key: fits})


def check_delay(candidate: Candidate, runs: Sequence[RunData], x: float,
                window_s: float) -> Definition:
    fits = [float(_fit(candidate, runs, masks, window_s)) for masks in _halves(runs)]
    period = float(np.median(np.diff(runs[0].t)))
    tolerance = max(MIN_SIZE["actuation_delay"], DELAY_SHARE * abs(float(x)), period)
    return _one_value("actuation_delay", fits, tolerance, "the same delay over the run", 1e3,
                      "ms", "one delay", "fits_s")


def check_payload(candidate: Candidate, runs: Sequence[RunData], x: float,
                  window_s: float) -> Definition:
    fits = [float(_fit(candidate, runs, masks, window_s)) for masks in _halves(runs)]
    tolerance = max(MIN_SIZE["tip_payload"], PAYLOAD_SHARE * abs(float(x)))
    return _one_value("tip_payload", fits, tolerance, "one mass over the run", 1e3, "g",
                      "one mass", "fits_kg", ": a load that changed during the run?")


def check_friction(candidate: Candidate, runs: Sequence[RunData], x: float,
                   window_s: float) -> Definition:
    pulling = [np.maximum(r.tensions[:, :2], r.tensions[:, 2:]).mean(axis=1) for r in runs]
    median = float(np.median(np.concatenate(pulling)))
    low = [p <= median for p in pulling]
    high = [p > median for p in pulling]
    scale = candidate.to_si
    at = {part: scale(float(_fit(candidate, runs, masks, window_s)))
          for part, masks in (("low", low), ("high", high))}
    whole = scale(float(x))
    tolerance = max(0.1, FRICTION_SHARE * abs(whole))
    parts = {"median_pulling_tension_N": median, "scale_low_tension": at["low"],
             "scale_high_tension": at["high"], "parameter": candidate.parameter}
    said = (f"{candidate.parameter} {at['low']:.3g} below the median pulling tension "
            f"({median:.3g} N), {at['high']:.3g} above it")
    if abs(at["low"] - at["high"]) <= tolerance:
        return Definition("friction_error", True, "the declared friction law's shape",
                          f"the declared law's shape ({said})", parts)
    how = ("its level grows less with the tension than the capstan law's (closer to a "
           "load-independent friction)" if at["low"] > at["high"] else
           "its level grows more with the tension than the capstan law's")
    return Definition("friction_error", False, "the declared friction law's shape",
                      f"the friction law differs from the declared one: {how}; {said}", parts)


def check_definition(candidate: Candidate, runs: Sequence[RunData], x: float | Array,
                     blocks: list[list[Array]], *, alpha: float = 0.05,
                     window_s: float = DEFAULT_WINDOW_S) -> Definition | None:
    """The check of ``candidate`` fitted at ``x`` on top of the models of ``runs`` (the model
    so far), or None where the effect has none (module docstring)."""
    effect = EFFECTS.get(candidate.effect)
    if effect is not None:
        if effect.check is None:
            return None
        evidence = Evidence(
            runs=runs, blocks=blocks, alpha=alpha,
            residual=lambda channel: [channel_residual(r.robot, r, channel, window_s)
                                      for r in runs],
            fit=lambda masks: _fit(candidate, runs, masks, window_s))
        return effect.check(evidence, x)
    if candidate.effect == "actuation_delay":
        return check_delay(candidate, runs, float(x), window_s)
    if candidate.effect == "friction_error":
        return check_friction(candidate, runs, float(x), window_s)
    if candidate.effect == "tip_payload":
        return check_payload(candidate, runs, float(x), window_s)
    return None
