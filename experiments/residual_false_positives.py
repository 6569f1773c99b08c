"""False positives, detections and parameter errors of the residual attribution over many seeds.

Each case is a simulated run on the rig plant (sensor noise, 60 Hz) with one or two undeclared
effects or none, 6 s: AFSMC on the circle, or a clean chattering SMC run on it, or an open-loop
path reversing several times a second under a declared capstan mu of 0.3. For every case and seed
the answer of the attribution with the greedy search (``tdcr residual``'s: the effects found,
joined by ``+`` in alphabetical order, or ``none`` / ``unexplained``) and whether it is
``complete`` (no structured remainder, control_core/residuals/remainder.py) are counted (a
confusion table, truth x answer, with the Wilson 95 % interval of the right answers) and, where
the effects are named, the relative error of each parameter (mean and 95 % seed interval).

Pre-registered (issue 21; cases, seeds and thresholds written and committed before the run):
the seeds are 1000 + k, k = 0 .. seeds - 1 (``--first-seed 1000``), a range no test, study or
development run had used (the tests use 0-9, 103, 106 and 300; this study 100-109 before; the
retrack study 200-209). The three cases ``nocat-*`` have no term in the catalogue: a sag that
follows the bend direction, a backbone 30 % stiffer in one bending plane, a tendon routing
radius 10 % off its drawing. What counts as right (the issue's done-when, ``DONE_WHEN``):

* clean cases: ``none`` and complete, in 10/10;
* each single in-catalogue effect: named, its parameter within 20 %, and complete, in >= 9/10;
* each pair: both named, in >= 8/10;
* each case with no catalogue term: not complete, or ``unexplained``, in >= 9/10, and never
  a complete answer naming an effect.

    python experiments/residual_false_positives.py [--seeds 10] [--first-seed 1000]
        [--only CASE ...]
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
from control_core.residuals.greedy import greedy_search  # noqa: E402
from control_core.residuals.remainder import final_residuals, remainder  # noqa: E402
from control_core.residuals.attribution import _blocks  # noqa: E402

PERIOD = 1.0 / 60.0
NO_TERM = "no catalogue term"
# case: (recorder options, {expected effect: (parameter, true value)} or the expected answer)
CASES = {
    "none": ({}, "none"),
    "none-SMC": ({"controller": "SMC"}, "none"),
    "none-reversals": ({"open_loop": True, "declared_mu": 0.3}, "none"),
    "delay-1-period": ({"effects": {"actuation_delay": PERIOD}},
                       {"actuation_delay": ("delay_s", PERIOD)}),
    "delay-12ms": ({"effects": {"actuation_delay": 0.012}},
                   {"actuation_delay": ("delay_s", 0.012)}),
    "tendon_compliance": ({"effects": {"tendon_compliance": 2e4}},
                          {"tendon_compliance": ("stiffness_N_per_m", 2e4)}),
    "backlash": ({"effects": {"backlash": 3e-4}}, {"backlash": ("play_m", 3e-4)}),
    "encoder_play": ({"effects": {"encoder_play": 3e-4}}, {"encoder_play": ("play_m", 3e-4)}),
    "tip_payload": ({"effects": {"tip_payload": 0.005}}, {"tip_payload": ("mass_kg", 0.005)}),
    "backbone_damping": ({"effects": {"backbone_damping": 15.0}},
                         {"backbone_damping": ("damping_N_s_per_m", 15.0)}),
    "tracker_latency": ({"effects": {"tracker_latency": 0.01}},
                        {"tracker_latency": ("latency_s", 0.01)}),
    "stiffness_error": ({"ei_scale": 1.05}, {"stiffness_error": ("EI_scale", 1.05)}),
    "friction-up": ({"friction_mu": 0.3}, {"friction_error": ("mu_scale", 3.0)}),
    "friction-down": ({"friction_mu": 0.05}, {"friction_error": ("mu_scale", 0.5)}),
    "tip_offset": ({"effects": {"tip_offset_x": 6e-4, "tip_offset_y": -8e-4}},
                   {"tip_offset": ("offset_y_m", -8e-4)}),
    "payload+compliance": ({"effects": {"tip_payload": 0.02, "tendon_compliance": 2e4}},
                           {"tip_payload": ("mass_kg", 0.02),
                            "tendon_compliance": ("stiffness_N_per_m", 2e4)}),
    "damping+latency": ({"effects": {"backbone_damping": 30.0, "tracker_latency": 0.03}},
                        {"backbone_damping": ("damping_N_s_per_m", 30.0),
                         "tracker_latency": ("latency_s", 0.03)}),
    "backlash+stiffness": ({"effects": {"backlash": 3e-4}, "ei_scale": 1.15},
                           {"backlash": ("play_m", 3e-4), "stiffness_error": ("EI_scale", 1.15)}),
    # MuJoCo's residual in kind (docs/mujoco.md): a lower friction level and a sagging tip
    "friction-down+tip_offset": ({"friction_mu": 0.05,
                                  "effects": {"tip_offset_x": 0.0, "tip_offset_y": -2e-3}},
                                 {"friction_error": ("mu_scale", 0.5),
                                  "tip_offset": ("offset_y_m", -2e-3)}),
    # no catalogue term (drivers/simulator EffectsSpec; tests/residual_runs.py r_scale): the
    # right answer is an incomplete one, or unexplained
    "nocat-bend-sag": ({"effects": {"tip_sag": 2e-3, "tip_sag_bend": 0.8e-3}}, NO_TERM),
    "nocat-anisotropic-backbone": ({"effects": {"stiffness_anisotropy": 0.3}}, NO_TERM),
    "nocat-routing-radius": ({"r_scale": 1.1}, NO_TERM),
}
FIRST_SEED = 1000
SINGLE_SHARE, PAIR_SHARE, NO_TERM_SHARE = 0.9, 0.8, 0.9  # the done-when's 9/10, 8/10, 9/10
PARAMETER_TOLERANCE = 0.2


def expected_answer(truth) -> str:
    return truth if isinstance(truth, str) else "+".join(sorted(truth))


def run_case(folder: Path, case: str, seed: int):
    options = dict(CASES[case][0])
    if options.pop("open_loop", False):
        return reversal_run(folder, f"{case}-{seed}", seed=seed, **options)
    return recorded_run(folder, f"{case}-{seed}", seed=seed, **options)


def answer(data: RunData, alpha: float) -> tuple[str, dict[str, dict[str, float]], bool]:
    """The answer (effects joined by + in alphabetical order, or none / unexplained), each
    named effect's parameters, and whether the answer is complete."""
    first = attribute([data], alpha=alpha)
    search = greedy_search([data], first, alpha=alpha)
    complete, _ = remainder([data], _blocks([data], 5), final_residuals([data], search),
                            alpha=alpha)
    if search is None:
        return first.effect, {}, complete
    return ("+".join(sorted(search.effects)), {s.effect: s.parameters for s in search.steps},
            complete)


def right(truth, said: str, parameters: dict, complete: bool) -> bool:
    """Whether one run's answer counts as right under ``DONE_WHEN`` (module docstring)."""
    if truth == NO_TERM:
        return said == "unexplained" or not complete
    if isinstance(truth, str):  # a clean case
        return said == truth and complete
    if said != expected_answer(truth):
        return False
    if len(truth) > 1:  # a pair: both named
        return True
    (effect, (parameter, value)), = truth.items()
    return complete and abs(parameters[effect][parameter] / value - 1.0) <= PARAMETER_TOLERANCE


def done_when(truth, rights: int, seeds: int, wrong_full: int) -> bool:
    """The case's done-when threshold (module docstring)."""
    if truth == NO_TERM:
        return rights >= NO_TERM_SHARE * seeds and wrong_full == 0
    if isinstance(truth, str):
        return rights == seeds
    return rights >= (PAIR_SHARE if len(truth) > 1 else SINGLE_SHARE) * seeds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=FIRST_SEED,
                        help="seeds first-seed .. first-seed + seeds - 1 (pre-registered: 1000)")
    parser.add_argument("--alpha", type=float, default=0.05)
    parser.add_argument("--only", nargs="*", default=None, choices=list(CASES),
                        help="subset of the cases")
    args = parser.parse_args()
    table: dict[str, dict[str, int]] = {}
    with tempfile.TemporaryDirectory() as folder:
        for case, (_, truth) in CASES.items():
            if args.only and case not in args.only:
                continue
            expected = expected_answer(truth)
            answers: dict[str, int] = {}
            errors: dict[str, list[float]] = {}
            rights, wrong_full = 0, 0
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                run = run_case(Path(folder), case, seed)
                data = RunData(t=run.t, q=run.q, tensions=run.tensions, tip=run.tip,
                               command=run.command, robot=run.robot, dq=run.dq)
                said, parameters, complete = answer(data, args.alpha)
                label = f"{said} ({'complete' if complete else 'not complete'})"
                answers[label] = answers.get(label, 0) + 1
                rights += right(truth, said, parameters, complete)
                wrong_full += (truth == NO_TERM and complete and bool(parameters))
                if isinstance(truth, dict):
                    for effect, (parameter, value) in truth.items():
                        if effect in parameters:
                            errors.setdefault(effect, []).append(
                                parameters[effect][parameter] / value - 1.0)
            table[case] = answers
            lo, hi = proportion_interval(rights, args.seeds)
            verdict = "meets" if done_when(truth, rights, args.seeds, wrong_full) else "FAILS"
            line = (f"{case:<20} expected {expected:<30} right {rights}/{args.seeds} "
                    f"(95 % {lo:.2f}-{hi:.2f}; {verdict} its done-when"
                    + (f"; complete answers naming an effect: {wrong_full}"
                       if truth == NO_TERM else "") + f"); answers {answers}")
            for effect, values in errors.items():
                if len(values) >= 2 and isinstance(truth, dict):
                    e = seed_interval(values)
                    line += (f"; {truth[effect][0]} error {e.mean:+.1%} (95 % {e.low:+.1%} .. "
                             f"{e.high:+.1%}, n = {e.n}, within 20 %: "
                             f"{sum(abs(v) <= 0.2 for v in values)})")
            print(line, flush=True)
    answers = sorted({a for row in table.values() for a in row})
    print("\nconfusion (truth x answer):")
    print(f"{'':<20} " + " ".join(f"{a[:12]:>12}" for a in answers))
    for case, row in table.items():
        print(f"{case:<20} " + " ".join(f"{row.get(a, 0):>12}" for a in answers))
    print("\n(columns cut to 12 characters; the answers in full:)")
    for a in answers:
        print(f"  {a}")


if __name__ == "__main__":
    main()
