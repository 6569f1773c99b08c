"""A recorded run's residual analysis, started from the console: ``tdcr residual RUN --out DIR``
in a process of its own (never the page's, never the core's), its progress lines and, at its
end, its answer (``report.json``) or the one line that says what was wrong. It runs at the
console's own priority: the core keeps its timing by its own scheduling whatever the analysis's
nice level (none missed a period beside two CPU hogs), and a lower one only delays the answer
(docs/live-timing.md, "The analysis beside the loop").

Called by the console's page handlers: ``start`` once, then ``snapshot`` as often as the page
redraws (it never blocks).
"""

from __future__ import annotations

import collections
import json
import os
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

NICE = 0  # the analysis's nice increment (bench/analysis_load.py --nice measures others)
LINES_KEPT = 200  # of the analysis's output


@dataclass(frozen=True)
class Snapshot:
    """What the page shows of a job now."""

    running: bool
    progress: str  # the analysis's last line so far
    report: dict | None  # report.json, once it ended well
    error: str | None  # what was wrong, once it ended badly
    out: Path


def recorded_runs(folder: Path, limit: int = 50) -> list[Path]:
    """The run logs in ``folder``, newest first (what the page offers to analyse)."""
    try:
        runs = [p for p in Path(folder).glob("*.csv") if p.with_suffix(".json").exists()]
    except OSError:
        return []
    return sorted(runs, key=lambda p: p.stat().st_mtime, reverse=True)[:limit]


class AnalysisJob:
    """One run's analysis (``tdcr residual``) into ``out``."""

    def __init__(self, run: Path, out: Path, *, nice: int = NICE) -> None:
        self.run, self.out, self.nice = Path(run), Path(out), nice
        self._lines: collections.deque[str] = collections.deque(maxlen=LINES_KEPT)
        self._process: subprocess.Popen | None = None
        self._reader: threading.Thread | None = None

    def start(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        self._process = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "residual", str(self.run), "--out", str(self.out)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            text=True, errors="replace", preexec_fn=lambda: os.nice(self.nice))
        self._reader = threading.Thread(target=self._read, name="analysis-output", daemon=True)
        self._reader.start()

    def snapshot(self) -> Snapshot:
        process = self._process
        running = process is not None and (process.poll() is None or self._reader.is_alive())
        lines = list(self._lines)
        progress = lines[-1] if lines else "starting"
        if running or process is None:
            return Snapshot(True, progress, None, None, self.out)
        if process.returncode != 0:
            said = [line for line in lines if line.startswith("tdcr: error: ")]
            error = (said[-1][len("tdcr: error: "):] if said else
                     f"the analysis ended with code {process.returncode}: {progress}")
            return Snapshot(False, progress, None, error[:500], self.out)
        try:
            report = json.loads((self.out / "report.json").read_text())
        except (OSError, ValueError) as error:
            return Snapshot(False, progress, None, f"report.json unreadable: {error}"[:500],
                            self.out)
        return Snapshot(False, progress, report, None, self.out)

    def stop(self) -> None:
        """End the analysis (the console is closing); by PID, and reaped."""
        process = self._process
        if process is not None and process.poll() is None:
            process.kill()
            process.wait(timeout=10)

    def _read(self) -> None:
        for line in self._process.stdout:  # (its own thread: the page never waits for it)
            line = line.rstrip()
            if line:
                self._lines.append(line[:300])
        self._process.stdout.close()
        self._process.wait()

