"""The console's "Analyse run": tdcr residual in a process of its own, its answer or its error."""

import os

import pytest

from app.console.analysis import NICE, AnalysisJob, recorded_runs
from processes import wait_for
from residual_runs import recorded_run

SAFETY_NET = 600.0  # s: an analysis on a busy 2-core machine; not a budget


def finished(job: AnalysisJob):
    wait_for(lambda: not job.snapshot().running, timeout=SAFETY_NET, what="the analysis")
    return job.snapshot()


def test_a_run_is_analysed_in_a_process_of_its_own_and_its_answer_read(tmp_path):
    run = recorded_run(tmp_path / "runs", "payload", effects={"tip_payload": 0.05}, seed=0)
    assert recorded_runs(tmp_path / "runs") == [run.path]
    job = AnalysisJob(run.path, tmp_path / "analysis")
    job.start()
    try:
        done = finished(job)
    finally:
        job.stop()
    assert done.error is None, done.error
    assert done.report["effect"] == "tip_payload"
    assert (tmp_path / "analysis" / "model.toml").exists()


def test_a_file_that_is_no_run_log_gives_its_one_line_error(tmp_path):
    bad = tmp_path / "runs" / "notes.csv"
    bad.parent.mkdir()
    bad.write_text("this is not a run log\n")
    bad.with_suffix(".json").write_text("{}")
    job = AnalysisJob(bad, tmp_path / "analysis")
    job.start()
    try:
        done = finished(job)
    finally:
        job.stop()
    assert done.report is None and done.error and "notes" in done.error, done
    assert len(done.error) <= 500 and "Traceback" not in done.error


@pytest.mark.parametrize("nice", [NICE, 7])
def test_the_analysis_runs_at_its_nice_level(tmp_path, nice):
    """At the console's own priority by default (``NICE``: docs/live-timing.md measures why),
    at the level asked for otherwise (bench/analysis_load.py --nice)."""
    run = recorded_run(tmp_path / "runs", "clean", seed=0)
    job = AnalysisJob(run.path, tmp_path / "analysis", nice=nice)
    job.start()
    try:
        level = os.getpriority(os.PRIO_PROCESS, job._process.pid)
        assert level == min(os.getpriority(os.PRIO_PROCESS, 0) + nice, 19)
    finally:
        job.stop()


def test_the_page_s_answer_gives_each_parameter_with_its_interval(tmp_path):
    from app.console.model_panel import _answer_markdown

    one = {"effect": "tip_offset", "parameters": {"offset_x_m": 1.2e-3},
           "parameter_ci95": {"offset_x_m": [1.1e-3, 1.3e-3]}, "complete": False,
           "before": {"tip_rmse_mm": 2.0}, "after": {"tip_rmse_mm": 0.3},
           "after_ci95": {"tip_rmse_mm": [0.28, 0.33]}}
    text = _answer_markdown(one, tmp_path)
    assert "offset_x_m 0.0012 [0.0011, 0.0013] 95 %" in text
    assert "tip_rmse_mm: 2 → 0.3 [0.28, 0.33] (held-out)" in text
    assert "complete: **no** (a structured remainder is left)" in text
    two = {**one, "effect": "tracker_latency", "parameter_ci95": {},
           "parameters": {"tracker_latency.latency_s": 0.03, "backbone_damping.d": 30.0}}
    assert "no interval: the effects' parameters come from their joint refit" in \
        _answer_markdown(two, tmp_path)
