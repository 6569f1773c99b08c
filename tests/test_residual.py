"""Residual analysis on data with an undeclared effect: the tool names it, recovers its
parameter, cuts the held-out error; clean data gives `none`; bad input is refused clearly."""

import math
import json
from dataclasses import replace

import numpy as np
import pytest

from app.cli import main
from app.studies.residual import analyse
from control_core import load_robot
from control_core.residuals.attribution import EFFECT_IDS, RunData, attribute
from residual_runs import recorded_run, reversal_run

RATE = 60.0

# (case, simulated effects, true E I scale, expected id, parameter, true value, tolerance)
CASES = [
    ("delay", {"actuation_delay": 0.02}, 1.0, "actuation_delay", "delay_s", 0.02, 1 / RATE),
    ("compliance", {"tendon_compliance": 2e4}, 1.0, "tendon_compliance", "stiffness_N_per_m",
     2e4, 0.05 * 2e4),
    ("backlash", {"backlash": 3e-4}, 1.0, "backlash", "play_m", 3e-4, 0.1 * 3e-4),
    ("payload-20g", {"tip_payload": 0.02}, 1.0, "tip_payload", "mass_kg", 0.02, 0.05 * 0.02),
    ("payload-5g", {"tip_payload": 0.005}, 1.0, "tip_payload", "mass_kg", 0.005, 0.1 * 0.005),
    ("damping", {"backbone_damping": 30.0}, 1.0, "backbone_damping", "damping_N_s_per_m", 30.0,
     0.15 * 30.0),
    ("latency", {"tracker_latency": 0.03}, 1.0, "tracker_latency", "latency_s", 0.03, 3e-3),
    ("stiffness", {}, 1.15, "stiffness_error", "EI_scale", 1.15, 0.02),
    # a play set by the direction of motion (measured 0.297 and 0.915 mm), told apart from the
    # force-sided backlash above
    ("encoder-play", {"encoder_play": 3e-4}, 1.0, "encoder_play", "play_m", 3e-4, 0.1 * 3e-4),
    # a second magnitude of each
    ("delay-40ms", {"actuation_delay": 0.04}, 1.0, "actuation_delay", "delay_s", 0.04, 1 / RATE),
    ("compliance-50Nmm", {"tendon_compliance": 5e4}, 1.0, "tendon_compliance",
     "stiffness_N_per_m", 5e4, 0.1 * 5e4),
    ("backlash-1mm", {"backlash": 1e-3}, 1.0, "backlash", "play_m", 1e-3, 0.1 * 1e-3),
    ("damping-15", {"backbone_damping": 15.0}, 1.0, "backbone_damping", "damping_N_s_per_m",
     15.0, 0.2 * 15.0),
    ("latency-10ms", {"tracker_latency": 0.01}, 1.0, "tracker_latency", "latency_s", 0.01, 3e-3),
    ("stiffness-0p9", {}, 0.9, "stiffness_error", "EI_scale", 0.9, 0.02),
    ("encoder-play-1mm", {"encoder_play": 1e-3}, 1.0, "encoder_play", "play_m", 1e-3,
     0.15 * 1e-3),
    # the tip a constant vector off the CC arc's end (a shape the arc lacks): both components
    ("tip-offset-y", {"tip_offset_x": 6e-4, "tip_offset_y": -8e-4}, 1.0, "tip_offset",
     "offset_y_m", -8e-4, 0.1 * 8e-4),
    ("tip-offset-x", {"tip_offset_x": 6e-4, "tip_offset_y": -8e-4}, 1.0, "tip_offset",
     "offset_x_m", 6e-4, 0.1 * 6e-4),
]


def run_data(run):
    return RunData(t=run.t, q=run.q, tensions=run.tensions, tip=run.tip, command=run.command,
                   robot=run.robot, dq=run.dq)


def test_the_catalogue_has_the_issue_ids():
    assert set(EFFECT_IDS) == {"actuation_delay", "tendon_compliance", "backlash", "tip_payload",
                               "backbone_damping", "tracker_latency", "stiffness_error",
                               "friction_error", "encoder_play", "tip_offset"}


@pytest.mark.parametrize("case, effects, ei_scale, effect, parameter, value, tolerance", CASES,
                         ids=[c[0] for c in CASES])
def test_undeclared_effect_is_named_and_recovered(tmp_path, case, effects, ei_scale, effect,
                                                   parameter, value, tolerance):
    run = recorded_run(tmp_path, case, effects=effects, ei_scale=ei_scale, seed=3)
    assert run.sidecar["robot"]["E"] == load_robot("experiment").E  # nothing declared
    result = attribute([run_data(run)])
    assert result.effect == effect, [(c.effect, c.score, c.p_value) for c in result.candidates]
    assert result.chosen.parameters[parameter] == pytest.approx(value, abs=tolerance)
    lo, hi = result.chosen.interval[parameter]
    assert lo <= result.chosen.parameters[parameter] <= hi
    assert result.chosen.score > 0.5  # held-out MSE of its channel more than halved


@pytest.mark.parametrize("delay, seed, tolerance", [
    (1 / RATE, 103, 1e-3), (1 / RATE, 106, 1e-3), (0.012, 106, 0.2 * 0.012)],
    ids=["one-period-103", "one-period-106", "fractional-12ms-106"])
def test_a_delay_is_resolved_below_the_log_period(tmp_path, delay, seed, tolerance):
    """An actuation delay of exactly one log period (the step's first delay, 16.667 ms, not a
    fit a little past it) and one below a period (the actuation channel cannot see it; the
    force channel's kernel places the switching instants continuously; measured 12.78 ms, the
    plant's drive switching at its 0.98 ms steps makes it 12.745 ms): named with a delay within
    tolerance (1 ms; 20 %) and an interval of non-zero width, and their corrections pass the
    pay-off rule. The seeds are those of residual_false_positives.py's seeds 3 and 6, which
    were unexplained: a free run that switched at its own 1 ms steps moved a fit 0.2 ms past
    the period a whole step (the one-period case), and three one-sided rows at a run's end
    carried the loss differential's variance (the 12 ms case)."""
    run = recorded_run(tmp_path, f"delay-{delay}", effects={"actuation_delay": delay}, seed=seed)
    result = attribute([run_data(run)])
    assert result.effect == "actuation_delay", [(c.effect, c.score, c.p_value)
                                                for c in result.candidates]
    assert result.chosen.parameters["delay_s"] == pytest.approx(delay, abs=tolerance)
    lo, hi = result.chosen.interval["delay_s"]
    assert hi - lo > 0.0 and lo <= result.chosen.parameters["delay_s"] <= hi
    assert not result.worse


def test_the_force_channel_judges_a_correction_only_where_it_has_skill(tmp_path):
    """The pay-off rule's force check leaves out the held-out blocks where the declared model
    predicts the generalized force worse than zero does: the last block of the 20 ms delay run
    above (seed 3), where the loop oscillates with tensions alternating between 0 and 30 N
    every cycle (measured: residual 16 N RMS against 13 N measured there). Every block of a
    clean run, and the other blocks of the delayed one, are judged."""
    from control_core.residuals.attribution import _blocks, force_skill

    delayed = run_data(recorded_run(tmp_path, "delay", effects={"actuation_delay": 0.02},
                                    ei_scale=1.0, seed=3))
    clean = run_data(recorded_run(tmp_path, "clean", seed=3))
    for data, judged_blocks in ((delayed, [True] * 4 + [False]), (clean, [True] * 5)):
        blocks = _blocks([data], 5)
        judged = force_skill([data.robot], [data], blocks)[0]
        assert [bool(judged[masks[0]].all()) for masks in blocks] == judged_blocks
        assert [bool(judged[masks[0]].any()) for masks in blocks] == judged_blocks


@pytest.mark.parametrize("case, friction_mu, scale, tolerance", [
    ("friction-x3", 0.3, 3.0, 0.2 * 3.0), ("friction-x0.5", 0.05, 0.5, 0.2 * 0.5),
    ("no-friction", 0.0, 0.0, 0.05)])
def test_a_friction_level_other_than_the_declared_one_is_named(tmp_path, case, friction_mu,
                                                                scale, tolerance):
    """The true capstan mu differs from the declared 0.1: ``friction_error`` with the mu scale
    (measured 2.99, 0.496 and 0.003), not the damping (which a tripled friction pulls to its
    bound) nor the stiffness (the friction follows the direction of motion, not q)."""
    run = recorded_run(tmp_path, case, friction_mu=friction_mu, seed=7)
    result = attribute([run_data(run)])
    assert result.effect == "friction_error", [(c.effect, c.score, c.p_value, c.pinned)
                                               for c in result.candidates]
    assert result.chosen.parameters["mu_scale"] == pytest.approx(scale, abs=tolerance)
    assert result.chosen.score > 0.5


def test_a_residual_outside_the_catalogue_is_unexplained(tmp_path):
    """A friction six times the declared one is beyond the mu scale's range (0-5): the fit is
    pinned at its bound, so no term is named, and the structured residual is `unexplained`."""
    run = recorded_run(tmp_path, "friction-x6", friction_mu=0.6, seed=7)
    result = attribute([run_data(run)])
    assert result.effect == "unexplained", [(c.effect, c.score, c.p_value, c.pinned)
                                            for c in result.candidates]
    assert any(result.dependence.values()) and result.chosen is None


def test_two_effects_the_data_does_not_separate_are_not_named():
    """The rival rule: the best qualifying candidate must beat every other qualifying one of
    its channel on the held-out loss (Diebold-Mariano), or neither is named."""
    from control_core.residuals.attribution import CandidateResult, _rival

    rng = np.random.default_rng(0)
    noise = rng.normal(0.0, 0.01, (600, 2))

    def result(effect, after):
        return CandidateResult(effect=effect, channel="force", parameters={}, interval={},
                               score=0.9, p_value=1e-9, dm_statistic=9.0, qualifies=True,
                               held_out_after=[after])

    friction = result("friction_error", noise)
    # another fit as good (an independent residual of the same size): not told apart
    stiffness = result("stiffness_error", rng.normal(0.0, 0.01, noise.shape))
    assert _rival(friction, [friction, stiffness], 0.05) == ("friction_error",
                                                              "stiffness_error")
    worse = result("stiffness_error", noise + rng.normal(0.0, 0.02, noise.shape))
    assert _rival(friction, [friction, worse], 0.05) == ()
    other_channel = result("tracker_latency", noise)
    other_channel.channel = "kinematic"
    assert _rival(friction, [friction, other_channel], 0.05) == ()


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_clean_runs_give_none(tmp_path, seed):
    run = recorded_run(tmp_path, f"clean-{seed}", seed=seed)
    result = attribute([run_data(run)])
    assert result.effect == "none", [(c.effect, c.score, c.p_value, c.significant)
                                     for c in result.candidates]
    assert result.chosen is None and not result.significant


@pytest.mark.parametrize("case", ["SMC-chattering", "reversals-mu0.3-seed1",
                                  "reversals-mu0.6-seed2"])
def test_declared_friction_is_never_reported_as_undeclared(tmp_path, case):
    """A clean run with declared Dahl/capstan friction: a chattering SMC run (the motion
    reverses inside the cycles) and open-loop paths reversing several times a second under a
    moderate to large capstan mu. The declared friction, integrated between the rows, explains
    them: `none`."""
    if case == "SMC-chattering":
        run = recorded_run(tmp_path, case, controller="SMC", seed=8)
    else:
        mu, seed = float(case.split("mu")[1].split("-")[0]), int(case[-1])
        run = reversal_run(tmp_path, case, declared_mu=mu, seed=seed)
    result = attribute([run_data(run)])
    assert result.effect == "none", (result.dependence, [(c.effect, c.score, c.p_value)
                                                         for c in result.candidates])


def test_report_model_file_and_held_out_errors(tmp_path):
    run = recorded_run(tmp_path, "payload", effects={"tip_payload": 0.02}, seed=4)
    out = tmp_path / "analysis"
    assert main(["residual", str(run.path), "--out", str(out), "--retrack"]) == 0
    report = json.loads((out / "report.json").read_text())
    # closing the loop on control: with the payload in the controller's model, tracking improves
    assert report["retrack"]["corrected_rmse_mm"] < 0.5 * report["retrack"]["declared_rmse_mm"]
    assert report["effect"] == "tip_payload" and report["significant"] is True
    corrected = load_robot(str(out / "model.toml"))
    assert corrected.limits == load_robot("experiment").limits  # the run's robot's, not defaults
    assert report["parameters"]["mass_kg"] == pytest.approx(0.02, rel=0.05)
    for key in ("tip_rmse_mm", "force_rmse_N", "sim_rmse_mm"):
        assert key in report["before"] and key in report["after"]
    assert report["after"]["force_rmse_N"] < 0.2 * report["before"]["force_rmse_N"]
    assert report["after"]["sim_rmse_mm"] < report["before"]["sim_rmse_mm"]
    assert {c["effect"] for c in report["candidates"]} == set(EFFECT_IDS)
    corrected = load_robot(out / "model.toml")  # the loop closes: the controller can load it
    assert corrected.effects.tip_payload == pytest.approx(0.02, rel=0.05)
    assert (out / "residual.png").stat().st_size > 10_000


def test_analysis_of_a_clean_run_writes_no_model(tmp_path):
    run = recorded_run(tmp_path, "clean", seed=5)
    report = analyse([run.path], tmp_path / "analysis")
    assert report["effect"] == "none" and report["parameters"] == {}
    assert not (tmp_path / "analysis" / "model.toml").exists()
    assert report["after"] == report["before"]


def _broken(tmp_path, run, edit):
    lines = run.path.read_text().splitlines()
    lines = edit(lines)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    bad.with_suffix(".json").write_text(run.path.with_suffix(".json").read_text())
    return bad


@pytest.mark.parametrize("edit, message", [
    (lambda ls: [ls[0].replace("q2,", "")] + [",".join(r.split(",")[:2] + r.split(",")[3:])
                                              for r in ls[1:]], "q2"),
    (lambda ls: ls[:5] + [ls[5].replace(ls[5].split(",")[1], "nan", 1)] + ls[6:], "row 5"),
    (lambda ls: ls[:3] + [ls[4], ls[3]] + ls[5:], "strictly increase"),
    (lambda ls: ls[:40], "rows"),
])
def test_bad_input_is_a_clear_error(tmp_path, capsys, edit, message):
    run = recorded_run(tmp_path, "source", seed=6, period=6.0)
    bad = _broken(tmp_path, run, edit)
    assert main(["residual", str(bad), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "bad.csv" in err and message in err, err


def test_retrack_runs_at_the_recorded_rate_and_leakage(tmp_path, monkeypatch):
    """A console's run: its rate and Fuzzy_s leakage are in its header, not the file's."""
    import control_core
    import drivers.simulator
    from app.studies.residual import retrack
    from app.records.runlog import read_run

    run = recorded_run(tmp_path, "live", seed=1)
    sidecar = json.loads(run.path.with_suffix(".json").read_text())
    sidecar["config"].update(rate_hz=120.0, leakage=0.3)
    run.path.with_suffix(".json").write_text(json.dumps(sidecar))
    rates, leakages = [], []
    simulator, make_controller = drivers.simulator.Simulator, control_core.make_controller

    def recording_simulator(robot, spec, rate):
        rates.append(rate)
        return simulator(robot, spec, rate=rate)

    def recording_make_controller(kind, robot, params, **options):
        leakages.append(params.fuzzy_s.leakage)
        return make_controller(kind, robot, params, **options)

    monkeypatch.setattr(drivers.simulator, "Simulator", recording_simulator)
    monkeypatch.setattr(control_core, "make_controller", recording_make_controller)
    retrack(read_run(run.path), load_robot("experiment"))
    # the declared and the corrected model on the arm with the effect, and the clean arm
    assert rates == [120.0] * 3 and leakages == [0.3] * 3


def test_retrack_of_a_live_core_s_run_reruns_it_in_the_core_s_world(tmp_path, monkeypatch):
    """A live core's simulated world has a structural damping the plant file has not (its
    --damping-ratio): the run's header says so, and the retrack's arm has the same damping."""
    import drivers.simulator
    from app.studies.residual import retrack
    from app.records.runlog import read_run
    from drivers.plants import structural_damping

    run = recorded_run(tmp_path, "live-world", seed=1)
    sidecar = json.loads(run.path.with_suffix(".json").read_text())
    sidecar["config"].update(plant="rig", damping_ratio=0.5)
    run.path.with_suffix(".json").write_text(json.dumps(sidecar))
    dampings, simulator = [], drivers.simulator.Simulator

    def recording_simulator(robot, spec, rate):
        dampings.append(spec.effects.backbone_damping)
        return simulator(robot, spec, rate=rate)

    monkeypatch.setattr(drivers.simulator, "Simulator", recording_simulator)
    robot = load_robot("experiment")
    retrack(read_run(run.path), robot)
    assert dampings == [pytest.approx(structural_damping(robot, 0.5))] * 3


def test_retrack_without_its_sidecar_keys_fails_before_the_analysis(tmp_path, capsys):
    run = recorded_run(tmp_path, "no-trajectory", seed=2)
    sidecar = json.loads(run.path.with_suffix(".json").read_text())
    del sidecar["request"]["trajectory"]
    run.path.with_suffix(".json").write_text(json.dumps(sidecar))
    out = tmp_path / "analysis"
    assert main(["residual", str(run.path), "--out", str(out), "--retrack"]) == 2
    said = capsys.readouterr().err
    assert "--retrack needs the run's header" in said and "`trajectory` - at `$.request`" in said, said
    assert not out.exists()  # nothing was analysed first and thrown away


def test_the_report_says_why_unexplained_and_that_retrack_had_nothing_to_do(tmp_path, capsys):
    unexplained = recorded_run(tmp_path, "friction-x6", friction_mu=0.6, seed=7)
    report = analyse([unexplained.path], tmp_path / "a")
    text = (tmp_path / "a" / "report.md").read_text()
    assert report["effect"] == "unexplained"
    assert "Why: a significant candidate fits only at a bound of its physical range" in text
    clean = recorded_run(tmp_path, "clean", seed=3)
    assert main(["residual", str(clean.path), "--out", str(tmp_path / "b"), "--retrack"]) == 0
    assert "retrack: not run, as no effect was found" in capsys.readouterr().out
    clean_text = (tmp_path / "b" / "report.md").read_text()
    assert "Retrack: not run, as no effect was found" in clean_text
    assert "so a tiny p there is no alarm" in clean_text  # the force channel's Ljung-Box


def test_the_report_says_none_measured_and_infinite_in_words():
    from app.studies.residual import _fitted

    clean_delay = {"significant": False, "parameters": {"delay_s": 0.00825}}
    assert _fitted(clean_delay) == "none measured (not significant)"
    rigid = {"significant": True, "parameters": {"stiffness_N_per_m": math.inf}}
    assert _fitted(rigid) == "stiffness_N_per_m infinite (none)"
    delay = {"significant": True, "parameters": {"delay_s": 0.0166667}}
    assert _fitted(delay) == "delay_s 0.01667"


def test_a_correction_that_makes_another_channel_worse_is_not_reported(tmp_path):
    """Planted: a clean run whose tracker reads the tip as a tendon compliance of 20 N/mm would
    show it (the tip of q - Q / 2k), while the encoders and the dynamics have none. The
    compliance fits the kinematic channel, but its correction moves q in the force residual and
    the free runs, which it makes significantly worse: the pay-off rule names no effect and the
    report says what got worse."""
    from app.studies.residual import analyse
    from app.records.runlog import write_run
    from control_core.residuals.model_residuals import kinematic_residual

    run = recorded_run(tmp_path, "clean", seed=9)
    compliant = run.robot.replace(effects=replace(run.robot.effects, tendon_compliance=2e4))
    shift = (kinematic_residual(compliant, run.q, run.tip, tensions=run.tensions)
             - kinematic_residual(run.robot, run.q, run.tip))  # p(q) - p(q - Q / 2k)
    tip = run.tip - shift  # the tip of q - Q / 2k: what the compliance predicts
    columns = {"t": run.t, "q1": run.q[:, 0], "q2": run.q[:, 1], "dq1": run.dq[:, 0],
               "dq2": run.dq[:, 1], **{f"f{i + 1}": run.tensions[:, i] for i in range(4)},
               "x": tip[:, 0], "y": tip[:, 1], "xd": run.tip_desired[:, 0],
               "yd": run.tip_desired[:, 1], **{f"u{i + 1}": run.command[:, i] for i in range(4)}}
    write_run(tmp_path / "planted", run.sidecar, columns)
    report = analyse([tmp_path / "planted.csv"], tmp_path / "analysis")
    assert report["effect"] == "unexplained", report["candidates"]
    assert report["rejected"]["effect"] == "tendon_compliance"
    assert {w["channel"] for w in report["worse"]} >= {"force"}
    assert all(w["mse_after"] > w["mse_before"] for w in report["worse"])
    assert not (tmp_path / "analysis" / "model.toml").exists()
    text = (tmp_path / "analysis" / "report.md").read_text()
    assert "makes other channels significantly worse: " in text and "force (held-out" in text


@pytest.mark.parametrize("effects, names", [
    ({"tip_payload": 0.02, "tendon_compliance": 2e4}, ("tip_payload", "tendon_compliance")),
    ({"backbone_damping": 30.0, "tracker_latency": 0.03}, ("tracker_latency",
                                                           "backbone_damping")),
], ids=["payload+compliance", "damping+latency"])
def test_two_effects_are_both_named_in_order_with_their_gains(tmp_path, effects, names):
    """The greedy search: both effects named (a payload alone fails nothing, but correcting the
    compliance first makes the force residual the payload dominates worse, so the search starts
    from the payload), each with its held-out gain; the model file has both."""
    run = recorded_run(tmp_path, "pair", effects=effects, seed=3)
    out = tmp_path / "analysis"
    report = analyse([run.path], out)
    assert report["effects"] == list(names), report["steps"]
    assert all(step["held_out_gain"] >= 0.3 for step in report["steps"])
    model = load_robot(out / "model.toml")
    for name, value in effects.items():
        assert getattr(model.effects, name) == pytest.approx(value, rel=0.1)
    assert "Effects found, in order" in (out / "report.md").read_text()


def test_retrack_tells_whether_a_correction_enters_the_controller_at_all():
    """A friction level changes nothing AFSMC computes with (it learns friction with Fuzzy_f):
    retrack must say so rather than report a 0 % cut as if it were a measurement; a payload
    and a stiffness error enter its model terms."""
    from app.studies.residual import _same_constants
    from control_core import load_controller, make_controller

    robot, params = load_robot("experiment"), load_controller("experiment")
    friction = robot.replace(friction=replace(robot.friction, mu=0.2 * robot.friction.mu))
    payload = robot.replace(effects=replace(robot.effects, tip_payload=0.05))
    stiffer = robot.replace(E=1.15 * robot.E)
    for kind in ("AFSMC", "AFSMC-RA", "SMC"):
        declared = make_controller(kind, robot, params)
        assert _same_constants(declared, make_controller(kind, friction, params))
        assert not _same_constants(declared, make_controller(kind, payload, params))
        assert not _same_constants(declared, make_controller(kind, stiffer, params))
