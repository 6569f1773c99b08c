"""What several effects' definition checks share (``Effect.check``): the run's two parts in
time, and whether the fits on them are one value."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .base import Array, Definition


def halves(runs: Sequence) -> list[list[Array]]:
    """Two parts of the data in time: each run's halves (one run), or the runs themselves."""
    if len(runs) > 1:
        return [[np.full(r.t.size, i == j) for j, r in enumerate(runs)] for i in range(len(runs))]
    n = runs[0].t.size
    index = np.arange(n)
    return [[index < n // 2], [index >= n // 2]]


def one_value(effect: str, fits: list[float], tolerance: float, definition: str,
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
