"""The console's Model tab in a real headless browser. On the MuJoCo arm (a plant nobody here
wrote, whose tip sits below the CC arc): the live health shows a kinematic residual beyond its
noise band during a run, "Analyse run" gives an answer, "Use corrected model" and a second run
show a lower tracking error, and the page's numbers are the run logs' own. On the simulator: a
foreign file chosen in the page is said to be one, and a 50 g load switched on during the run
is named (``tip_payload``) and measured back as the declared load it is."""

import contextlib
import re
import subprocess
import sys

import numpy as np
import pytest

from app.records.runlog import read_run
from processes import free_port, stop_with_children
from test_console_browser import CHROMIUM, SCREENSHOTS, choose, opened

playwright = pytest.importorskip("playwright.sync_api")
pytest.importorskip("mujoco")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium")
NET = 600_000  # ms: safety nets on a busy 2-core machine, not budgets


def start_console(tmp_path, plant: str):
    port, bus = free_port(), f"tcp/127.0.0.1:{free_port()}"
    process = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "console", "--port", str(port), "--bus", bus,
         "--plant", plant, "--record", str(tmp_path / "runs"), "--name", f"station-{plant}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    return process, f"http://127.0.0.1:{port}", tmp_path / "runs"


@pytest.fixture
def console_on(tmp_path):
    """``console_on(plant)``: a console on ``plant`` and its core, stopped by PID at the end."""
    started = []

    def start(plant: str):
        process, url, runs = start_console(tmp_path, plant)
        started.append(process)
        return url, runs

    yield start
    for process in started:
        stop_with_children(process)


def in_control(browser, url):
    page = browser.new_page(viewport={"width": 1600, "height": 1000})
    opened(page, url)
    page.get_by_text(re.compile(r"^IDLE - ")).first.wait_for(timeout=NET)
    page.get_by_role("button", name="Take control").click(timeout=NET)
    page.get_by_text("you are in control").wait_for(timeout=NET)
    return page


@contextlib.contextmanager
def operator_page(url):
    """A headless Chromium page on the console at ``url``, in control; closed at the end."""
    with playwright.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=[
            "--no-sandbox", "--disable-gpu", "--disable-background-networking"])
        try:
            yield in_control(browser, url)
        finally:
            browser.close()


def start_on_the_model_tab(page, *, period: float, cycles: int) -> None:
    page.get_by_label("Period (s)").fill(f"{period:g}")
    page.get_by_label("Cycles").fill(str(cycles))
    page.get_by_role("tab", name="Model").click(timeout=NET)
    page.get_by_role("button", name="Start").click(timeout=NET)
    page.get_by_text(re.compile(r"^RUNNING - ")).first.wait_for(timeout=NET)


def run_once(page) -> None:
    page.get_by_role("button", name="Start").click(timeout=NET)
    page.get_by_text(re.compile(r"^RUNNING - ")).first.wait_for(timeout=NET)
    page.get_by_text(re.compile(r"^HOLD - ")).first.wait_for(timeout=NET)


def log_rmse_mm(path) -> float:
    run = read_run(path)
    both = np.all(np.isfinite(run.tip), axis=1) & np.all(np.isfinite(run.tip_desired), axis=1)
    return 1e3 * float(np.sqrt(np.mean(np.sum((run.tip - run.tip_desired)[both] ** 2, axis=1))))


def test_the_model_tab_closes_the_loop_on_the_mujoco_arm(console_on):
    url, runs = console_on("mujoco")
    with operator_page(url) as page:
        start_on_the_model_tab(page, period=8, cycles=1)
        # the tip below the arc, seen live: a steady kinematic residual beyond the noise
        page.get_by_text(re.compile(r"kinematic residual \d\.\d\d mm, steady: beyond noise")
                         ).first.wait_for(timeout=NET)
        page.screenshot(path=str(SCREENSHOTS / "model-health.png"))
        page.get_by_text(re.compile(r"^HOLD - ")).first.wait_for(timeout=NET)
        page.get_by_role("button", name="Refresh the list").click(timeout=NET)
        (first,) = runs.glob("*.csv")
        playwright.expect(page.get_by_label("Run", exact=True)).to_have_value(
            first.name, timeout=NET)
        page.get_by_role("button", name="Analyse run").click(timeout=NET)
        page.get_by_text(re.compile(r"^answer: tip_offset")).first.wait_for(timeout=NET)
        page.screenshot(path=str(SCREENSHOTS / "model-answer.png"), full_page=True)
        page.get_by_role("button", name="Use corrected model").click(timeout=NET)
        page.get_by_role("button", name="Use it").click(timeout=NET)
        page.get_by_text(re.compile(r"in force for the next run: \S*corrected")).first.wait_for(
            timeout=NET)
        run_once(page)
        said = page.get_by_text(re.compile(r"^tracking error \(tracked tip, RMS\): .* → "))
        said.first.wait_for(timeout=NET)
        text = said.first.inner_text()
        page.screenshot(path=str(SCREENSHOTS / "model-after.png"), full_page=True)
    before, after = (float(x) for x in re.findall(r"(\d+\.\d\d) mm", text))
    assert after < before, text
    first, second = sorted(runs.glob("*.csv"))
    assert read_run(second).sidecar["model"].endswith("corrected")
    # the page's figures are the run logs' (to their two decimals; a state the bus dropped
    # moves the page's by far less)
    assert (before, after) == pytest.approx((log_rmse_mm(first), log_rmse_mm(second)), abs=0.02)


def test_a_foreign_file_is_said_and_a_declared_load_measured_back(console_on):
    url, runs = console_on("rig")
    with operator_page(url) as page:
        choose(page, "Tip load", "50 g")  # (applied once the run is on)
        # a run long enough for the load's switch to land in it on a busy machine
        start_on_the_model_tab(page, period=6, cycles=3)
        page.get_by_role("button", name="Apply load").click(timeout=NET)
        page.get_by_text("in force: 50 g (constant)").wait_for(timeout=NET)
        # the health's model has the load in force: the force residual stays in its band
        page.get_by_text(re.compile(r"model health.*: model consistent")).first.wait_for(
            timeout=NET)
        page.get_by_text(re.compile(r"^HOLD - ")).first.wait_for(timeout=NET)
        (recorded,) = runs.glob("*.csv")
        assert read_run(recorded).sidecar["load_changes"], "the load missed the run"
        # a file of somebody else's, newest in the folder: the page says what is wrong
        (runs / "foreign.csv").write_text("time,value\n0.0,1.0\n")
        (runs / "foreign.json").write_text('{"format": "other/2"}')
        page.get_by_role("button", name="Refresh the list").click(timeout=NET)
        playwright.expect(page.get_by_label("Run", exact=True)).to_have_value(
            "foreign.csv", timeout=NET)
        page.get_by_role("button", name="Analyse run").click(timeout=NET)
        failed = page.get_by_text(re.compile(r"analysis failed.*foreign"))
        failed.first.wait_for(timeout=NET)
        said = failed.first.inner_text()
        page.screenshot(path=str(SCREENSHOTS / "model-foreign.png"), full_page=True)
        # nothing broke: the run itself is analysed next, its load named and measured back
        choose(page, "Run", recorded.name)
        page.get_by_role("button", name="Analyse run").click(timeout=NET)
        back = page.get_by_text(re.compile(r"tip_payload.*declared \(50 g switched on"))
        back.first.wait_for(timeout=NET)
        measured = back.first.inner_text()
        page.screenshot(path=str(SCREENSHOTS / "model-declared-load.png"), full_page=True)
    assert "'other/2' is not 'tdcr-run/1'" in said and len(said) < 800, said
    assert "confirmed" in measured, measured
