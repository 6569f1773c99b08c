"""Closing the loop on tracking: `tdcr residual --retrack` over seeds, per effect.

Each case is a simulated run of AFSMC on the 6 s circle on the rig plant (sensor noise, 60 Hz)
with one effect the declared model lacks (the controller is not told of it). The whole analysis
runs on the run (``app.studies.residual.analyse`` with ``retrack_runs=True``): it finds the effect,
writes ``model.toml``, and reruns the trajectory in the simulator whose arm is the corrected
model, once with the declared model in the controller ("before") and once with the corrected
one ("after"; the drive and sensor effects through ``control_core/corrections.py``). Printed
per case: how often the effect was found, the tracking RMSE before and after (mean and 95 %
seed interval), the paired cut ``1 - after / before`` (mean, 95 % interval over the seeds, the
runs of one seed sharing it), and the RMSE on the arm without the effect (the floor).

    python experiments/residual_retrack.py [--seeds 10] [--only CASE ...]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from residual_runs import recorded_run  # noqa: E402  (the tests' run recorder)

from app.studies.residual import analyse  # noqa: E402
from control_core.metrics import seed_interval  # noqa: E402

# case: (recorder options, the effect the analysis should find)
CASES = {
    "payload-50g": ({"effects": {"tip_payload": 0.05}}, "tip_payload"),
    "damping-30": ({"effects": {"backbone_damping": 30.0}}, "backbone_damping"),
    "stiffness+15%": ({"ei_scale": 1.15}, "stiffness_error"),
    "delay-12ms": ({"effects": {"actuation_delay": 0.012}}, "actuation_delay"),
    "compliance-20N/mm": ({"effects": {"tendon_compliance": 2e4}}, "tendon_compliance"),
    "backlash-0.3mm": ({"effects": {"backlash": 3e-4}}, "backlash"),
    "encoder_play-0.3mm": ({"effects": {"encoder_play": 3e-4}}, "encoder_play"),
    "latency-30ms": ({"effects": {"tracker_latency": 0.03}}, "tracker_latency"),
}


def _interval(values: list[float], fmt: str = "{:.3f}") -> str:
    if len(values) < 2:
        return "n < 2"
    s = seed_interval(values)
    return f"{fmt.format(s.mean)} ({fmt.format(s.low)} .. {fmt.format(s.high)})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--only", nargs="*", default=None, choices=list(CASES))
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        for case, (options, expected) in CASES.items():
            if args.only and case not in args.only:
                continue
            before, after, cut, clean, answers = [], [], [], [], {}
            for seed in range(args.seeds):
                stem = f"{case.replace('/', '_')}-{seed}"
                recorded_run(Path(folder), stem, seed=200 + seed, **options)
                report = analyse([Path(folder) / f"{stem}.csv"], Path(folder) / stem,
                                 retrack_runs=True)
                answers[report["effect"]] = answers.get(report["effect"], 0) + 1
                if report["effect"] != expected:
                    continue
                r = report["retrack"]
                before.append(r["declared_rmse_mm"])
                after.append(r["corrected_rmse_mm"])
                cut.append(r["cut"])
                clean.append(r["clean_rmse_mm"])
            print(f"{case:<20} found {answers.get(expected, 0)}/{args.seeds} {answers}; "
                  f"tracking RMSE (mm) before {_interval(before)}, after {_interval(after)}, "
                  f"cut {_interval(cut, '{:+.1%}')}, without the effect {_interval(clean)}",
                  flush=True)


if __name__ == "__main__":
    main()
