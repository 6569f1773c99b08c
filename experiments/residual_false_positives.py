"""False positives, detections and parameter errors of the residual attribution over many seeds.

Each case is a simulated run on the rig plant (sensor noise, 60 Hz) with one undeclared effect
or none, 6 s: AFSMC on the circle, or a clean chattering SMC run on it, or an open-loop path
reversing several times a second under a declared capstan mu of 0.3. For every case and seed
the attribution's answer is counted (a confusion table, truth x answer, with the Wilson 95 %
interval of the right answers) and, where the effect is named, the relative error of its
parameter (mean and 95 % seed interval).

    python experiments/residual_false_positives.py [--seeds 10] [--only CASE ...]

Not covered yet: two effects at once (the greedy search of issue 13 is not built).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from residual_runs import recorded_run, reversal_run  # noqa: E402  (the tests' run recorders)

from control_core.metrics import proportion_interval, seed_interval  # noqa: E402
from control_core.residuals.attribution import RunData, attribute  # noqa: E402

PERIOD = 1.0 / 60.0
# case: (recorder options, expected answer, parameter, true value)
CASES = {
    "none": ({}, "none", None, None),
    "none-SMC": ({"controller": "SMC"}, "none", None, None),
    "none-reversals": ({"open_loop": True, "declared_mu": 0.3}, "none", None, None),
    "delay-1-period": ({"effects": {"actuation_delay": PERIOD}}, "actuation_delay", "delay_s",
                       PERIOD),
    "delay-12ms": ({"effects": {"actuation_delay": 0.012}}, "actuation_delay", "delay_s", 0.012),
    "tendon_compliance": ({"effects": {"tendon_compliance": 2e4}}, "tendon_compliance",
                          "stiffness_N_per_m", 2e4),
    "backlash": ({"effects": {"backlash": 3e-4}}, "backlash", "play_m", 3e-4),
    "encoder_play": ({"effects": {"encoder_play": 3e-4}}, "encoder_play", "play_m", 3e-4),
    "tip_payload": ({"effects": {"tip_payload": 0.005}}, "tip_payload", "mass_kg", 0.005),
    "backbone_damping": ({"effects": {"backbone_damping": 15.0}}, "backbone_damping",
                         "damping_N_s_per_m", 15.0),
    "tracker_latency": ({"effects": {"tracker_latency": 0.01}}, "tracker_latency", "latency_s",
                        0.01),
    "stiffness_error": ({"ei_scale": 1.05}, "stiffness_error", "EI_scale", 1.05),
    "friction-up": ({"friction_mu": 0.3}, "friction_error", "mu_scale", 3.0),
    "friction-down": ({"friction_mu": 0.05}, "friction_error", "mu_scale", 0.5),
}


def run_case(folder: Path, case: str, seed: int):
    options = dict(CASES[case][0])
    if options.pop("open_loop", False):
        return reversal_run(folder, f"{case}-{seed}", seed=100 + seed, **options)
    return recorded_run(folder, f"{case}-{seed}", seed=100 + seed, **options)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--alpha", type=float, default=0.05)
    parser.add_argument("--only", nargs="*", default=None, choices=list(CASES),
                        help="subset of the cases")
    args = parser.parse_args()
    table: dict[str, dict[str, int]] = {}
    with tempfile.TemporaryDirectory() as folder:
        for case, (_, expected, parameter, truth) in CASES.items():
            if args.only and case not in args.only:
                continue
            answers: dict[str, int] = {}
            errors = []
            for seed in range(args.seeds):
                run = run_case(Path(folder), case, seed)
                data = RunData(t=run.t, q=run.q, tensions=run.tensions, tip=run.tip,
                               command=run.command, robot=run.robot, dq=run.dq)
                result = attribute([data], alpha=args.alpha)
                answers[result.effect] = answers.get(result.effect, 0) + 1
                if parameter and result.effect == expected:
                    errors.append(result.chosen.parameters[parameter] / truth - 1.0)
            table[case] = answers
            right = answers.get(expected, 0)
            lo, hi = proportion_interval(right, args.seeds)
            line = (f"{case:<18} expected {expected:<18} right {right}/{args.seeds} "
                    f"(95 % {lo:.2f}-{hi:.2f}); answers {answers}")
            if len(errors) >= 2:
                s = seed_interval(errors)
                line += (f"; {parameter} error {s.mean:+.1%} (95 % {s.low:+.1%} .. "
                         f"{s.high:+.1%}, n = {s.n})")
            print(line, flush=True)
    answers = sorted({a for row in table.values() for a in row})
    print("\nconfusion (truth x answer):")
    print(f"{'':<18} " + " ".join(f"{a[:10]:>10}" for a in answers))
    for case, row in table.items():
        print(f"{case:<18} " + " ".join(f"{row.get(a, 0):>10}" for a in answers))


if __name__ == "__main__":
    main()
