"""tdcr experiment: reports in the paper's layout, machine-readable results, readable run logs."""

import json

import numpy as np
import pytest

from app.cli import main
from app.studies.experiments import (EXPERIMENTS, RunSpec, execute, run_experiment,
                                     run_experiments)
from app.records.runlog import read_run
from control_core.metrics import seed_interval

REQUIRED_KEYS = {"trajectory", "controller", "robot", "load_g", "period_s", "rmse_mm", "sd_mm",
                 "se_mm", "fermse_N"}


@pytest.fixture(scope="module")
def free_space(tmp_path_factory):
    out = tmp_path_factory.mktemp("experiments")
    folder = run_experiment("free-space", out, progress=False, cycles=1)
    return folder, json.loads((folder / "report.json").read_text())


def main_runs(report: dict) -> list[dict]:
    """The runs at the control rate (not the near-continuous reference's)."""
    return [run for run in report["runs"] if not run["reference"]]


def test_report_json_has_one_entry_per_run(free_space):
    folder, report = free_space
    assert report["experiment"] == "free-space"
    specs = EXPERIMENTS["free-space"]()
    assert len(main_runs(report)) == len(specs)
    assert len(report["runs"]) == 2 * len(specs)  # each again at the reference rate
    for run in report["runs"]:
        assert REQUIRED_KEYS <= set(run)
        assert run["rmse_mm"] > 0 and run["sd_mm"] > 0
        assert (run["se_mm"] is None) == (run["trajectory"] != "circle")
        assert (run["fermse_N"] is None) == (run["controller"] == "SMC")
        assert run["min_tension_N"] >= 0.0


def test_afsmc_beats_smc_and_the_allocation_prevents_slack(free_space):
    _, report = free_space
    runs = {(r["trajectory"], r["controller"], r["allocation"]): r for r in main_runs(report)}
    for trajectory in ("circle", "compound"):
        assert (runs[(trajectory, "AFSMC", "antagonistic")]["rmse_mm"]
                < runs[(trajectory, "SMC", "antagonistic")]["rmse_mm"])
        assert runs[(trajectory, "AFSMC", "antagonistic")]["slack_commands"] == 0
    single = runs[("circle", "AFSMC", "single")]
    assert single["slack_commands"] > 0
    assert single["rmse_mm"] > 10 * runs[("circle", "AFSMC", "antagonistic")]["rmse_mm"]
    test = report["tests"][0]
    assert test["baseline"] == "SMC" and test["p_value"] < 0.001 and test["t"] < 0


def test_report_md_puts_the_paper_beside_ours(free_space):
    folder, report = free_space
    text = (folder / "report.md").read_text()
    assert "| circle | SMC |" in text and "1.275" in text and "0.618" in text  # Table 2
    assert "t(8221.5) = -63.03" in text  # the paper's test, beside ours
    for path in ("circle", "compound"):  # a mean must not hide a path AFSMC loses
        line = next(line for line in text.splitlines()
                    if line.startswith(f"- {path}: AFSMC ") and " vs SMC " in line)
        runs = {r["controller"]: r["rmse_mm"] for r in main_runs(report)
                if r["trajectory"] == path and r["allocation"] == "antagonistic"}
        verdict = "better" if runs["AFSMC"] < runs["SMC"] else "WORSE"
        assert line == (f"- {path}: AFSMC {runs['AFSMC']:.3f} mm vs SMC {runs['SMC']:.3f} mm "
                        f"({runs['AFSMC'] / runs['SMC']:.2f} of it): AFSMC is {verdict}")
    assert "## Notes" in text and "docs/reproduction.md" in text
    for figure in report["figures"]:
        assert (folder / figure).stat().st_size > 10_000  # a real PNG, not an empty file


def test_run_logs_are_tdcr_run_1_with_the_declared_model(free_space):
    folder, report = free_space
    for entry in report["runs"]:
        run = read_run(folder / entry["run_log"])
        assert run.sidecar["format"] == "tdcr-run/1"
        assert run.robot.L == pytest.approx(0.148) and run.sidecar["friction"]["model"] == \
            "dahl_capstan"
        assert np.all(run.tensions >= 0.0) and np.all(run.command >= 0.0)
        assert run.rate == pytest.approx(entry["rate_hz"])
        assert entry["rate_hz"] == (1000.0 if entry["reference"] else 60.0)
        error = np.linalg.norm(np.column_stack([run.extras["true_x"], run.extras["true_y"]])
                               - run.tip_desired, axis=1)
        assert np.sqrt(np.mean(error ** 2)) * 1e3 == pytest.approx(entry["rmse_mm"], rel=1e-9)


def test_runs_are_deterministic():
    spec = RunSpec(robot="experiment", plant="rig", controller="AFSMC", trajectory="circle",
                   period=6.0, cycles=1)
    first, second = execute(spec), execute(spec)
    np.testing.assert_array_equal(first.errors, second.errors)
    other = execute(RunSpec(**{**spec.__dict__, "seed": 1}))
    assert not np.array_equal(first.errors, other.errors)


def test_unknown_experiment_is_a_clear_error(capsys, tmp_path):
    assert main(["experiment", "table-9", "--out", str(tmp_path)]) == 2
    assert "unknown experiment 'table-9'" in capsys.readouterr().err


def test_the_control_rate_can_be_set_for_every_run_and_the_report_says_so(tmp_path):
    folder = run_experiment("appendix-b", tmp_path, progress=False, cycles=1, rate=120.0)
    report = json.loads((folder / "report.json").read_text())
    for entry in main_runs(report):
        assert entry["rate_hz"] == 120.0 and entry["name"].endswith("_120Hz")
        assert read_run(folder / entry["run_log"]).rate == pytest.approx(120.0)  # rows at 120 Hz
    text = (folder / "report.md").read_text()
    assert "control at 120 Hz (`--rate`; not the controller file's)" in text
    assert "`tdcr experiment appendix-b --cycles 1 --rate 120 --out DIR`" in text


@pytest.mark.parametrize("rate", ["0", "2000", "nan"])
def test_a_rate_out_of_range_is_a_clear_error(capsys, tmp_path, rate):
    assert main(["experiment", "appendix-b", "--rate", rate, "--out", str(tmp_path)]) == 2
    assert "the control rate must be in (0, 1000] Hz" in capsys.readouterr().err


def test_seeds_give_every_row_its_spread_and_pair_the_comparisons(tmp_path):
    folder = run_experiment("appendix-b", tmp_path, progress=False, cycles=1, seeds=3, jobs=2,
                            reference_rate=None)
    report = json.loads((folder / "report.json").read_text())
    seeds = {}
    for entry in report["runs"]:
        seeds.setdefault((entry["trajectory"], entry["controller"]), []).append(entry)
        assert (folder / entry["run_log"]).exists()
    assert all(sorted(e["seed"] for e in v) == [0, 1, 2] for v in seeds.values())
    assert len({e["name"] for e in report["runs"]}) == len(report["runs"])  # one log each
    text = (folder / "report.md").read_text()
    assert "RMSE (mm) over 3 seeds [95 %]" in text and "--seeds 3" in text
    values = [e["rmse_mm"] for e in seeds["compound", "AFSMC-RA"]]
    interval = seed_interval(values)
    assert (f"| compound | AFSMC-RA | {np.mean(values):.3f} [{interval.low:.3f}, "
            f"{interval.high:.3f}] |") in text
    line = next(line for line in text.splitlines()
                if line.startswith("- compound: AFSMC-RA ") and " vs SMC " in line)
    smc = {e["seed"]: e["rmse_mm"] for e in seeds["compound", "SMC"]}
    diff = seed_interval([e["rmse_mm"] - smc[e["seed"]] for e in seeds["compound", "AFSMC-RA"]])
    assert f"paired over 3 seeds: difference {diff.mean:+.3f} [{diff.low:+.3f}, " \
           f"{diff.high:+.3f}] mm, Holm-adjusted p " in line
    family = sum("paired over 3 seeds" in other for other in text.splitlines())
    assert f"(of {family}): AFSMC-RA is " in line
    # where a run ran does not change it: seed 0 in the pool equals the serial run
    serial = execute(RunSpec(robot="simulation", plant="ideal", controller="AFSMC-RA",
                             trajectory="compound", cycles=1))
    pooled = next(e for e in seeds["compound", "AFSMC-RA"] if e["seed"] == 0)
    assert pooled["rmse_mm"] == serial.metrics["rmse_mm"]


def test_every_row_carries_the_same_runs_at_the_reference_rate(free_space):
    folder, report = free_space
    at = {(r["trajectory"], r["controller"], r["allocation"], r["reference"]): r
          for r in report["runs"]}
    text = (folder / "report.md").read_text()
    assert "| Trajectory | Controller | RMSE (mm) | paper | RMSE at 1 kHz (mm) |" in text
    for trajectory in ("circle", "compound"):
        for controller in ("SMC", "AFSMC", "AFSMC-RA"):
            main = at[trajectory, controller, "antagonistic", False]
            reference = at[trajectory, controller, "antagonistic", True]
            assert reference["rate_hz"] == 1000.0 and reference["name"].endswith("_1000Hz")
            assert reference["rmse_mm"] != main["rmse_mm"]  # a run of its own
            assert (f"| {trajectory} | {controller} | {main['rmse_mm']:.3f} | "
                    in text)
            row = next(line for line in text.splitlines()
                       if line.startswith(f"| {trajectory} | {controller} | "))
            assert row.split(" | ")[4] == f"{reference['rmse_mm']:.3f}"
    mean = next(line for line in text.splitlines() if line.startswith("| mean | AFSMC | "))
    expected = np.mean([at[t, "AFSMC", "antagonistic", True]["rmse_mm"]
                        for t in ("circle", "compound")])
    assert mean.split(" | ")[4] == f"{expected:.3f}"


def test_no_reference_rate_gives_the_table_without_its_column(tmp_path):
    folder = run_experiment("appendix-b", tmp_path, progress=False, cycles=1,
                            reference_rate=None)
    report = json.loads((folder / "report.json").read_text())
    assert not any(r["reference"] for r in report["runs"])
    text = (folder / "report.md").read_text()
    assert "RMSE at" not in text and "--reference-rate 0" in text


def test_experiments_on_one_pool_write_what_each_writes_alone(free_space, tmp_path):
    """tdcr experiment all queues every experiment's runs on one pool and writes each report
    while the next experiment runs: the same reports and logs as one experiment at a time."""
    alone, _ = free_space
    folders = run_experiments(["appendix-b", "free-space"], tmp_path, progress=False, cycles=1,
                              jobs=2)
    assert folders == [tmp_path / "appendix-b", tmp_path / "free-space"]
    assert (folders[0] / "report.md").is_file()
    for name in ("report.md", "report.json"):
        assert (folders[1] / name).read_text() == (alone / name).read_text()
    logs = sorted(p.name for p in (alone / "runs").iterdir())
    assert logs == sorted(p.name for p in (folders[1] / "runs").iterdir()) and logs
    for log in logs:
        assert (folders[1] / "runs" / log).read_bytes() == (alone / "runs" / log).read_bytes()


def test_a_cluster_writes_what_the_local_pool_writes(free_space, tmp_path):
    """tdcr experiment --cluster ADDRESS: the runs on a Dask distributed cluster (here a
    LocalCluster of two worker processes on 127.0.0.1), the same report.json, report.md and
    run logs, bit for bit, as the local pool's."""
    distributed = pytest.importorskip("distributed")
    alone, _ = free_space
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        folder = run_experiment("free-space", tmp_path, progress=False, cycles=1,
                                cluster=cluster.scheduler_address)
    for name in ("report.json", "report.md"):
        assert (folder / name).read_text() == (alone / name).read_text()
    logs = sorted(p.name for p in (alone / "runs").iterdir())
    assert logs == sorted(p.name for p in (folder / "runs").iterdir()) and logs
    for log in logs:
        assert (folder / "runs" / log).read_bytes() == (alone / "runs" / log).read_bytes()


def test_a_run_that_fails_on_the_pool_stops_them_all_with_its_error(tmp_path, monkeypatch):
    import multiprocessing

    from app.studies import experiments

    if multiprocessing.get_start_method() != "fork":
        pytest.skip("the pool's workers inherit the patched execute only when forked")
    execute = experiments.execute

    def failing(spec):
        if spec.plant == "rig":  # free-space's runs, not appendix-b's
            raise RuntimeError(f"{spec.name} failed")
        return execute(spec)

    monkeypatch.setattr(experiments, "execute", failing)
    with pytest.raises(RuntimeError, match="failed"):
        run_experiments(["appendix-b", "free-space"], tmp_path, progress=False, cycles=1,
                        jobs=2, reference_rate=None)
    assert not (tmp_path / "free-space" / "report.md").exists()


def test_holm_adjusts_a_family_step_down():
    from app.studies.report import holm

    # sorted 0.01, 0.02, 0.03, 0.2 -> 4 x 0.01, 3 x 0.02, 2 x 0.03 (kept monotone), 1 x 0.2
    assert holm([0.03, 0.01, 0.2, 0.02]) == pytest.approx([0.06, 0.04, 0.2, 0.06])
    assert holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])  # capped at 1
