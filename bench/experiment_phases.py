"""Where the CPU time of ``tdcr experiment all`` (one seed) goes: every run of every
experiment, its log and its figures, one after the other in this process.

    python bench/experiment_phases.py [--out DIR]

Prints the CPU seconds of: the imports; the closed loops (``run_closed_loop``); the rest of
each run's scoring; the run logs' text and files at the control rate and at the 1 kHz
reference rate; the figures (every condition's three, as the report draws them). The pool of
``tdcr experiment`` runs the same work on every core; its own start, the results sent back
and the reports' text come on top (``python bench/simulator.py --all`` times the whole).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import defaultdict
from pathlib import Path

T = time.process_time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="folder (default: a temporary)")
    args = parser.parse_args()
    start = T()
    from app.records.runlog import write_run
    from app.studies import experiments
    from app.studies.report import _condition, _condition_title, _figures
    phases: dict[str, float] = defaultdict(float)
    phases["imports"] = T() - start
    loop = experiments.run_closed_loop

    def timed_loop(*args, **kwargs):
        begun = T()
        try:
            return loop(*args, **kwargs)
        finally:
            phases["closed loops"] += T() - begun

    experiments.run_closed_loop = timed_loop
    with tempfile.TemporaryDirectory() as temporary:
        out = args.out or Path(temporary)
        drawn = defaultdict(list)
        for name in experiments.EXPERIMENTS:
            folder, specs = experiments._plan(name, out, cycles=None, rate=None, seeds=1,
                                              reference_rate=experiments.REFERENCE_RATE,
                                              plant=None)
            for spec in specs:
                begun = T()
                result = experiments.execute(spec)
                phases["scoring, set-up"] += T() - begun
                begun = T()
                write_run(folder / "runs" / spec.name, result.sidecar,
                          experiments.run_log_columns(result.log, result.shape))
                phases["logs at 1 kHz" if spec.reference else "logs at 60 Hz"] += T() - begun
                if not spec.reference:
                    drawn[folder, _condition(result)].append(result)
        begun = T()
        for index, ((folder, condition), runs) in enumerate(drawn.items()):
            _figures(runs, folder, str(index), _condition_title(condition))
        phases["figures"] = T() - begun
    phases["scoring, set-up"] -= phases["closed loops"]
    import os
    print(", ".join(f"{key} {value:.1f} s" for key, value in phases.items())
          + f"; total {T() - start:.1f} s CPU ({len(drawn)} conditions), load average "
          f"{os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
