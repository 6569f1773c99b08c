"""Reports of an experiment: the paper's table layout with the paper's numbers beside ours,
the Welch tests, figures (PNG) and a machine-readable ``report.json``."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from app.studies import paper_numbers as paper
from app.studies.runs import CYCLES, REFERENCE_RATE, RunResult
from control_core.metrics import seed_interval, welch_one_tailed

if TYPE_CHECKING:
    from concurrent.futures import Executor

CONTROLLER_ORDER = ("SMC", "AFSMC", "AFSMC-RA", "SMC+Fuzzy_f", "SMC+Fuzzy_s", "RMRC")
ADAPTIVE = ("AFSMC", "AFSMC-RA")  # the paper's and the rate-aware one, each compared per path


def _condition(result: "RunResult") -> tuple:
    spec = result.spec
    return (spec.load_g, spec.load_mode, spec.period, spec.allocation)


def _condition_title(condition: tuple) -> str:
    load_g, mode, period, allocation = condition
    parts = [f"period {period:g} s"]
    parts.append(f"load {load_g:g} g ({'constant' if mode == 'constant' else 'pulley'})"
                 if load_g else "free space")
    if allocation != "antagonistic":
        parts.append("WITHOUT the antagonistic allocation (Eq. 12): tendon i alone")
    return ", ".join(parts)


def _paper_row(name: str, condition: tuple, trajectory: str, controller: str) -> dict | None:
    load_g, mode, period, allocation = condition
    if allocation != "antagonistic":
        return None
    if name == "appendix-b":
        return paper.APPENDIX_B.get((trajectory, controller))
    if name in ("free-space", "ablation"):
        table = paper.FREE_SPACE if name == "free-space" else paper.ABLATION
        return table.get((trajectory, controller))
    if name == "load-constant":
        return paper.LOAD_CONSTANT.get((int(load_g), trajectory, controller))
    if name == "load-variable":
        return paper.LOAD_VARIABLE.get((int(load_g), trajectory, controller))
    if name == "speeds" and trajectory == "mean":
        value = paper.SPEEDS.get((period, controller))
        return None if value is None else {"rmse_mm": value, "sd_mm": None, "se_mm": None}
    return None


def _fmt(value: float | None, digits: int = 3) -> str:
    return "-" if value is None or (isinstance(value, float) and np.isnan(value)) else \
        f"{value:.{digits}f}"


def _mean_row(rows: list["RunResult"]) -> dict[str, float | None]:
    """Arithmetic means of the rows' metrics: over seeds, and over paths for the paper's
    'Mean value on two trajectories' (then over both, seed by seed), with ``rmse_interval``
    the 95 % interval over seeds of the RMSE (None for one seed)."""
    out: dict[str, float | None] = {}
    for key in ("rmse_mm", "rmse_rel_pct", "sd_mm", "sd_rel_pct"):
        out[key] = float(np.mean([r.metrics[key] for r in rows]))
    se = [r.metrics["se_mm"] for r in rows if r.metrics["se_mm"] is not None]
    out["se_mm"] = float(np.mean(se)) if se else None
    estimates = [r.metrics["fermse_N"] for r in rows if r.metrics["fermse_N"] is not None]
    out["fermse_N"] = [float(x) for x in np.mean(estimates, axis=0)] if estimates else None
    by_seed = _by_seed(rows)
    out["rmse_interval"] = (seed_interval([np.mean(v) for v in by_seed.values()])
                            if len(by_seed) > 1 else None)
    return out


def _by_seed(rows: list["RunResult"]) -> dict[int, list[float]]:
    seeds: dict[int, list[float]] = defaultdict(list)
    for r in rows:
        seeds[r.spec.seed].append(r.metrics["rmse_mm"])
    return seeds


def _rate_text(rate: float) -> str:
    return f"{rate / 1000:g} kHz" if rate >= 1000 else f"{rate:g} Hz"


def _rmse_text(rows: list["RunResult"]) -> str:
    if not rows:
        return "-"
    m = _mean_row(rows)
    interval = m["rmse_interval"]
    return _fmt(m["rmse_mm"]) + ("" if interval is None else
                                 f" [{interval.low:.3f}, {interval.high:.3f}]")


def _table(name: str, condition: tuple, results: list["RunResult"],
           references: list["RunResult"] = ()) -> list[str]:
    """The paper's table for one condition; ``references``: the same runs at the reference
    rate, in a column of their own beside the RMSE."""
    seeds = len({r.spec.seed for r in results})
    spread = f" over {seeds} seeds [95 %]" if seeds > 1 else ""
    reference_rate = references[0].rate_hz if references else None
    extra = f" RMSE at {_rate_text(reference_rate)} (mm) |" if references else ""
    lines = [f"| Trajectory | Controller | RMSE (mm){spread} | paper |{extra} Rel. RMSE | "
             "SD (mm) | paper | Rel. SD | SE (mm) | paper | FERMSE T1, T2 (N) | min T (N) |",
             "|---|---|---|---|" + ("---|" if references else "") + "---|---|---|---|---|---|"
             "---|---|"]
    groups: dict[tuple[str, str], list] = defaultdict(list)
    for result in results:
        groups[result.spec.trajectory, result.spec.controller].append(result)
    at_reference: dict[tuple[str, str], list] = defaultdict(list)
    for result in references:
        at_reference[result.spec.trajectory, result.spec.controller].append(result)
        at_reference["mean", result.spec.controller].append(result)
    trajectories = list(dict.fromkeys(r.spec.trajectory for r in results))
    controllers = sorted({r.spec.controller for r in results}, key=CONTROLLER_ORDER.index)
    rows = [(trajectory, controller, groups[trajectory, controller])
            for trajectory in trajectories for controller in controllers
            if (trajectory, controller) in groups]
    if len(trajectories) > 1:
        rows += [("mean", controller, [r for r in results if r.spec.controller == controller])
                 for controller in controllers]
    for trajectory, controller, runs in rows:
        m, min_tension = _mean_row(runs), min(r.metrics["min_tension_N"] for r in runs)
        ref = _paper_row(name, condition, trajectory, controller) or {}
        fer = m.get("fermse_N")
        fer_text = "-" if fer is None else f"{fer[0]:.3f}, {fer[1]:.3f}"
        reference = (f" {_rmse_text(at_reference[trajectory, controller])} |" if references
                     else "")
        lines.append(
            f"| {trajectory} | {controller} | {_rmse_text(runs)} | {_fmt(ref.get('rmse_mm'))} "
            f"|{reference} {_fmt(m['rmse_rel_pct'], 2)}% | {_fmt(m['sd_mm'])} | {_fmt(ref.get('sd_mm'))} | "
            f"{_fmt(m['sd_rel_pct'], 2)}% | {_fmt(m['se_mm'])} | {_fmt(ref.get('se_mm'))} | "
            f"{fer_text} | {min_tension:.3f} |")
    return lines


NOTES = [
    "## Notes", "",
    "- RMSE and SD: the root mean square and the standard deviation of the distance between "
    "the simulator's true tip and the desired tip, over the whole run (lead-in included); "
    "Rel.: as a share of the backbone length L. SE: Eq. (22), "
    "the spread of the tip's distance from the circle's centre (max - min), after the lead-in; "
    "circle only. FERMSE: RMSE of f_hat against the plant's true friction (the simulator's Dahl "
    "friction; on the MuJoCo plant, its tendon friction loss), per tendon pair. "
    "min T: the least tension of any tendon in the run (never negative).",
    "- Per-path comparisons with several seeds: the mean of the seeds' paired differences "
    "with its unadjusted Student-t 95 % interval, and a verdict from a two-sided paired t-test "
    "whose p-values are Holm-adjusted over every such comparison in this report.",
    "- Welch tests: every cycle's error norm of both paths is one sample, as the paper's degrees "
    "of freedom suggest it did too. Consecutive cycles are correlated, so the p-values overstate "
    "the evidence; the effect size d does not depend on the sample count. They use seed 0's "
    "runs; with `--seeds N` the evidence across seeds is the paired comparison per path (each "
    "seed's difference of RMSE, mean and Student-t 95 % interval) and the RMSE column's "
    "interval.",
    "- AFSMC-RA is beyond the paper: AFSMC with the slope of W_hat bounded by the control rate "
    "(control_core/rate_aware.py); the paper's columns are the paper's AFSMC.",
    "- Where and why these numbers differ from the paper's: docs/reproduction.md.", ""]


def _comparisons(runs: list["RunResult"]) -> list[dict]:
    """Each adaptive controller against each other one, path by path (a mean can hide a path
    it loses), paired by seed: the RMSEs of the seeds both have."""
    found = []
    by_path: dict[str, dict[str, dict[int, float]]] = defaultdict(lambda: defaultdict(dict))
    for r in runs:
        if r.spec.allocation == "antagonistic":
            by_path[r.spec.trajectory][r.spec.controller][r.spec.seed] = r.metrics["rmse_mm"]
    for trajectory, errors in by_path.items():
        for ours in ADAPTIVE:
            for other in CONTROLLER_ORDER:
                earlier = (other in ADAPTIVE
                           and CONTROLLER_ORDER.index(other) < CONTROLLER_ORDER.index(ours))
                if ours not in errors or other == ours or other not in errors or earlier:
                    continue  # (a pair of adaptive ones once, not twice)
                seeds = sorted(set(errors[ours]) & set(errors[other]))
                a = np.array([errors[ours][k] for k in seeds])
                b = np.array([errors[other][k] for k in seeds])
                found.append({"trajectory": trajectory, "ours": ours, "other": other,
                              "a": a, "b": b, "p": _paired_p(a, b)})
    return found


def _paired_p(a: np.ndarray, b: np.ndarray) -> float | None:
    """Two-sided paired t-test of the seeds' differences (None for one seed)."""
    if len(a) < 2:
        return None
    difference = a - b
    if np.all(difference == difference[0]):  # no spread: exact, unless it is no difference
        return 1.0 if difference[0] == 0.0 else 0.0
    from scipy.stats import ttest_1samp

    return float(ttest_1samp(difference, 0.0).pvalue)


def holm(p_values: list[float]) -> list[float]:
    """Holm's step-down adjustment of a family of p-values (same order as given)."""
    order = sorted(range(len(p_values)), key=p_values.__getitem__)
    adjusted, running = [0.0] * len(p_values), 0.0
    for rank, index in enumerate(order):
        running = max(running, min(1.0, (len(p_values) - rank) * p_values[index]))
        adjusted[index] = running
    return adjusted


def _per_path(comparisons: list[dict], family: int) -> list[str]:
    """The lines of ``comparisons`` (their ``p_holm`` adjusted over the report's ``family``):
    with several seeds, the mean difference and its (unadjusted) 95 % interval, and a verdict
    only where the Holm-adjusted p is below 0.05."""
    lines = []
    for c in comparisons:
        a, b, ours, other = c["a"], c["b"], c["ours"], c["other"]
        text = (f"- {c['trajectory']}: {ours} {a.mean():.3f} mm vs {other} {b.mean():.3f} mm "
                f"({a.mean() / b.mean():.2f} of it)")
        if len(a) > 1:
            diff = seed_interval(a - b)
            significant = c["p_holm"] < 0.05
            verdict = ("better" if significant and diff.mean < 0 else
                       "WORSE" if significant and diff.mean > 0 else "not told apart")
            text += (f", paired over {len(a)} seeds: difference {diff.mean:+.3f} "
                     f"[{diff.low:+.3f}, {diff.high:+.3f}] mm, Holm-adjusted p "
                     f"{_p_text(c['p_holm'])} (of {family}): {ours} is {verdict}")
        else:
            text += f": {ours} is {'better' if a.mean() < b.mean() else 'WORSE'}"
        lines.append(text)
    return lines + [""] if lines else []


def _p_text(p: float) -> str:
    return "< 1e-12" if p < 1e-12 else f"{p:.2g}"


def _welch(results: list["RunResult"], better: str, baseline: str) -> dict | None:
    """The paper's test on one run per path (seed 0): its samples are a run's cycles."""
    a = [r.errors for r in results if r.spec.controller == better and r.spec.seed == 0]
    b = [r.errors for r in results if r.spec.controller == baseline and r.spec.seed == 0]
    if not a or not b:
        return None
    test = welch_one_tailed(np.concatenate(a) * 1e3, np.concatenate(b) * 1e3)
    return {"better": better, "baseline": baseline, "t": test.t, "df": test.df,
            "p_value": test.p_value, "cohens_d": test.cohens_d, "text": str(test)}


def _paper_test(name: str, condition: tuple) -> str | None:
    load_g = int(condition[0])
    if name == "free-space":
        return paper.FREE_SPACE_TEST
    if name == "load-constant":
        return paper.LOAD_CONSTANT_TESTS.get(load_g)
    if name == "load-variable":
        return paper.LOAD_VARIABLE_TESTS.get(load_g)
    return None


def write_report(name: str, results: list["RunResult"], folder: Path,
                 pool: Executor | None = None) -> None:
    """``report.md``, ``report.json`` and the figures of one experiment into ``folder``; with a
    ``pool``, each condition's figures are drawn in one of its processes (matplotlib's text
    layout costs about a second a figure, and an experiment has up to fifteen)."""
    main = [r for r in results if not r.spec.reference]
    conditions: dict[tuple, list] = defaultdict(list)
    references: dict[tuple, list] = defaultdict(list)
    for result in main:
        conditions[_condition(result)].append(result)
    for result in results:
        if result.spec.reference:
            references[_condition(result)].append(result)
    md = _report_header(name, results, main)
    tests, figures = [], []
    # the report's paired comparisons are one family: Holm-adjusted together
    comparisons = {condition: _comparisons(runs) for condition, runs in conditions.items()}
    family = [c for found in comparisons.values() for c in found if c["p"] is not None]
    for c, adjusted in zip(family, holm([c["p"] for c in family])):
        c["p_holm"] = adjusted
    for index, (condition, runs) in enumerate(conditions.items()):
        md += [f"## {_condition_title(condition)}", ""] + _table(
            name, condition, runs, references.get(condition, [])) + [""]
        md += _per_path(comparisons[condition], len(family))
        md += _condition_tests(name, condition, runs, tests)
        md.append("")
        drawing = ([r for r in runs if r.spec.seed == 0], folder, f"{index}",
                   _condition_title(condition))
        figures.append(pool.submit(_figures, *drawing) if pool is not None
                       else _figures(*drawing))
    if name == "appendix-b":
        md += [f"Paper (Fig. 6): FERMSE of AFSMC, mean on two trajectories: tendon 1 "
               f"{paper.APPENDIX_B_FERMSE_N['tendon 1']} N, tendon 2 "
               f"{paper.APPENDIX_B_FERMSE_N['tendon 2']} N.", ""]
    figures = [f for drawn in figures for f in (drawn if pool is None else drawn.result())]
    md += NOTES + ["## Figures", ""] + [f"![{f}]({f})" for f in figures] + [""]
    (folder / "report.md").write_text("\n".join(md))
    report = {"experiment": name, "runs": [_run_entry(r) for r in results], "tests": tests,
              "figures": figures}
    (folder / "report.json").write_text(json.dumps(report, indent=2, allow_nan=False))


def _report_header(name: str, results: list["RunResult"], main: list["RunResult"]
                   ) -> list[str]:
    """The report's title and its first paragraph: the set-up, and the command that reruns it."""
    first = main[0].spec
    rate = main[0].rate_hz
    rate_text = (f"{rate:g} Hz (`--rate`; not the controller file's)" if first.rate is not None
                 else f"{rate:g} Hz (the controller file's)")
    options = "".join(f" --{key} {value:g}" for key, value in
                      (("cycles", first.cycles if first.cycles != CYCLES else None),
                       ("rate", first.rate)) if value is not None)
    seeds = len({r.spec.seed for r in main})
    if seeds > 1:
        options += f" --seeds {seeds}"
    reference_rate = next((r.rate_hz for r in results if r.spec.reference), None)
    if reference_rate is None:
        options += " --reference-rate 0"
    elif reference_rate != REFERENCE_RATE:
        options += f" --reference-rate {reference_rate:g}"
    if first.plant not in ("ideal", "rig"):  # run on another plant (tdcr experiment --plant)
        options += f" --plant {first.plant}"
    md = [f"# Experiment `{name}`", "",
          f"Robot set `{first.robot}`, simulated plant `{first.plant}`, {first.cycles} cycles per "
          f"path, control at {rate_text}, {seeds} seed{'s' if seeds > 1 else ''} (initial rule "
          "centres and sensor noise) per run; errors are those of the simulator's true tip (the "
          "tracker's noise is not counted as tracking error). Columns 'paper' are the paper's own "
          "numbers for the same row." + (
              "" if reference_rate is None else
              f" The column 'RMSE at {_rate_text(reference_rate)}' is every run again at "
              f"{reference_rate:g} Hz, the near-continuous reference beside the control rate's "
              "figure (`--reference-rate`).") + f" Rerun: `tdcr experiment {name}{options} --out DIR`.",
          ""]
    return md


def _condition_tests(name: str, condition: tuple, runs: list["RunResult"], tests: list[dict]
                     ) -> list[str]:
    """A condition's lines below its tables: the Welch tests (each also appended to
    ``tests``, for report.json), the runs without Eq. (12), and Table 7 for ``speeds``."""
    md: list[str] = []
    for better, baseline in [(b, o) for b in ADAPTIVE
                             for o in ("SMC", "RMRC", "SMC+Fuzzy_f", "SMC+Fuzzy_s")]:
        test = _welch(runs, better, baseline)
        if test is None:
            continue
        test["condition"] = _condition_title(condition)
        tests.append(test)
        reference = (_paper_test(name, condition) if (better, baseline) == ("AFSMC", "SMC")
                     else None)
        md.append(f"- One-tailed Welch t-test, {better} < {baseline} (error norms in mm, "
                  f"both trajectories): {test['text']}"
                  + (f"; paper: {reference}" if reference else ""))
    slack = [r for r in runs if r.spec.allocation != "antagonistic"]
    for r in slack:
        md.append(f"- {r.spec.trajectory}/{r.spec.controller} without Eq. (12): "
                  f"{r.slack_commands} push commands met with slack, RMSE "
                  f"{r.metrics['rmse_mm']:.3f} mm")
    if name == "speeds":
        md += ["", "Table 7: mean |M ddq_r + C dq_r| of AFSMC (N), ours vs paper:", ""]
        for r in runs:
            if r.spec.controller == "AFSMC" and r.spec.seed == 0:
                ref = paper.DYNAMIC_TERMS_N.get((r.spec.period, r.spec.trajectory))
                md.append(f"- {r.spec.trajectory}: {r.metrics['dynamic_term_N']:.3f} N "
                          f"(paper {_fmt(ref)} N)")
    return md


def _run_entry(result: "RunResult") -> dict:
    spec, m = result.spec, result.metrics
    return {"name": spec.name, "trajectory": spec.trajectory, "controller": spec.controller,
            "robot": spec.robot, "plant": spec.plant, "load_g": spec.load_g,
            "load_mode": spec.load_mode, "period_s": spec.period, "cycles": spec.cycles,
            "allocation": spec.allocation, "seed": spec.seed,
            "rate_hz": result.rate_hz, "reference": spec.reference,
            "rmse_mm": m["rmse_mm"], "sd_mm": m["sd_mm"], "se_mm": m["se_mm"],
            "rmse_rel_pct": m["rmse_rel_pct"], "sd_rel_pct": m["sd_rel_pct"],
            "fermse_N": m["fermse_N"], "dynamic_term_N": m["dynamic_term_N"],
            "min_tension_N": m["min_tension_N"], "max_tension_N": m["max_tension_N"],
            "rmse_tracker_mm": None if np.isnan(m["rmse_tracker_mm"]) else m["rmse_tracker_mm"],
            "slack_commands": result.slack_commands, "run_log": f"runs/{spec.name}.csv"}


def _figures(runs: list["RunResult"], folder: Path, tag: str, title: str) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trajectories = sorted({r.spec.trajectory for r in runs})
    names = []

    def save(fig, stem: str) -> None:
        fig.suptitle(f"{stem.replace('_', ' ')}: {title}", fontsize=9)
        _place(fig)
        path = f"{stem}_{tag}.png"
        fig.savefig(folder / path, dpi=110)
        plt.close(fig)
        names.append(path)

    fig, axes = plt.subplots(1, len(trajectories), figsize=(5 * len(trajectories), 4.6),
                             squeeze=False)
    for ax, trajectory in zip(axes[0], trajectories):
        selected = [r for r in runs if r.spec.trajectory == trajectory]
        # a wide grey line under the runs, not a dashed one: the second cycle's dashes,
        # drawn over the first's, filled its gaps wherever a lap's length in pixels happened
        # not to be a whole number of dashes (and the line looked solid black)
        ax.plot(selected[0].log.tip_desired[:, 0] * 1e3, selected[0].log.tip_desired[:, 1] * 1e3,
                color="0.6", lw=2.4, label="desired", zorder=1.5)
        for r in selected:
            ax.plot(r.log.true_tip[:, 0] * 1e3, r.log.true_tip[:, 1] * 1e3, lw=0.9,
                    label=r.spec.controller)
        ax.set(title=trajectory, xlabel="x (mm)", ylabel="y (mm)", aspect="equal")
        ax.legend(fontsize=7)
    save(fig, "trajectories")

    fig, axes = plt.subplots(len(trajectories), 1, figsize=(9, 2.8 * len(trajectories)),
                             squeeze=False)
    for ax, trajectory in zip(axes[:, 0], trajectories):
        for r in (r for r in runs if r.spec.trajectory == trajectory):
            ax.plot(r.log.t, r.errors * 1e3, lw=0.8, label=r.spec.controller)
        ax.set(title=trajectory, xlabel="t (s)", ylabel="|p - p_d| (mm)")
        ax.legend(fontsize=7)
    save(fig, "errors")

    adaptive = [r for r in runs if r.spec.controller in ADAPTIVE]
    if adaptive:
        fig, axes = plt.subplots(len(adaptive), 3, figsize=(14, 2.8 * len(adaptive)),
                                 squeeze=False)
        for row, r in zip(axes, adaptive):
            for i in range(4):
                row[0].plot(r.log.t, r.log.tensions[:, i], lw=0.8, label=f"T{i + 1}")
            row[0].set(title=f"{r.spec.trajectory}, {r.spec.controller}: tensions",
                       xlabel="t (s)", ylabel="N")
            row[0].legend(fontsize=7)
            for k in range(2):
                row[1].plot(r.log.t, r.log.true_friction[:, k], lw=0.8, color=f"C{k}",
                            label=f"true friction, pair {k + 1}")
                row[1].plot(r.log.t, r.log.f_hat[:, k], "--", lw=0.8, color=f"C{k}",
                            label=f"f_hat {k + 1}")
                row[2].plot(r.log.t, r.log.switching[:, k], lw=0.8, label=f"W_hat {k + 1}")
            row[1].set(title="friction: estimate vs true (Fig. 6)", xlabel="t (s)", ylabel="N")
            row[2].set(title="fuzzy switching terms", xlabel="t (s)", ylabel="N")
            row[1].legend(fontsize=6)
            row[2].legend(fontsize=7)
        save(fig, "afsmc_terms")
    return names


# Margins and gaps of a figure's grid of axes, in inches: room for the suptitle, an axes'
# title, its tick labels and axis labels. Fixed rather than fig.tight_layout(), which measured
# every text of the figure once more before the drawing did (a third of a figure's time).
MARGIN_IN = {"left": 0.75, "right": 0.2, "bottom": 0.5, "top": 0.7}
GAP_IN = {"wspace": 0.8, "hspace": 0.8}


def _place(fig) -> None:
    width, height = fig.get_size_inches()
    rows, cols = fig.axes[0].get_subplotspec().get_gridspec().get_geometry()
    axes_w = (width - MARGIN_IN["left"] - MARGIN_IN["right"] - (cols - 1) * GAP_IN["wspace"]) / cols
    axes_h = (height - MARGIN_IN["top"] - MARGIN_IN["bottom"] - (rows - 1) * GAP_IN["hspace"]) / rows
    fig.subplots_adjust(left=MARGIN_IN["left"] / width, right=1 - MARGIN_IN["right"] / width,
                        bottom=MARGIN_IN["bottom"] / height, top=1 - MARGIN_IN["top"] / height,
                        wspace=GAP_IN["wspace"] / axes_w, hspace=GAP_IN["hspace"] / axes_h)
