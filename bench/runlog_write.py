"""CPU time of a run log's text: the writer's (app/records/runlog.py, msgspec's Ryu digits put
in repr's layout by app/records/repr_text.py) against repr's, on a 1 kHz experiment run.

    python bench/runlog_write.py [--repeats N]

Prints, for one free-space AFSMC run at 1 kHz (two cycles of the circle, 29 columns), the
best CPU time of N of each formatter and the numbers per second, and checks that both texts
are the same bytes. ``tdcr experiment all`` writes 63 such runs (its 1 kHz column).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from app.records.runlog import _format_rows, _repr_rows
from app.studies.experiments import EXPERIMENTS, execute, run_log_columns


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    spec = next(s for s in EXPERIMENTS["free-space"]() if s.controller == "AFSMC")
    from dataclasses import replace

    result = execute(replace(spec, rate=1000.0, reference=True))
    values = np.column_stack(list(run_log_columns(result.log, result.shape).values()))
    _format_rows(values[:1])  # the probe against repr and the compiled pass, outside the timing
    texts, best = {}, {}
    for name, formatter in (("writer", _format_rows), ("repr", _repr_rows)):
        times = []
        for _ in range(args.repeats):
            start = time.process_time()
            texts[name] = formatter(values)
            times.append(time.process_time() - start)
        best[name] = min(times)
    assert texts["writer"] == texts["repr"], "the writer's text is not repr's"
    print(f"{values.shape[0]} rows x {values.shape[1]} columns ({values.size / 1e6:.2f} M numbers, "
          f"{len(texts['repr']) / 1e6:.1f} MB): writer {best['writer']:.3f} s CPU "
          f"({values.size / best['writer'] / 1e6:.1f} M numbers/s), repr {best['repr']:.3f} s "
          f"({values.size / best['repr'] / 1e6:.1f} M/s), ratio {best['repr'] / best['writer']:.1f}; "
          "same bytes")


if __name__ == "__main__":
    main()
