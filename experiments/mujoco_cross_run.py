"""What `tdcr residual` says of MuJoCo runs on two paths and under two controllers, alone and
held out across runs (issue 21).

Records AFSMC on the circle, AFSMC on the compound path and SMC on the circle on the MuJoCo
plant (as ``tdcr experiment free-space --plant mujoco`` does, one seed), analyses each run alone
and then all three together, where each run's rows come from the effects fitted on the other
two (``report.json`` ``per_run``). Prints the answer, whether it is complete, what each channel's
remainder follows, and the definitional checks that failed.

    python experiments/mujoco_cross_run.py [--seed 0] [--out DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from app.records.runlog import write_run
from app.studies.experiments import RunSpec, execute, run_log_columns
from app.studies.residual import analyse

RUNS = (("AFSMC", "circle"), ("AFSMC", "compound"), ("SMC", "circle"))


def _said(report: dict) -> str:
    answer = " + ".join(report["effects"]) or report["effect"]
    left = {c: (f"removed {r['removed']:.1%}, "
                + (f"structured (follows {r['follows']})" if r["structured"] else "noise"))
            for c, r in report["remainder"].items()}
    failed = [f"{u['effect']}: {u['says']}" for u in report["undefined"]]
    return (f"{answer} {report['parameters']}; complete: {report['complete']}; {left}"
            + (f"; not what its name says: {failed}" if failed else ""))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="keep the runs and reports here")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        folder = args.out or Path(scratch)
        folder.mkdir(parents=True, exist_ok=True)
        paths = []
        for controller, trajectory in RUNS:
            start = time.perf_counter()
            result = execute(RunSpec(robot="experiment", plant="mujoco", controller=controller,
                                     trajectory=trajectory, seed=args.seed))
            stem = folder / result.spec.name
            write_run(stem, result.sidecar, run_log_columns(result.log, result.shape))
            paths.append(stem.with_suffix(".csv"))
            report = analyse([paths[-1]], folder / f"alone-{stem.name}")
            print(f"{stem.name} alone ({time.perf_counter() - start:.0f} s): {_said(report)}",
                  flush=True)
        report = analyse(paths, folder / "all")
        print(f"all three, each held out in turn: {_said(report)}")
        for run in report["per_run"]:
            left = {c: (f"removed {r['removed']:.1%}, "
                        + ("structured" if r["structured"] else "noise"))
                    for c, r in run["remainder"].items()}
            print(f"  {Path(run['run']).stem}: complete {run['complete']}; {left}")


if __name__ == "__main__":
    main()
