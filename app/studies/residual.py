"""``tdcr residual RUN.csv [RUN2.csv ...] --out DIR``: residuals of the declared model, their
diagnosis, the attribution to an effect of the catalogue, the corrected model file, and the error
before and after on held-out data (``control_core/residuals``; method and limits in
``docs/residual-analysis.md``)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Callable, Sequence

import msgspec
import numpy as np

from app.records.header import HeaderError, config_params, simulated_plant
from app.records.runlog import RecordedRun, read_run
from control_core.effects import EFFECTS, Signals
from control_core.residuals.attribution import (Attribution, RunData, _blocks, attribute,
                                               channel_residual)
from control_core.residuals.declared import check_declared_loads
from control_core.residuals.diagnostics import whiteness_report
from control_core.residuals.greedy import Search, greedy_search
from control_core.residuals.model_residuals import declared_friction, free_run
from control_core.residuals.remainder import remainder
from control_core.robot import CONSTANTS, Robot
from control_core.robot import load_robot as load_robot_file

MIN_ROWS = 120  # 2 s at 60 Hz: shorter runs cannot be cut into held-out blocks
FOLDS = 5  # held-out blocks of one run (attribute's and greedy_search's default)


def _run_data(run: RecordedRun) -> RunData:
    return RunData(t=run.t, q=run.q, tensions=run.tensions, tip=run.tip, command=run.command,
                   robot=run.robot, dq=run.dq, loads=declared_loads(run)[0])


def declared_loads(run: RecordedRun) -> tuple[tuple[tuple[float, float], ...], list[str]]:
    """The tip loads an operator switched, as the run's sidecar records them
    (``switched_load_at_start``, ``load_changes``: grams and mode, t on the log's clock): a
    recorded switch is declared, not an undeclared effect. Returns the (from t, kg) schedule
    (() when no load was ever on) and notes for what cannot be declared: a ``pulley`` load's
    string pulls toward a pulley whose position the sidecar does not hold, so from such a
    switch on the schedule carries no load and the report says so."""
    sidecar, notes = run.sidecar, []
    at_start = sidecar.get("switched_load_at_start")
    changes = [(float(run.t[0]), at_start or {"grams": 0.0, "mode": "constant"})]
    for change in sidecar.get("load_changes") or []:
        changes.append((float(change["t"]), change))
    schedule = []
    for t, load in sorted(changes, key=lambda c: c[0]):
        grams, mode = float(load.get("grams", 0.0)), load.get("mode", "constant")
        if mode != "constant" and grams > 0.0:
            notes.append(f"{run.path.name}: a {grams:g} g {mode} load from t = {t:.2f} s is "
                         "not declared (the sidecar has no pulley position): the analysis "
                         "sees it as an undeclared effect")
            grams = 0.0
        schedule.append((t, grams * 1e-3))
    if all(mass == 0.0 for _, mass in schedule):
        return (), notes
    return tuple(schedule), notes


def _rmse(values: np.ndarray) -> float:
    squared = np.sum(values ** 2, axis=1)
    squared = squared[np.isfinite(squared)]
    return float(math.sqrt(squared.mean())) if squared.size else math.nan


def _block_bootstrap_ci(values: np.ndarray, *, block: int = 60, draws: int = 400,
                        seed: int = 0) -> tuple[float, float]:
    """95 % interval of the RMSE of ``values`` (n, 2) by a moving-block bootstrap (blocks of
    ``block`` rows keep the residual's autocorrelation)."""
    squared = np.sum(values ** 2, axis=1)
    squared = squared[np.isfinite(squared)]
    n = squared.size
    if n < 2 * block:
        return (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    starts = rng.integers(0, n - block + 1, size=(draws, math.ceil(n / block)))
    samples = np.array([np.sqrt(np.concatenate([squared[s:s + block] for s in row])[:n].mean())
                        for row in starts])
    return float(np.percentile(samples, 2.5)), float(np.percentile(samples, 97.5))


def _free_run_error(robot: Robot, run: RunData) -> np.ndarray:
    simulated = free_run(robot, run.t, run.tensions, run.q[0], delay=robot.terms.tension_delay)
    return run.tip - simulated.tip


def _residuals(search: Search | None, runs: Sequence[RunData]) -> dict[str, list[np.ndarray]]:
    """Per run, the residuals of the declared model (``search`` None) or, held out, of the
    corrected one (every effect found): every row from the model fitted without that row's
    block."""
    kinds = {"kinematic": lambda r, d: channel_residual(r, d, "kinematic"),
             "force": lambda r, d: channel_residual(r, d, "force"),
             "free": _free_run_error,
             "window": lambda r, d: channel_residual(r, d, "free")}
    if search is None:
        return {k: [f(d.robot, d) for d in runs] for k, f in kinds.items()}
    return {k: search.held_out(runs, f) for k, f in kinds.items()}


def _stacked(residuals: dict[str, list[np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.vstack(v) for k, v in residuals.items()}


def _metrics(residuals: dict[str, np.ndarray]) -> dict[str, dict]:
    """Tip, force and free-run RMSE with their block-bootstrap intervals."""
    kinematic, force, free = residuals["kinematic"], residuals["force"], residuals["free"]
    out = {}
    for key, values, scale in (("tip_rmse_mm", kinematic, 1e3), ("force_rmse_N", force, 1.0),
                               ("sim_rmse_mm", free, 1e3),
                               ("window_sim_rmse_mm", residuals["window"], 1e3)):
        lo, hi = _block_bootstrap_ci(values)
        out[key] = {"value": _rmse(values) * scale, "ci95": [lo * scale, hi * scale]}
    return out


def write_model_file(robot: Robot, path: Path, *,
                     limits_from: str = "the library defaults; edit them") -> None:
    """The corrected model as a robot TOML file that ``load_robot`` (controller, simulator)
    reads: the declared robot plus the found effect in ``[model_effects]``."""
    lines = ["# Corrected model written by `tdcr residual`: the run's declared model plus the",
             f"# effect the residual analysis found. Limits: {limits_from}.",
             "[robot]", f'name = "{robot.name}-corrected"',
             'source = "tdcr residual"']
    for key in CONSTANTS:
        lines.append(f"{key} = {getattr(robot, key)!r}")
    lines.append(f"gravity = [{', '.join(repr(float(g)) for g in robot.gravity)}]")
    limits = robot.limits
    lines += ["", "[limits]", f"stroke = {limits.stroke!r}", f"bend = {limits.bend!r}",
              f"tension_max = {limits.tension_max!r}", f"pretension = {limits.pretension!r}"]
    if robot.friction is not None:
        f = robot.friction
        lines += ["", "[friction]", f'model = "{f.model}"', f"mu = {f.mu!r}",
                  f"sigma = {f.sigma!r}", f"alpha = {f.alpha!r}"]
    effects = robot.effects.nonzero()
    if effects:
        lines += ["", "[model_effects]"]
        lines += [f"{key} = {int(value) if key.endswith('_pair') else float(value)!r}"
                  for key, value in effects.items()]
    path.write_text("\n".join(lines) + "\n")


def _bundled_limits(run: RecordedRun):
    """The limits of the bundled robot the run names, if its declared model is that robot's."""
    from control_core import load_robot
    from control_core.config import bundled_name

    name = run.sidecar.get("name")
    if not isinstance(name, str) or bundled_name(name, "robots") is None:
        return None
    bundled = load_robot(name)
    if any(getattr(bundled, key) != getattr(run.robot, key)
           for key in CONSTANTS):
        return None
    return bundled.limits


def _diagnostics(residuals: dict[str, np.ndarray], runs: Sequence[RunData]) -> dict[str, dict]:
    out = {}
    for channel in ("kinematic", "force"):
        residual = residuals[channel]
        q = np.vstack([d.q for d in runs])
        inputs = {"q1": q[:, 0], "q2": q[:, 1]}
        for k in range(2):
            column = residual[:, k]
            if np.count_nonzero(np.isfinite(column)) < 80:
                continue
            report = whiteness_report(column, inputs, max_lag=10)
            out[f"{channel}_{k + 1}"] = {
                "ljung_box_p": report.ljung_box.p_value, "white": report.white,
                "explained_by_noise": report.explained_by_noise, "summary": report.summary()}
    return out


def check_retrack_header(run: RecordedRun) -> None:
    """What ``retrack`` needs of a run: a header that says how it was set up, on a simulated
    plant (checked before an analysis, not after)."""
    try:
        config = run.header.config
    except (HeaderError, ValueError) as error:
        raise ValueError(f"--retrack needs the run's header: {error}") from None
    if config.plant is None:
        raise ValueError(f"{run.path.with_suffix('.json')}: --retrack reruns a run on a "
                         f"simulated plant; this one ran on the {config.driver}")


def retrack(run: RecordedRun, corrected: Robot) -> dict:
    """Rerun the run's trajectory in the simulator with the found effect present (the simulated
    arm is the corrected model), once with the declared model in the controller and once with
    the corrected one (through ``control_core.corrections`` for a drive or sensor effect); the
    tracking RMSE (true tip, mm) of both, their relative cut, and the RMSE of the declared arm
    without the effect (``clean_rmse_mm``: what no correction of this effect can beat).

    A run on a plant the catalogue does not describe (MuJoCo's) is rerun on that plant itself:
    its arm is what it is, the model in the controller is declared or corrected, and there is
    no arm without the effect (``clean_rmse_mm`` None). ``in_controller`` says whether the
    correction enters the controller at all (False: the two reruns are the same run)."""
    from app.loop.headless import run_closed_loop
    from control_core import load_trajectory, make_controller
    from control_core.corrections import needs_correction_layer
    from control_core.metrics import rmse
    from drivers.mujoco import MujocoSpec
    from drivers.plants import make_driver
    from drivers.simulator import Simulator

    check_retrack_header(run)
    config, request = run.header.config, run.header.request
    params = config_params(config)  # as it ran: its rate, leakage and outer integral
    declared = run.robot.replace(limits=corrected.limits)
    trajectory = load_trajectory(request.trajectory, declared, period=request.period_s,
                                 cycles=request.cycles, smooth=request.smooth)
    # the arm is the corrected model, which carries what the analysis found (a load among
    # them): the world's own load from the start would count twice
    spec = simulated_plant(config, msgspec.structs.replace(request, load_g=0.0), declared)
    own_plant = isinstance(spec, MujocoSpec)

    def plant_for(arm: Robot):
        return (make_driver(run.robot, spec, params.rate) if own_plant
                else Simulator(arm, spec, rate=params.rate))

    layer = needs_correction_layer(corrected.effects)
    result = {"clean_rmse_mm": None} if own_plant else {}
    # declared / corrected: the arm with the effect, each model in the controller (the
    # corrected one with the correction layer for the drive and sensor effects); clean: the
    # declared arm and model, the error the trajectory has without the effect (a floor)
    runs = (("declared", declared, corrected), ("corrected", corrected, corrected),
            ("clean", declared, declared))[:2 if own_plant else 3]
    controllers = {label: make_controller(request.controller, model, params)
                   for label, model, _ in runs}
    # whether the correction enters the controller at all: a friction level, say, does not
    # where the controller learns friction (Fuzzy_f) and holds no friction model
    result["in_controller"] = layer or not _same_constants(controllers["declared"],
                                                           controllers["corrected"])
    for label, model, arm in runs:
        controller = controllers[label]  # (the corrected model's with its correction layer)
        log = run_closed_loop(model, controller, trajectory, plant_for(arm), seed=request.seed)
        result[f"{label}_rmse_mm"] = rmse(log.true_tip, log.tip_desired) * 1e3
    result["cut"] = 1.0 - result["corrected_rmse_mm"] / result["declared_rmse_mm"]
    result["correction_layer"] = layer
    return result


def _same_constants(a: object, b: object) -> bool:
    """Whether two controllers compute with the same constants: those of their compiled cycle
    (``law_arguments``, and the outer loop's), every array equal. A controller the compiled
    cycle does not model is taken to differ (the question is then not answered here)."""
    from app.loop.compiled_loop import controller_supported, outer_arguments
    from control_core.controllers import RMRC

    if controller_supported(a) is not None or controller_supported(b) is not None:
        return False

    def constants(controller: object) -> tuple:
        return (controller.law_arguments,
                () if type(controller) is RMRC else outer_arguments(controller))

    def equal(x: object, y: object) -> bool:
        if isinstance(x, tuple) or isinstance(y, tuple):
            return (isinstance(x, tuple) and isinstance(y, tuple) and len(x) == len(y)
                    and all(map(equal, x, y)))
        return np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)

    return equal(constants(a), constants(b))


def analyse(paths: Sequence[Path], out: Path, *, alpha: float = 0.05,
            retrack_runs: bool = False,
            progress: Callable[[str], None] | None = None) -> dict:
    """Run the whole analysis and write ``out/report.json``, ``report.md``, the model file and
    the plots; returns the report. ``progress`` (the CLI's: a line on stderr) is told each
    stage as it starts."""
    say = progress or (lambda message: None)
    say(f"reading {len(paths)} run(s)")
    recorded = [read_run(Path(p), min_rows=MIN_ROWS) for p in paths]
    if retrack_runs:
        check_retrack_header(recorded[0])
    runs = [_run_data(r) for r in recorded]
    out.mkdir(parents=True, exist_ok=True)
    attribution = attribute(runs, alpha=alpha, progress=say)
    search = greedy_search(runs, attribution, alpha=alpha, progress=say)
    say("the residuals before and after, held out, and what is left")
    per_run_after = _residuals(search, runs)
    before, after = _stacked(_residuals(None, runs)), _stacked(per_run_after)
    before_metrics, after_metrics = _metrics(before), _metrics(after)
    complete, remainders = remainder(runs, _blocks(runs, FOLDS), per_run_after, alpha=alpha)
    if any(run.loads for run in runs):
        say("the declared loads, measured back")
    report = {
        "cut_short": [r.cut_short for r in recorded if r.cut_short]
        + [note for r in recorded for note in declared_loads(r)[1]],
        "declared_loads": [[{"from_s": t, "mass_kg": m} for t, m in d.loads] for d in runs],
        "declared_checks": [check.as_dict() for check in check_declared_loads(runs)],
        **_answer(attribution, search),
        "before": {k: v["value"] for k, v in before_metrics.items()},
        "after": {k: v["value"] for k, v in after_metrics.items()},
        **_candidates(attribution, search),
        "dependence": attribution.dependence,
        "complete": complete,
        "remainder": {channel: r.as_dict() for channel, r in remainders.items()},
        "ambiguous": list(attribution.ambiguous),
        "rejected": None if attribution.rejected is None else {
            "effect": attribution.rejected.effect,
            "parameters": attribution.rejected.parameters,
            "score": attribution.rejected.score},
        "worse": attribution.worse,
        "alpha": alpha,
        "runs": [str(p) for p in paths],
    }
    report["not_named"] = _not_named(report)
    report["per_run"] = _per_run(runs, per_run_after, paths, alpha) if len(runs) > 1 else []
    # the pooled test predicts each run from the others' state model, which a remainder
    # particular to a path does not transfer by: structure left in any run is structure left
    report["complete"] = complete and all(r["complete"] for r in report["per_run"])
    report["before_ci95"] = {k: v["ci95"] for k, v in before_metrics.items()}
    report["after_ci95"] = {k: v["ci95"] for k, v in after_metrics.items()}
    report["diagnostics_before"] = _diagnostics(before, runs)
    report["diagnostics_after"] = _diagnostics(after, runs)
    if search is not None:
        _write_model(search.robots[0], recorded[0], out / "model.toml")
        report["model_file"] = "model.toml"
    if retrack_runs:
        if search is None:
            report["retrack"] = None  # nothing to correct
        else:
            corrected = load_robot_file(out / "model.toml")
            say("retrack: rerunning the trajectory with the declared and the corrected model")
            report["retrack"] = retrack(recorded[0], corrected)
    (out / "report.json").write_text(json.dumps(_finite(report), indent=2, allow_nan=False))
    (out / "report.md").write_text(_markdown(report))
    _plot(attribution, runs, out)
    return report


def _answer(attribution: Attribution, search: Search | None) -> dict:
    """The report's answer: the effects the search found, in order, with their parameters."""
    # the first effect's interval is the single-effect fit's (the jackknife over the blocks);
    # a later step's parameters come from the joint refit
    first = None if search is None else next(
        (c for c in attribution.candidates if c.effect == search.steps[0].effect), None)
    return {
        "effect": attribution.effect if search is None else search.steps[0].effect,
        "effects": [] if search is None else list(search.effects),
        "steps": [] if search is None else [
            {"effect": s.effect, "channel": s.channel, "parameters": s.parameters,
             "held_out_gain": s.score, "p_value": s.p_value} for s in search.steps],
        "stopped": None if search is None else search.stopped,
        "significant": search is not None,
        "parameters": {} if search is None else {
            k: v for s in search.steps for k, v in
            (s.parameters.items() if len(search.steps) == 1 else
             {f"{s.effect}.{key}": value for key, value in s.parameters.items()}.items())},
        "parameter_ci95": {} if first is None or len(search.steps) > 1 else {
            k: list(v) for k, v in first.interval.items()},
    }


def _write_model(model: Robot, run: RecordedRun, path: Path) -> None:
    """The corrected model file, with the limits of the bundled robot the run names where its
    declared model is that robot's (a run log declares no limits: CONVENTIONS.md)."""
    limits = _bundled_limits(run)
    if limits is None:
        write_model_file(model, path)
    else:
        write_model_file(model.replace(limits=limits), path,
                         limits_from=f"those of the bundled robot {run.sidecar['name']!r}, "
                                     "the run's")


def _candidates(attribution: Attribution, search: Search | None) -> dict:
    """The report's candidates (with the check of what each name says, where one ran), the
    named effects' checks, and those that failed."""
    return {
        "candidates": [{"effect": c.effect, "channel": c.channel, "score": c.score,
                        "p_value": c.p_value, "significant": c.significant,
                        "large_enough": c.large_enough, "pinned": c.pinned,
                        "qualifies": c.qualifies, "parameters": c.parameters,
                        "definition": None if c.definition is None else c.definition.as_dict()}
                       for c in attribution.candidates],
        "definitions": {} if search is None else {
            s.effect: s.definition.as_dict() for s in search.steps if s.definition is not None},
        "undefined": [c.definition.as_dict() for c in attribution.undefined] + (
            [] if search is None or search.undefined is None else [search.undefined.as_dict()]),
    }


def _per_run(runs: Sequence[RunData], after: dict[str, list[np.ndarray]],
             paths: Sequence[Path], alpha: float) -> list[dict]:
    """With several runs, each run's remainder on its own: its rows come from the effects
    fitted on the other runs (the blocks are whole runs), so this says whether what was found
    holds on a run it was not fitted on."""
    out = []
    for i, (run, path) in enumerate(zip(runs, paths)):
        complete, channels = remainder([run], _blocks([run], FOLDS),
                                       {c: [after[c][i]] for c in ("kinematic", "force")},
                                       alpha=alpha)
        out.append({"run": str(path), "complete": complete,
                    "remainder": {c: r.as_dict() for c, r in channels.items()}})
    return out


def _per_run_lines(report: dict) -> list[str]:
    if not report.get("per_run"):
        return []
    lines = ["Per run, each held out (its rows from the effects fitted on the other runs): the "
             "share of the declared model's residual removed, and whether a structured "
             "remainder is left.", "", "| run | kinematic removed | structured | force removed "
             "| structured | complete |", "|---|---|---|---|---|---|"]
    for r in report["per_run"]:
        k, f = r["remainder"]["kinematic"], r["remainder"]["force"]
        lines.append(f"| {r['run']} | {_pct(k['removed'])} | {k['structured']} | "
                     f"{_pct(f['removed'])} | {f['structured']} | {r['complete']} |")
    return lines + [""]


def _not_named(report: dict) -> list[dict]:
    """Each candidate that qualified on the declared model but is not in the answer, and why
    (its definition failed, a rival as good, the pay-off rule, or the search's step)."""
    failed = {d["effect"]: d["says"] for d in report["undefined"]}
    out = []
    for c in report["candidates"]:
        qualified = c["qualifies"] or c["effect"] in failed
        if not qualified or c["effect"] in report["effects"]:
            continue
        if c["effect"] in failed:
            why = f"its fit is not what its name says: {failed[c['effect']]}"
        elif c["effect"] in report["ambiguous"]:
            why = ("another qualifying candidate fits the held-out data as well (the data do "
                   "not tell them apart)")
        elif report["rejected"] and report["rejected"]["effect"] == c["effect"]:
            why = "its correction makes another channel significantly worse (the pay-off rule)"
        elif report["effects"]:
            why = (f"with {' + '.join(report['effects'])} in the model it no longer qualifies "
                   f"(search stopped: {report['stopped']})")
        else:
            why = "the search named nothing"
        out.append({"effect": c["effect"], "why": why})
    return out


def _finite(value):
    """JSON has no inf/NaN: write them as null."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _fitted(candidate: dict) -> str:
    """A candidate's fit as the report says it: only a significant fit is a measurement (a
    clean run's delay fit is the centre of the log's lowest step, not a delay), and an infinite
    value is said in words."""
    if not candidate["significant"]:
        return "none measured (not significant)"
    return ", ".join(f"{key} " + ("infinite (none)" if isinstance(value, float)
                                  and math.isinf(value) else f"{value:.4g}")
                     for key, value in candidate["parameters"].items()) or "-"


def _p(value: float) -> str:
    """A p value as the report says it (a double's tail underflows to 0)."""
    return "< 1e-300" if value <= 1e-300 else f"= {value:.2g}"


def _pct(value: float) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.0%}"


def _found(report: dict) -> list[str]:
    """The summary's first two sentences: what was found, and how sure."""
    if report["effects"]:
        named = "; ".join(f"`{s['effect']}` ({_params(s)})" for s in report["steps"])
        sure = "; ".join(f"{s['effect']} cuts the held-out mean square of its {s['channel']} "
                         f"channel by {_pct(s['held_out_gain'])} (p {_p(s['p_value'])})"
                         for s in report["steps"])
        order = "in order, " if len(report["steps"]) > 1 else ""
        return [f"**Found** ({order}by the greedy search): {named}.", "",
                f"**How sure**: {sure}; each was chosen on held-out blocks, makes no other "
                "channel significantly worse, and (an offset, a delay, a payload, a friction "
                "scale) its fit is what its name says on parts of the run it was not fitted "
                "on."]
    best = max(report["candidates"], key=lambda c: c["score"], default=None)
    best_said = ("" if best is None else f" (the best candidate, {best['effect']}, cuts its "
                 f"channel's held-out mean square by {_pct(best['score'])}, p "
                 f"{_p(best['p_value'])})")
    if report["effect"] == "none":
        return ["**Found**: no undeclared effect: the declared model explains the runs as far "
                "as these tests see.", "",
                f"**How sure**: no candidate of the catalogue qualifies{best_said}, and no "
                "generic model of the state predicts the residual on held-out blocks."]
    return ["**Found**: `unexplained`: the residual is not noise, and no effect of the "
            "catalogue explains it.", "",
            f"**How sure**: no candidate is named{best_said}; the reasons are under \"Why\" "
            "below."]


def _left(report: dict) -> list[str]:
    """The summary's last sentences: what each channel keeps, and whether that is noise."""
    lines = []
    for channel, r in report["remainder"].items():
        if not r["has_skill"]:
            lines.append(f"- {channel}: not judged (no tracker samples, or a force the "
                         "declared model does not predict better than zero)")
            continue
        removed = (f"the named effects remove {_pct(r['removed'])} of the declared model's "
                   f"held-out {channel} residual ({r['declared_rms']:.3g} -> "
                   f"{r['remainder_rms']:.3g} {r['unit']} RMS)" if report["effects"] else
                   f"{channel} residual {r['declared_rms']:.3g} {r['unit']} RMS")
        if r["structured"]:
            scores = r["follows_scores"]
            top = ([k for k, v in scores.items() if v >= scores[r["follows"]] - 0.05]
                   if r["follows"] else [])
            follows = (f" that follows the {', the '.join(top)} (each alone predicts "
                       f"{', '.join(_pct(scores[k]) for k in top)} of it held out)" if top
                       else "")
            lines.append(f"- {channel}: {removed}; a structured remainder{follows} is left "
                         f"(a generic model of the state predicts {_pct(r['score'])} of it on "
                         f"held-out blocks, p {_p(r['p_value'])}): no catalogue term fits it")
        else:
            lines.append(f"- {channel}: {removed}; what is left passes as noise (a generic "
                         f"model of the state predicts {_pct(max(r['score'], 0.0))} of it "
                         "held out)")
    verdict = ("**Complete**: every channel's remainder passes as noise"
               + (", in every run" if report.get("per_run") else "") + "." if report["complete"]
               else "**Not complete**: structure is left that the answer does not explain"
               + (" (in the runs the table below marks)" if report.get("per_run") else "")
               + ".")
    return [verdict, "", *lines]


def _summary(report: dict) -> list[str]:
    """Plain words first: what was found, how sure, what it changes, what is left, and why a
    candidate that qualified is not in the answer."""
    before, after = report["before"], report["after"]
    if report["effects"]:
        changes = (f"**What it changes**: with the found model (`model.toml`) the held-out tip "
                   f"error goes {_num(before['tip_rmse_mm'])} -> {_num(after['tip_rmse_mm'])} "
                   f"mm RMS and the force error {_num(before['force_rmse_N'])} -> "
                   f"{_num(after['force_rmse_N'])} N.")
    else:
        changes = "**What it changes**: nothing; no model file is written."
    lines = ["## Summary", "", *_found(report), "", *_measured_back(report), changes, "",
             "**What is left**:", "", *_left(report), "", *_per_run_lines(report)]
    if report["not_named"]:
        lines += ["**Qualified, but not in the answer**:", ""]
        lines += [f"- `{n['effect']}`: {n['why']}" for n in report["not_named"]]
        lines.append("")
    return lines + ["## Details", ""]


def _measured_back(report: dict) -> list[str]:
    """The declared loads against what the data say they weighed (``declared.py``)."""
    lines = []
    for check in report.get("declared_checks", []):
        run = f" of run {check['run'] + 1}" if len(report["runs"]) > 1 else ""
        said = (f"- `tip_payload`{run}, declared ({check['declared_kg'] * 1e3:g} g switched on "
                f"at t = {check['from_s']:.2f} s, until {check['to_s']:.2f} s): ")
        if check["fitted_kg"] is None:
            lines.append(said + "too short to measure back")
            continue
        lo, hi = (1e3 * v for v in check["ci95_kg"])
        lines.append(said + f"the data give {check['fitted_kg'] * 1e3:.1f} g [{lo:.1f}, "
                     f"{hi:.1f}]: " + ("**confirmed**" if check["verdict"] == "confirmed" else
                                       "**differs** from the declared load"))
    return ["**Declared loads, measured back** (each fitted without it):", "", *lines, ""
            ] if lines else []


def _loads(report: dict) -> list[str]:
    return [f"Declared tip loads of run {k + 1} (its sidecar's load switches): "
            + ", ".join(f"{load['mass_kg'] * 1e3:g} g from t = {load['from_s']:.2f} s"
                        for load in loads) + "."
            for k, loads in enumerate(report.get("declared_loads", [])) if loads]


def _markdown(report: dict) -> str:
    """report.md of ``report`` (``analyse``'s): the verdict and why, then its evidence."""
    lines = ["# Residual analysis", "",
             f"Runs: {', '.join(report['runs'])}", "", *_summary(report)]
    lines += [f"Note: {note}" for note in report.get("cut_short", [])] + _loads(report)
    lines += ["" if report.get("cut_short") else None,
              f"**Effect: `{report['effect']}`** (significant: {report['significant']})", ""]
    lines = [line for line in lines if line is not None]
    if report["effect"] == "unexplained":
        lines += _why_unexplained(report)
    lines += _step_lines(report) + _fit_lines(report) + _candidate_lines(report)
    lines += _diagnostic_lines(report) + _retrack_lines(report)
    lines += ["", "![residual against its regressor](residual.png)", ""]
    return "\n".join(lines)


def _why_unexplained(report: dict) -> list[str]:
    """Why no effect of the catalogue was added: each reason the attribution found."""
    found = report["dependence"]
    why = [f"the {channel} residual is structured (its held-out prediction from the "
           "inputs is significant)" for channel in ("kinematic", "force") if found[channel]]
    if found["pinned_candidate"]:
        why.append("a significant candidate fits only at a bound of its physical range")
    if report.get("worse"):
        rejected = report["rejected"]
        said = ", ".join(f"{w['channel']} (held-out MSE {w['mse_before']:.4g} -> "
                         f"{w['mse_after']:.4g}, p = {w['p_value']:.2g}"
                         + (f", {w['ran_away']} rows ran away" if w["ran_away"] else "")
                         + ")" for w in report["worse"])
        why.append(f"the best candidate, {rejected['effect']} ({_params(rejected)}), cuts "
                   f"its own channel's held-out MSE by {rejected['score']:.0%} but makes "
                   f"other channels significantly worse: {said}")
    for failed in report.get("undefined", []):
        why.append(f"{failed['effect']} qualifies, but its fit is not what its name says "
                   f"({failed['test']}): {failed['says']}")
    if report.get("ambiguous"):
        first, second = report["ambiguous"]
        why.append(f"{first} and {second} both qualify and the held-out data does not tell "
                   f"them apart ({first} is not significantly better)")
    return [f"Why: {'; '.join(why)}. No effect of the catalogue was added (candidates "
            "below). docs/residual-analysis.md says when this is the right answer.", ""]


def _step_lines(report: dict) -> list[str]:
    """The greedy search's steps, where it took more than one."""
    lines: list[str] = []
    if len(report.get("steps", [])) > 1:
        lines += ["Effects found, in order (greedy search with a joint refit; gain = held-out cut "
                  "of the step's channel MSE against the model of the steps before it):", "",
                  "| step | effect | channel | held-out gain | p | parameters |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {k + 1} | {step['effect']} | {step['channel']} | "
                  f"{step['held_out_gain']:.3f} | {step['p_value']:.2e} | "
                  f"{_params(step)} |" for k, step in enumerate(report["steps"])]
        lines += ["", f"Search stopped: {report['stopped']}.", ""]
    return lines


def _fit_lines(report: dict) -> list[str]:
    """The fitted parameters with their intervals, and the held-out errors before and after."""
    lines: list[str] = []
    for key, value in report["parameters"].items():
        ci = report["parameter_ci95"].get(key)
        lines.append(f"- {key} = {value:.6g}" + (f" (95 % interval {ci[0]:.6g} .. {ci[1]:.6g})"
                                                 if ci and None not in ci else ""))
    lines += ["", "| error (held out) | before | after |", "|---|---|---|"]
    for key in ("tip_rmse_mm", "force_rmse_N", "sim_rmse_mm", "window_sim_rmse_mm"):
        b, a = report["before"][key], report["after"][key]
        bc, ac = report["before_ci95"][key], report["after_ci95"][key]
        lines.append(f"| {key} | {_num(b)} [{_num(bc[0])}, {_num(bc[1])}] | "
                     f"{_num(a)} [{_num(ac[0])}, {_num(ac[1])}] |")
    return lines


def _candidate_lines(report: dict) -> list[str]:
    """The table of every candidate of the catalogue, with what decides whether it qualifies."""
    lines = ["", "Candidates: score = held-out cut of the channel's MSE; p = one-sided "
             "Diebold-Mariano with a HAC variance; significant = p below alpha / "
             f"{len(report['candidates'])}; qualifies = "
             "significant, score >= 0.3, larger than the effect's smallest size and not pinned "
             "at a bound of its range.", "",
             "| candidate | channel | score | p | significant | large enough | pinned | "
             "what its name says | qualifies | parameters |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for c in report["candidates"]:
        definition = c.get("definition")
        said = ("not checked" if definition is None else
                "holds" if definition["holds"] else "fails")
        lines.append(f"| {c['effect']} | {c['channel']} | {c['score']:.3f} | {c['p_value']:.2e} | "
                     f"{c['significant']} | {c['large_enough']} | {c['pinned']} | {said} | "
                     f"{c['qualifies']} | {_fitted(c)} |")
    return lines


def _diagnostic_lines(report: dict) -> list[str]:
    """The residual diagnostics (Ljung-Box) before and after the correction."""
    lines = ["", "Residual diagnostics before / after (Ljung-Box p, explained by noise). The "
             "force residual is never white, even on a clean run (the differentiator colours "
             "the sensors' noise), so a tiny p there is no alarm; the attribution judges it by "
             "its dependence on the motion (docs/residual-analysis.md, section 2):", ""]
    for key, before in report["diagnostics_before"].items():
        after = report["diagnostics_after"].get(key, {})
        lines.append(f"- {key}: before p = {before['ljung_box_p']:.2e} "
                     f"({before['explained_by_noise']}), after p = "
                     f"{after.get('ljung_box_p', math.nan):.2e} "
                     f"({after.get('explained_by_noise')})")
    return lines


def _retrack_lines(report: dict) -> list[str]:
    """What the retrack found (tracking with the declared and the corrected model), if run."""
    lines: list[str] = []
    if "retrack" in report and report["retrack"] is None:
        lines += ["", "Retrack: not run, as no effect was found (nothing to correct)."]
    if report.get("retrack"):
        r = report["retrack"]
        layer = (" through the correction layer (control_core/corrections.py: the model's "
                 "drive, sensor and shape effects undone around the law)"
                 if r.get("correction_layer") else "")
        where = ("on the run's own plant" if r["clean_rmse_mm"] is None else
                 "in the simulator with the effect present")
        floor = ("" if r["clean_rmse_mm"] is None else
                 f"; {r['clean_rmse_mm']:.3f} mm on the arm without the effect (what no "
                 "correction of it can beat)")
        change = (f"{r['cut']:.0%} lower" if r["cut"] >= 0 else f"{-r['cut']:.0%} higher")
        lines += ["", f"Retrack {where}: tracking RMSE "
                  f"{r['declared_rmse_mm']:.3f} mm with the declared model in the controller, "
                  f"{r['corrected_rmse_mm']:.3f} mm with the corrected one{layer} "
                  f"({change}){floor}."]
        if r.get("in_controller") is False:
            lines.append("The correction does not enter this controller: it computes with "
                         "the same constants under either model (e.g. a friction level, where "
                         "the controller learns friction with Fuzzy_f and holds no friction "
                         "model), so tracking cannot change with it.")
    return lines


def _params(candidate: dict) -> str:
    return ", ".join(f"{k} {v:.4g}" for k, v in candidate["parameters"].items())


def _num(value) -> str:
    return "-" if value is None or (isinstance(value, float) and not math.isfinite(value)) \
        else f"{value:.4g}"


def regressor(effect: str, run: RunData) -> tuple[np.ndarray, str]:
    """The signal each effect's residual follows (n, 2), and its label: what to plot the
    declared model's residual against to see the effect (``Effect.regressor``, given the run's
    signals under its model)."""
    from control_core.kinematics import point_jacobian, tip_point

    robot = run.robot
    signals = Signals(
        tip_gravity=lambda: np.array([-point_jacobian(robot, tip_point(robot), qk).T
                                      @ robot.gravity for qk in run.q]),
        declared_friction=lambda: declared_friction(robot, run.q, run.tensions, t=run.t,
                                                    dq=run.dq))
    return EFFECTS[effect].regressor(run, signals)


def _plot(attribution: Attribution, runs: Sequence[RunData], out: Path) -> None:
    """The declared model's residual in the chosen (or best) candidate's channel against the
    regressor that gives the effect away, and the held-out residual after the correction."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    best = attribution.chosen or max(attribution.candidates, key=lambda c: c.score)
    run = runs[0]
    before = channel_residual(run.robot, run, best.channel)
    after = best.held_out_after[0]
    x, label = regressor(best.effect, run)
    scale, unit = (1e3, "mm") if best.channel == "kinematic" else (1.0, "N")
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    for k, ax in enumerate(axes):
        ax.plot(x[:, k], before[:, k] * scale, ".", ms=2, label="declared model")
        ax.plot(x[:, k], after[:, k] * scale, ".", ms=2, label=f"with {best.effect} (held out)")
        ax.set(xlabel=f"{label}, pair {k + 1}", ylabel=f"{best.channel} residual {k + 1} ({unit})")
        ax.legend(fontsize=7, markerscale=4)
    fig.suptitle(f"answer: {attribution.effect}; residual against the regressor of "
                 f"{best.effect}" + ("" if attribution.chosen else " (the best candidate, "
                                     "not chosen)"), fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "residual.png", dpi=110)
    plt.close(fig)
