"""An effect must be what its name says: each fit checked, on parts of the run it was not
fitted on, for the property that defines it.

Called by :func:`.attribution.attribute` for a qualifying candidate before it is chosen and by
:func:`.greedy.greedy_search` before it adds a step; a fit that fails is not reported as that
effect (its part of the residual stays in the remainder, :mod:`.remainder`).

Each effect's check is its module's (``Effect.check``, ``control_core/effects/``), given the
:class:`Evidence`: ``tip_offset`` one vector in every bend direction and time block,
``actuation_delay`` and ``tip_payload`` one value over the run (fitted on each half in time,
each run with several), ``friction_error`` the declared law's shape (the scale the same below
and above the median pulling tension). An effect without one (``None``): its parameters are the
one property a fit has.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from control_core.effects import EFFECTS, Definition, Evidence

from .candidates import Candidate, RunData, _fit, channel_residual
from .model_residuals import DEFAULT_WINDOW_S

__all__ = ["Definition", "check_definition"]

Array = np.ndarray


def check_definition(candidate: Candidate, runs: Sequence[RunData], x: float | Array,
                     blocks: list[list[Array]], *, alpha: float = 0.05,
                     window_s: float = DEFAULT_WINDOW_S) -> Definition | None:
    """The check of ``candidate`` fitted at ``x`` on top of the models of ``runs`` (the model
    so far), or None where the effect has none (module docstring)."""
    effect = EFFECTS[candidate.effect]
    if effect.check is None:
        return None
    evidence = Evidence(
        runs=runs, blocks=blocks, alpha=alpha, parameter=candidate.parameter,
        to_si=candidate.to_si,
        residual=lambda channel: [channel_residual(r.robot, r, channel, window_s)
                                  for r in runs],
        fit=lambda masks: _fit(candidate, runs, masks, window_s))
    return effect.check(evidence, x)
