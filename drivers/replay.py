"""A recorded run (``tdcr-run/1``) played back as a driver.

Each ``step`` returns the next recorded frame, whatever tensions it is given: a replay is open
loop, for looking at a run through the console (or any consumer of the Driver contract), not for
controlling anything. The tensions are still checked as every driver checks them (finite, never
a push), and the last ones are kept in ``commanded``. A frame also carries what the run tracked
and commanded when it was recorded (``recorded_desired``, None where the log has no ``xd, yd``;
``recorded_command``, NaN where it has no ``u``), so a console shows the run's own error. At the end of the recording ``step`` raises
:class:`EndOfRecording` (``reset`` starts it again), or with ``loop=True`` starts it again
itself: its ``t`` then falls back to 0.
"""

from __future__ import annotations

import numpy as np

from .base import Driver, SensorFrame, check_command


class EndOfRecording(RuntimeError):
    """The replayed run has no further frame."""


class Replay(Driver):
    """Play back ``run`` (an ``app.records.runlog.RecordedRun``) at its own rate."""

    def __init__(self, run, *, loop: bool = False) -> None:
        if len(run) < 2:
            raise ValueError(f"{run.path}: a replay needs at least 2 rows, got {len(run)}")
        self.run, self.rate, self.loop = run, run.rate, loop
        self.commanded: np.ndarray | None = None
        self.index = 0

    def reset(self, seed: int | None = None) -> SensorFrame:
        self.index, self.commanded = 0, None
        return self._frame(0)

    def step(self, tensions: np.ndarray) -> SensorFrame:
        self.commanded = check_command(tensions).copy()
        if self.index + 1 >= len(self.run):
            if self.loop:
                self.index = 0
                return self._frame(0)
            raise EndOfRecording(f"{self.run.path.name}: the recording ends at "
                                 f"t = {self.run.t[-1]:.3f} s (reset to replay it again)")
        self.index += 1
        return self._frame(self.index)

    def _frame(self, k: int) -> SensorFrame:
        run = self.run
        return SensorFrame(t=float(run.t[k] - run.t[0]), q=run.q[k].copy(), dq=run.dq[k].copy(),
                           tensions=run.tensions[k].copy(), tip=_known(run.tip[k]),
                           recorded_desired=_known(run.tip_desired[k]),
                           recorded_command=run.command[k].copy())  # NaN: not recorded


def _known(values: np.ndarray) -> np.ndarray | None:
    """A copy of a recorded value, or None where the log has it empty."""
    return values.copy() if np.all(np.isfinite(values)) else None
