"""Closing the loop on a plant no one here wrote: `tdcr residual --retrack` on MuJoCo runs, over
seeds (docs/mujoco.md).

For each seed: AFSMC on the 6 s circle on the MuJoCo plant (as `tdcr experiment free-space
--plant mujoco` runs it: sensor noise, 60 Hz), then the whole analysis on that run
(``app.studies.residual.analyse`` with ``retrack_runs=True``): what it answers, the corrected
model it writes, and the trajectory rerun on the same MuJoCo plant with the declared model in
the controller ("before") and the corrected one ("after"). Then the answer is checked on a
held-out run: the same analysis on the next seed's run must give the same effect, and its
parameter is compared.

Printed: the answers and how often each was given; per answered effect its fitted parameters;
the tracking RMSE (true tip, mm) before and after, mean and 95 % interval over the seeds, and
the paired cut ``1 - after / before`` (the two reruns of one seed share the seed).

    python experiments/mujoco_retrack.py [--seeds 10] [--controller AFSMC]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from app.records.runlog import write_run
from app.studies.experiments import RunSpec, execute, run_log_columns
from app.studies.residual import analyse
from control_core.metrics import seed_interval


def record(folder: Path, controller: str, seed: int) -> Path:
    result = execute(RunSpec(robot="experiment", plant="mujoco", controller=controller,
                             trajectory="circle", seed=seed))
    stem = folder / result.spec.name
    write_run(stem, result.sidecar, run_log_columns(result.log, result.shape))
    return stem.with_suffix(".csv")


def _answer(report: dict) -> str:
    """The effects named, in the greedy search's order, or the answer in words."""
    return " + ".join(report["effects"]) or report["effect"]


def _interval(values: list[float], fmt: str = "{:.4g}") -> str:
    if len(values) < 2:
        return f"n = {len(values)}"
    s = seed_interval(values)
    return f"{fmt.format(s.mean)} ({fmt.format(s.low)} .. {fmt.format(s.high)})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--controller", default="AFSMC")
    args = parser.parse_args()
    answers: dict[str, int] = {}
    parameters: dict[str, list[dict]] = {}
    before, after, cut, agreed = [], [], [], 0
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        runs = [record(folder, args.controller, seed) for seed in range(args.seeds + 1)]
        reports = []
        for k, run in enumerate(runs):
            report = analyse([run], folder / f"analysis-{k}", retrack_runs=k < args.seeds)
            reports.append(report)
            if k == args.seeds:  # (the last run is only the held-out check of the one before)
                break
            effect = _answer(report)
            answers[effect] = answers.get(effect, 0) + 1
            if report["parameters"]:
                parameters.setdefault(effect, []).append(report["parameters"])
            if report.get("retrack"):
                before.append(report["retrack"]["declared_rmse_mm"])
                after.append(report["retrack"]["corrected_rmse_mm"])
                cut.append(report["retrack"]["cut"])
            print(f"seed {k}: {effect} {report['parameters']} retrack "
                  f"{report.get('retrack')}", flush=True)
        agreed = sum(_answer(reports[k]) == _answer(reports[k + 1])
                     for k in range(args.seeds))
    print(f"\nMuJoCo plant, {args.controller} on the 6 s circle, {args.seeds} seeds")
    print(f"answers: {answers}; the next seed's run gave the same answer in "
          f"{agreed}/{args.seeds}")
    for effect, fits in parameters.items():
        names = sorted({name for fit in fits for name in fit
                        if isinstance(fit[name], (int, float))})
        for name in names:
            print(f"  {effect}.{name}: {_interval([fit[name] for fit in fits if name in fit])}")
    print(f"tracking RMSE (mm) before {_interval(before)}, after {_interval(after)}, "
          f"cut {_interval(cut, '{:+.1%}')}")


if __name__ == "__main__":
    main()
