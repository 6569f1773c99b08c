"""The console in a real headless browser: `tdcr console` (with its own control core) on
loopback, driven through the page as an operator would. Skipped where no chromium is installed
(`.ci/run` installs Debian's)."""

import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from processes import children_of, free_port, stop, stop_with_children, wait_for

playwright = pytest.importorskip("playwright.sync_api")
CHROMIUM = shutil.which("chromium")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium")


def alive(pid: int) -> bool:
    return subprocess.run(["kill", "-0", str(pid)], capture_output=True).returncode == 0


@pytest.fixture
def console(tmp_path):
    port, bus = free_port(), f"tcp/127.0.0.1:{free_port()}"
    process = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "console", "--port", str(port), "--bus", bus,
         "--plant", "ideal", "--record", str(tmp_path / "runs"), "--name", "station-a"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        yield process, f"http://127.0.0.1:{port}", tmp_path / "runs", bus
    finally:
        stop_with_children(process)  # the console and the core it started


SCREENSHOTS = Path(os.environ.get("TDCR_SCREENSHOTS", tempfile.gettempdir()))
INSIDES = ["switching term W_hat, SMC: W sgn(s) (N)",
           "friction: f_hat and the simulator's (dashed) (N)", "sliding variable s (mm/s)",
           "F_d (N), the force before Eq. 12"]
# every chart of the page by its title: its data, series by series (x first)
CHARTS = """() => Object.fromEntries(Object.values(window.__viserTestpoints?.uplots ?? {})
    .map(({chart}) => [chart.root.querySelector('.u-title')?.innerText,
                       chart.data.map(column => Array.from(column))]))"""
GROWN = """([title, level]) => { const charts = (""" + CHARTS + """)();
    return charts[title] && charts[title].slice(1).some(s => s.some(v => Math.abs(v) > level)); }"""
PLOTTED = """([titles, rows]) => { const charts = (""" + CHARTS + """)();
    return titles.every(title => charts[title] && charts[title][0].length >= rows); }"""


def test_operator_starts_a_run_and_stops_it_from_the_page(console):
    process, url, runs, bus = console
    second_port = free_port()
    second = subprocess.Popen(  # a further console on the running core (no core of its own)
        [sys.executable, "-m", "app.cli", "console", "--no-core", "--port", str(second_port),
         "--bus", bus, "--name", "station-b"], stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT)
    second_url = f"http://127.0.0.1:{second_port}"
    try:
        _operate(process, url, runs, second_url, bus)
    finally:
        stop(second)


def opened(page, url: str) -> None:
    """Load ``url`` once its console serves it (generous safety nets, not budgets: a busy
    2-core machine may take minutes)."""
    deadline = time.monotonic() + 300.0
    while True:
        try:
            page.goto(url, timeout=5000)
            return
        except playwright.Error:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


def tip_speeds_after(bus: str, press, robot: str = "experiment"
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Listen to the core's states on ``bus``, call ``press()`` (the E-stop), and return the
    tip's speed (m/s, from the encoders' q) over the RELAXED states before and from 2 s after
    the stop (5 s of them, waited for as events)."""
    from app.wire.bus import ZenohBus
    from app.wire.messages import Mode, State, decode
    from control_core import load_robot, tip_position

    arm, relaxed = load_robot(robot), []
    peer = ZenohBus(connect=bus)
    try:
        def on_state(key, payload):
            state = decode(payload, expect=State)
            if state.mode == Mode.RELAXED:
                relaxed.append((state.t, np.array(state.q)))
        peer.subscribe("tdcr/state", on_state)
        press()
        wait_for(lambda: len(relaxed) > 1 and relaxed[-1][0] - relaxed[0][0] > 5.0,
                 timeout=300.0, what="5 s of states after the emergency stop")
    finally:
        peer.close()
    relaxed = relaxed[:]  # once: a callback under way at the close may still append
    t = np.array([r[0] for r in relaxed])
    tips = np.array([tip_position(arm, q) for _, q in relaxed])
    speed = np.linalg.norm(np.diff(tips, axis=0), axis=1) / np.diff(t)
    after = t[1:] - t[0] >= 2.0
    return speed[~after], speed[after]


def choose(page, label: str, option: str) -> None:
    """Pick ``option`` in the select ``label``. A redraw of the page (the status, 10 Hz plots)
    may close the open dropdown before the click lands, the more so on a busy machine: open it
    again until the choice is made (a safety net, not a budget)."""
    deadline = time.monotonic() + 300.0
    select = page.get_by_label(label, exact=True)
    while True:
        select.click(timeout=300_000)
        try:  # (a busy machine's page may take seconds to render the frames "stable" needs)
            page.get_by_role("option", name=option, exact=True).click(timeout=30_000)
            break
        except playwright.Error:
            # a click may land and its acknowledgement still come late (a software-rendered
            # page on a busy machine): then the choice is made, and opening the dropdown
            # again would only repeat it
            if select.input_value(timeout=60_000) == option:
                break
            if time.monotonic() > deadline:
                raise
    playwright.expect(page.get_by_label(label, exact=True)).to_have_value(option)


def _operate(process, url, runs, second_url, bus):
    with playwright.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=[
            "--no-sandbox", "--disable-gpu", "--disable-background-networking"])
        try:
            page = browser.new_page()
            opened(page, url)
            # the status line starts with the mode in capitals (case-sensitive: the page also
            # says "WebGL is running in software mode")
            def mode(name, timeout):
                page.get_by_text(re.compile(rf"^{name} - ")).first.wait_for(timeout=timeout)

            mode("IDLE", 300_000)
            start = page.get_by_role("button", name="Start")
            assert start.is_disabled()  # no console in control yet
            # the core's message, time-stamped on this machine's clock and aged
            page.get_by_text(re.compile(r"\d\d:\d\d:\d\d: started")).first.wait_for(
                timeout=60_000)
            page.get_by_text("this station: station-a").first.wait_for(timeout=60_000)
            page.get_by_role("button", name="Take control").click(timeout=300_000)
            page.get_by_text("you are in control").wait_for(timeout=60_000)
            # in IDLE only what IDLE takes: Start, Jog; not Stop, not Reset
            playwright.expect(start).to_be_enabled(timeout=60_000)
            assert page.get_by_role("button", name="Stop", exact=True).is_disabled()
            assert page.get_by_role("button", name="Reset").is_disabled()
            assert page.get_by_role("button", name="Jog to offset").is_enabled()
            assert page.get_by_role("button", name="Take control").is_disabled()
            page.get_by_text("in force: no load").wait_for(timeout=60_000)
            # a second console on the same core, in a second browser: it watches
            watcher = browser.new_page()
            opened(watcher, second_url)
            watcher.get_by_text(re.compile(r"^station station-a is in control")).first.wait_for(
                timeout=120_000)
            watcher.get_by_text(re.compile(r"this station: station-b")).first.wait_for(
                timeout=60_000)
            assert watcher.get_by_role("button", name="Start").is_disabled()
            assert watcher.get_by_role("button", name="Take control").is_enabled()
            assert watcher.get_by_role("button", name="Release control").is_disabled()
            assert watcher.get_by_role("button", name="EMERGENCY STOP").is_enabled()
            watcher.screenshot(path=str(SCREENSHOTS / "watcher.png"), full_page=True,
                                  timeout=180_000)
            # (enabled by the same redraw that said so, but its message may arrive later)
            playwright.expect(start).to_be_enabled(timeout=60_000)
            assert page.get_by_role("button", name="Release control").is_enabled()
            start.click(timeout=300_000)
            mode("RUNNING", 120_000)
            playwright.expect(page.get_by_role("button", name="Stop", exact=True)).to_be_enabled(
                timeout=60_000)
            assert start.is_disabled()  # (a Start is refused while running)
            # each plot's latest values below it, against the run's own time
            page.get_by_text(re.compile(r"^run time \d+\.\d s: T1 ")).wait_for(timeout=60_000)
            # the controller's insides, from the page's own charts (viser's uPlot testpoints):
            # every plot has data over the same window, and the adaptive terms move
            page.wait_for_function(PLOTTED, arg=[INSIDES, 120], timeout=120_000)
            charts = page.evaluate(CHARTS)
            assert set(INSIDES) <= set(charts), charts.keys()
            for title in INSIDES:
                t, *series = charts[title]
                assert t[-1] - t[0] > 1.0, title  # a second or more of the run
                assert all(max(s) - min(s) > 0.0 for s in series), title  # they move
            # a 100 g load switched on (the paper's Fig. 9): W_hat grows to hold it
            switching = INSIDES[0]
            before = max(abs(v) for series in charts[switching][1:] for v in series)
            choose(page, "Tip load", "100 g")
            page.get_by_role("button", name="Apply load").click(timeout=300_000)
            page.get_by_text("in force: 100 g (constant)").wait_for(timeout=60_000)
            page.wait_for_function(GROWN, arg=[switching, 3.0 * before], timeout=120_000)
            page.screenshot(path=str(SCREENSHOTS / "running.png"), full_page=True,
                                  timeout=180_000)
            # the load off again, then the emergency stop (category 1, a ramp): the simulated
            # arm is at rest within 2 s (it has the live simulator's structural damping). With
            # the 100 g still hung on, the released arm falls under it at the ramp's end and
            # still swings at up to about 20 mm/s 2 s after the stop (the damping ratio falls as
            # 1 / sqrt(m) with the payload): that stop is not what this checks.
            choose(page, "Tip load", "0 g")
            page.get_by_role("button", name="Apply load").click(timeout=300_000)
            page.get_by_text(re.compile(r"load off from t = ")).first.wait_for(timeout=120_000)
            page.get_by_text("in force: no load").wait_for(timeout=60_000)
            stopping, rest = tip_speeds_after(
                bus, page.get_by_role("button", name="EMERGENCY STOP").click)
            assert stopping.max() > 5e-3  # it was moving (the check below can fail)
            assert rest.size > 60 and rest.max() < 1e-3, rest.max()
            mode("RELAXED", 60_000)
            reset = page.get_by_role("button", name="Reset")
            playwright.expect(reset).to_be_enabled(timeout=60_000)  # after the E-stop only
            assert start.is_disabled() and page.get_by_role("button", name="Stop", exact=True).is_disabled()
            assert page.get_by_role("button", name="Jog to offset").is_disabled()
            page.screenshot(path=str(SCREENSHOTS / "relaxed.png"), timeout=180_000)
            reset.click(timeout=300_000)
            mode("IDLE", 60_000)
        except Exception:  # what the page said when it failed, for whoever reads the log
            print("page text at the failure:\n" + page.inner_text("body")[:3000])
            raise
        finally:
            browser.close()
    core = children_of(process.pid)
    assert len(core) == 1
    process.send_signal(signal.SIGTERM)  # the console stops its core, by PID, before it ends
    assert process.wait(timeout=60) == 0
    deadline = time.monotonic() + 60.0
    while alive(core[0]) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not alive(core[0])
    assert len(list(runs.glob("*.csv"))) == 1  # the run that the E-stop ended was recorded
