"""What an answer leaves and whether a fit is what its name says (issue 21): a structured
remainder makes an answer incomplete; a fit that fails its definition is not named; the
sidecar's load switches are declared. Seeds: 3, the seed of tests/test_residual.py's single
effects (a stated rule: the suite's default seed for one-run cases), except where a test reuses
a run another test already records."""

import json

import numpy as np
import pytest

from app.cli import main
from app.records.runlog import read_run, write_run
from app.studies.residual import _measured_back, _run_data, analyse, declared_loads
from control_core.residuals.attribution import (RunData, _blocks, _catalogue, attribute,
                                                effect_candidate, pinned_at_bound)
from control_core.residuals.declared import check_declared_loads
from control_core.residuals.definitions import check_definition
from residual_runs import recorded_run, reversal_run

SEED = 3
# the probe of issue 21: a sag along gravity of 1 mm, 0.8 mm more where the arm bends toward
# gravity and less where it bends away (control_core/effects/tip_sag.py); no term of the
# catalogue has this shape
SAG = {"tip_sag": 1.0e-3, "tip_sag_bend": 0.8e-3}


def run_data(run):
    return RunData(t=run.t, q=run.q, tensions=run.tensions, tip=run.tip, command=run.command,
                   robot=run.robot, dq=run.dq)


def test_a_sag_that_follows_the_bend_direction_is_not_a_complete_answer(tmp_path):
    run = recorded_run(tmp_path, "sag", effects=SAG, seed=SEED)
    report = analyse([run.path], tmp_path / "analysis")
    assert report["complete"] is False
    kinematic = report["remainder"]["kinematic"]
    assert kinematic["structured"] and kinematic["score"] >= 0.3 and kinematic["p_value"] < 0.025
    assert kinematic["follows"] in ("position", "bend direction", "tension")
    assert report["remainder"]["force"]["structured"] is False  # the dynamics are the CC model's
    assert "tip_offset" not in report["effects"]  # the offset is not what its name says
    text = (tmp_path / "analysis" / "report.md").read_text()
    summary = text[:text.index("## Details")]
    assert "**Not complete**" in summary and "a structured remainder that follows" in summary
    assert "`tip_offset`: its fit is not what its name says" in summary


@pytest.mark.parametrize("case, options, named", [
    ("clean", {}, []),
    ("payload", {"effects": {"tip_payload": 0.02}}, ["tip_payload"]),
    ("offset", {"effects": {"tip_offset_x": 6e-4, "tip_offset_y": -8e-4}}, ["tip_offset"]),
])
def test_a_clean_run_or_one_catalogue_effect_is_a_complete_answer(tmp_path, case, options,
                                                                   named):
    run = recorded_run(tmp_path, case, seed=SEED, **options)
    report = analyse([run.path], tmp_path / "analysis")
    assert report["effects"] == named
    assert report["complete"] is True, report["remainder"]
    for channel, r in report["remainder"].items():
        assert r["has_skill"] and not r["structured"], (channel, r)
    if named:  # the effect's own channel: most of the declared model's residual removed
        channel = report["steps"][0]["channel"]
        assert report["remainder"][channel]["removed"] > 0.8
    else:
        assert all(r["removed"] == 0.0 for r in report["remainder"].values())
    text = (tmp_path / "analysis" / "report.md").read_text()
    assert text.index("## Summary") < text.index("**Complete**") < text.index("## Details")


def test_the_tip_offset_must_be_the_same_vector_in_every_part_of_the_path(tmp_path):
    sag = run_data(recorded_run(tmp_path, "sag", effects=SAG, seed=SEED))
    offset = run_data(recorded_run(tmp_path, "offset", seed=SEED,
                                   effects={"tip_offset_x": 6e-4, "tip_offset_y": -8e-4}))
    for data, holds in ((sag, False), (offset, True)):
        blocks = _blocks([data], 5)
        candidate = effect_candidate("tip_offset")
        x = candidate.solve([data], [np.ones(data.t.size, bool)])
        definition = check_definition(candidate, [data], x, blocks)
        assert definition.holds is holds, definition.says
    result = attribute([sag])
    assert result.effect == "unexplained" and result.chosen is None
    assert [c.effect for c in result.undefined] == ["tip_offset"]


def test_the_tip_offset_s_bounds_are_enforced(tmp_path):
    """An offset beyond +-20 mm a component (a tracker not registered to the base) is clipped
    to the bound and pinned there, so it is not named."""
    data = run_data(recorded_run(tmp_path, "far", seed=SEED,
                                 effects={"tip_offset_x": 0.03, "tip_offset_y": 0.0}))
    candidate = effect_candidate("tip_offset")
    x = candidate.solve([data], [np.ones(data.t.size, bool)])
    assert x[0] == pytest.approx(0.02) and pinned_at_bound(candidate, x)
    result = attribute([data])
    fitted = next(c for c in result.candidates if c.effect == "tip_offset")
    assert fitted.pinned and not fitted.qualifies and result.effect != "tip_offset"


def _delay_that_grows(tmp_path):
    """Planted: a clean run whose commands in its second half are logged two rows early, as a
    drive whose latency grew by two cycles mid-run would show them (the tension measured in
    a row is then the command logged three rows before, not one)."""
    run = recorded_run(tmp_path, "clean", seed=SEED)
    command = np.array(run.command)
    half = run.t.size // 2
    command[half:-2] = run.command[half + 2:]
    columns = {"t": run.t, "q1": run.q[:, 0], "q2": run.q[:, 1], "dq1": run.dq[:, 0],
               "dq2": run.dq[:, 1], **{f"f{i + 1}": run.tensions[:, i] for i in range(4)},
               "x": run.tip[:, 0], "y": run.tip[:, 1], "xd": run.tip_desired[:, 0],
               "yd": run.tip_desired[:, 1], **{f"u{i + 1}": command[:, i] for i in range(4)}}
    write_run(tmp_path / "growing", run.sidecar, columns)
    return run_data(read_run(tmp_path / "growing.csv"))


def test_a_delay_must_be_the_same_over_the_run(tmp_path):
    delay = next(c for c in _catalogue() if c.effect == "actuation_delay")
    growing = _delay_that_grows(tmp_path)
    check = check_definition(delay, [growing], 1 / 60, _blocks([growing], 5))
    assert not check.holds, check.says
    first, second = check.parts["fits_s"]  # (a clean half: the lowest step's middle)
    assert first < 1 / 60 and second == pytest.approx(2 / 60, abs=1e-3)
    steady = run_data(recorded_run(tmp_path, "delay", effects={"actuation_delay": 0.02},
                                   seed=SEED))
    result = attribute([steady])
    assert result.effect == "actuation_delay" and result.chosen.definition.holds


def test_a_friction_scale_must_fit_the_declared_law_s_shape(tmp_path):
    """A capstan mu three times the declared one is the declared law's shape (the same scale
    below and above the median pulling tension); a friction that does not grow with the load
    is not. Planted: an open-loop reversing run under the declared capstan mu, whose measured
    tensions also overcome a load-independent 0.15 N friction on each pair (the pulling
    tendon's tension higher by it, along the logged direction of motion)."""
    mu = next(c for c in _catalogue() if c.parameter == "mu_scale")
    scaled = run_data(recorded_run(tmp_path, "friction-x3", friction_mu=0.3, seed=7))
    result = attribute([scaled])
    assert result.effect == "friction_error" and result.chosen.definition.holds
    run = reversal_run(tmp_path, "reversing", declared_mu=0.3, seed=1)
    tensions = np.array(run.tensions)
    push = 0.15 * np.sign(run.dq)  # the friction force opposes dq: Q = T_(i+2) - T_i gains it
    tensions[:, 2:] += np.maximum(push, 0.0)
    tensions[:, :2] += np.maximum(-push, 0.0)
    data = RunData(t=run.t, q=run.q, tensions=tensions, tip=run.tip, command=run.command,
                   robot=run.robot, dq=run.dq)
    from control_core.residuals.attribution import _fit
    x = _fit(mu, [data], [np.ones(data.t.size, bool)], 0.1)
    check = check_definition(mu, [data], x, _blocks([data], 5))
    assert not check.holds, check.says
    assert check.parts["scale_low_tension"] > check.parts["scale_high_tension"]
    assert "the friction law differs" in check.says and "grows less with the tension" in check.says


def test_the_sidecar_s_load_switches_are_declared(tmp_path):
    """Issue 25 item 4: 50 g switched on at 3 s of a 6 s run, recorded in the sidecar as a
    console records it, with a 30 N s/m damping in the world: the load is declared (not a
    33 g payload, the average), and the damping is named. Without the record the payload
    is not named as one mass either (its halves differ)."""
    run = recorded_run(tmp_path, "switched", seed=SEED, load_g=50.0, load_start=3.0,
                       effects={"backbone_damping": 30.0})
    assert declared_loads(run)[0] == ((0.0, 0.0), (3.0, 0.05))
    report = analyse([run.path], tmp_path / "analysis")
    assert report["effects"] == ["backbone_damping"], report["candidates"]
    assert report["parameters"]["damping_N_s_per_m"] == pytest.approx(30.0, rel=0.15)
    assert "50 g from t = 3.00 s" in (tmp_path / "analysis" / "report.md").read_text()
    # issue 23: the declared load, measured back without it, is named and confirmed
    (check,) = report["declared_checks"]
    assert check["effect"] == "tip_payload" and check["verdict"] == "confirmed", check
    assert check["fitted_kg"] == pytest.approx(0.05, abs=2e-3) and check["from_s"] == 3.0
    unrecorded = recorded_run(tmp_path, "unrecorded", seed=SEED, load_g=50.0, load_start=3.0,
                              record_load=False)
    result = attribute([run_data(unrecorded)])
    assert result.effect == "unexplained"
    assert [c.effect for c in result.undefined] == ["tip_payload"]


def test_a_load_declared_wrong_is_said_to_differ(tmp_path):
    """50 g hung at 3 s, but the sidecar says 20 g: the measured-back mass is the 50 g the
    arm carried, and the report says the declared load differs; a load switched on just
    before the run's end is too short to measure back."""
    run = recorded_run(tmp_path, "wrong", seed=SEED, load_g=50.0, load_start=3.0)
    sidecar = json.loads(run.path.with_suffix(".json").read_text())
    sidecar["load_changes"] = [{"t": 3.0, "grams": 20.0, "mode": "constant"},
                               {"t": float(run.t[-30]), "grams": 50.0, "mode": "constant"}]
    run.path.with_suffix(".json").write_text(json.dumps(sidecar))
    checks = check_declared_loads([_run_data(read_run(run.path))])
    assert [c.verdict for c in checks] == ["differs", "too short"], checks
    assert checks[0].fitted_kg == pytest.approx(0.05, abs=2e-3)
    assert checks[0].declared_kg == 0.02 and checks[1].fitted_kg is None
    lines = _measured_back({"declared_checks": [c.as_dict() for c in checks], "runs": ["a"]})
    assert "**differs** from the declared load" in lines[2] and "too short" in lines[3]


def test_a_pulley_load_is_said_not_declared(tmp_path):
    run = recorded_run(tmp_path, "clean", seed=SEED)
    sidecar = json.loads(run.path.with_suffix(".json").read_text())
    sidecar.update(switched_load_at_start=None,
                   load_changes=[{"t": 2.0, "grams": 20.0, "mode": "pulley"}])
    run.path.with_suffix(".json").write_text(json.dumps(sidecar))
    schedule, notes = declared_loads(read_run(run.path))
    assert schedule == ()
    assert len(notes) == 1 and "20 g pulley load from t = 2.00 s is not declared" in notes[0]


def test_the_cli_shows_progress_and_names_no_placeholder(tmp_path, capsys):
    run = recorded_run(tmp_path, "clean", seed=SEED)
    assert main(["residual", str(run.path), "--out", str(tmp_path / "a")]) == 0
    captured = capsys.readouterr()
    assert "residual: fitting candidate 1/" in captured.err
    assert "complete: true" in captured.out
    text_file = tmp_path / "notes.txt"
    text_file.write_text("root:x:0:0\n")
    assert main(["residual", str(text_file), "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert f"{text_file}: expected a NAME.csv file" in err and "<file>" not in err


def test_the_simulated_backbone_stiffer_in_one_plane_holds_less_bend_there():
    """The study's anisotropic backbone (control_core/effects/stiffness_anisotropy.py, a):
    under the same generalized force on both pairs, without gravity or friction and with some
    damping to settle, q_1 / q_2 = 1 + a at rest (E I / (L R^2) q_1 = Q = (1 + a) E I / (L R^2)
    q_2); the tension sensors read the tensions commanded."""
    from dataclasses import replace as replaced

    from control_core import load_robot
    from drivers.simulator import Simulator, load_plant

    robot = load_robot("experiment").replace(gravity=np.zeros(3), friction=None)
    spec = load_plant("ideal").with_effects(stiffness_anisotropy=0.3, backbone_damping=20.0)
    spec = replaced(spec, friction=replaced(spec.friction, enabled=False))
    sim = Simulator(robot, spec, rate=60.0)
    assert sim.compiled_step_refusal() == "the plant's backbone is anisotropic"
    sim.reset()
    command = np.array([0.0, 0.0, 2.0, 2.0])
    for _ in range(240):
        frame = sim.step(command)
    assert frame.q[0] / frame.q[1] == pytest.approx(1.3, rel=1e-3)
    assert frame.tensions == pytest.approx(command)


def test_with_several_runs_each_is_judged_on_the_effects_fitted_on_the_others(tmp_path):
    """Two runs of the same arm with a 20 g payload (seeds 3 and 4): each run's rows come from
    the payload fitted on the other, which removes most of its force residual and leaves it
    complete; one run has no per-run table (its blocks are parts of itself)."""
    paths = [recorded_run(tmp_path, f"payload-{seed}", effects={"tip_payload": 0.02},
                          seed=seed).path for seed in (3, 4)]
    report = analyse(paths, tmp_path / "analysis")
    assert report["effects"] == ["tip_payload"]
    assert [r["run"] for r in report["per_run"]] == [str(p) for p in paths]
    for r in report["per_run"]:
        assert r["complete"] and r["remainder"]["force"]["removed"] > 0.8, r
    assert report["complete"]
    assert "Per run, each held out" in (tmp_path / "analysis" / "report.md").read_text()
    single = analyse(paths[:1], tmp_path / "one")
    assert single["per_run"] == []
