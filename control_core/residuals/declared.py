"""Declared loads measured back: a tip load an operator switched during a run is declared (its
sidecar records it), so the analysis puts it in the model; here the data are asked how heavy it
was, without it, so that the report can say whether the declared load is what the arm carried.

For each stretch of a run where a declared load is on (from its switch to the next, or the
run's end), the ``tip_payload`` candidate (a point mass at the tip, the force channel) is fitted
to that stretch with the declared model *without* the load, and its interval taken as the
candidate's own (the delete-a-block jackknife of ``attribution.evaluate_candidate``). The load
is *confirmed* where the declared mass is within the interval or closer to the fit than the
smallest payload worth a model term (the candidate's ``min_size``); otherwise the report says it *differs*.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from .attribution import evaluate_candidate
from .candidates import RunData, effect_candidate

MIN_STRETCH_ROWS = 120  # rows a stretch needs to be cut into held-out blocks (residual.MIN_ROWS)
EFFECT = "tip_payload"


@dataclass(frozen=True)
class DeclaredLoadCheck:
    run: int  # index of the run
    from_s: float
    to_s: float
    declared_kg: float
    fitted_kg: float | None  # None: the stretch is too short to measure
    ci95_kg: tuple[float, float] | None
    verdict: str  # "confirmed", "differs" or "too short"

    def as_dict(self) -> dict:
        return {"effect": EFFECT, "run": self.run, "from_s": self.from_s, "to_s": self.to_s,
                "declared_kg": self.declared_kg, "fitted_kg": self.fitted_kg,
                "ci95_kg": None if self.ci95_kg is None else list(self.ci95_kg),
                "verdict": self.verdict}


def check_declared_loads(runs: Sequence[RunData]) -> list[DeclaredLoadCheck]:
    """Every declared load of ``runs`` (``RunData.loads``) measured back, in run and time
    order."""
    candidate = effect_candidate(EFFECT)
    checks = []
    for k, run in enumerate(runs):
        ends = [t for t, _ in run.loads[1:]] + [np.inf]
        for (start, mass), end in zip(run.loads, ends):
            if mass <= 0.0:
                continue
            rows = (run.t >= start) & (run.t < end)
            to_s = float(run.t[rows][-1]) if rows.any() else float(start)
            if np.count_nonzero(rows) < MIN_STRETCH_ROWS:
                checks.append(DeclaredLoadCheck(k, float(start), to_s, mass, None, None,
                                                "too short"))
                continue
            result = evaluate_candidate(candidate, [_stretch(run, rows)])
            fitted = float(result.parameters["mass_kg"])
            lo, hi = (float(v) for v in result.interval["mass_kg"])
            agrees = lo <= mass <= hi or abs(fitted - mass) < candidate.min_size
            checks.append(DeclaredLoadCheck(k, float(start), to_s, mass, fitted, (lo, hi),
                                            "confirmed" if agrees else "differs"))
    return checks


def _stretch(run: RunData, rows: np.ndarray) -> RunData:
    """The rows of ``run`` where one load is on, with no declared load (the model without it)."""
    def cut(values):
        return None if values is None else values[rows]
    return replace(run, t=run.t[rows], q=run.q[rows], tensions=run.tensions[rows],
                   tip=run.tip[rows], command=run.command[rows], dq=cut(run.dq), loads=())
