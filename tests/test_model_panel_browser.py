"""The console's Model tab in a real headless browser, on the MuJoCo arm (a plant nobody here
wrote, whose tip sits below the CC arc): the live health shows a kinematic residual beyond its
noise band during a run, "Analyse run" gives an answer, "Use corrected model" and a second run
show a lower tracking error, and the page's numbers are the run logs' own."""

import re
import subprocess
import sys

import numpy as np
import pytest

from app.records.runlog import read_run
from processes import free_port, stop_with_children
from test_console_browser import CHROMIUM, SCREENSHOTS, opened

playwright = pytest.importorskip("playwright.sync_api")
pytest.importorskip("mujoco")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium")
NET = 600_000  # ms: safety nets on a busy 2-core machine, not budgets


@pytest.fixture
def console(tmp_path):
    port, bus = free_port(), f"tcp/127.0.0.1:{free_port()}"
    process = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "console", "--port", str(port), "--bus", bus,
         "--plant", "mujoco", "--record", str(tmp_path / "runs"), "--name", "station-m"],
        stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    try:
        yield f"http://127.0.0.1:{port}", tmp_path / "runs"
    finally:
        stop_with_children(process)


def run_once(page) -> None:
    page.get_by_role("button", name="Start").click(timeout=NET)
    page.get_by_text(re.compile(r"^RUNNING - ")).first.wait_for(timeout=NET)
    page.get_by_text(re.compile(r"^HOLD - ")).first.wait_for(timeout=NET)


def log_rmse_mm(path) -> float:
    run = read_run(path)
    both = np.all(np.isfinite(run.tip), axis=1) & np.all(np.isfinite(run.tip_desired), axis=1)
    return 1e3 * float(np.sqrt(np.mean(np.sum((run.tip - run.tip_desired)[both] ** 2, axis=1))))


def test_the_model_tab_closes_the_loop_on_the_mujoco_arm(console):
    url, runs = console
    with playwright.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=[
            "--no-sandbox", "--disable-gpu", "--disable-background-networking"])
        try:
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            opened(page, url)
            page.get_by_text(re.compile(r"^IDLE - ")).first.wait_for(timeout=NET)
            page.get_by_role("button", name="Take control").click(timeout=NET)
            page.get_by_text("you are in control").wait_for(timeout=NET)
            page.get_by_label("Period (s)").fill("8")
            page.get_by_label("Cycles").fill("1")
            page.get_by_role("tab", name="Model").click(timeout=NET)
            page.get_by_role("button", name="Start").click(timeout=NET)
            page.get_by_text(re.compile(r"^RUNNING - ")).first.wait_for(timeout=NET)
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
        finally:
            browser.close()
    before, after = (float(x) for x in re.findall(r"(\d+\.\d\d) mm", text))
    assert after < before, text
    first, second = sorted(runs.glob("*.csv"))
    assert read_run(second).sidecar["model"].endswith("corrected")
    # the page's figures are the run logs' (to their two decimals; a state the bus dropped
    # moves the page's by far less)
    assert (before, after) == pytest.approx((log_rmse_mm(first), log_rmse_mm(second)), abs=0.02)
