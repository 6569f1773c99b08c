"""False positives and detections of the residual attribution over many seeds.

Simulates AFSMC on the 6 s circle on the rig plant, with no undeclared effect (counts how often
the attribution names one: it should be about alpha or less) and with each effect at one
magnitude (counts how often it is named correctly), and prints the counts.

    python experiments/residual_false_positives.py [--seeds 20]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from residual_runs import recorded_run  # noqa: E402  (the tests' run recorder)

from control_core.residuals.attribution import RunData, attribute  # noqa: E402

EFFECTS = {
    "none": ({}, 1.0),
    "actuation_delay": ({"actuation_delay": 0.02}, 1.0),
    "tendon_compliance": ({"tendon_compliance": 2e4}, 1.0),
    "backlash": ({"backlash": 3e-4}, 1.0),
    "tip_payload": ({"tip_payload": 0.005}, 1.0),
    "backbone_damping": ({"backbone_damping": 15.0}, 1.0),
    "tracker_latency": ({"tracker_latency": 0.01}, 1.0),
    "stiffness_error": ({}, 1.05),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--alpha", type=float, default=0.05)
    parser.add_argument("--only", nargs="*", default=None, help="subset of the cases")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        for case, (effects, ei_scale) in EFFECTS.items():
            if args.only and case not in args.only:
                continue
            answers: dict[str, int] = {}
            for seed in range(args.seeds):
                run = recorded_run(Path(folder), f"{case}-{seed}", effects=effects,
                                   ei_scale=ei_scale, seed=100 + seed)
                data = RunData(t=run.t, q=run.q, tensions=run.tensions, tip=run.tip,
                               command=run.command, robot=run.robot)
                answer = attribute([data], alpha=args.alpha).effect
                answers[answer] = answers.get(answer, 0) + 1
            right = answers.get(case, 0)
            print(f"{case:<18} {effects or ('E I x ' + str(ei_scale) if ei_scale != 1 else '-')}"
                  f": {right}/{args.seeds} answered '{case}'; all answers {answers}", flush=True)


if __name__ == "__main__":
    main()
