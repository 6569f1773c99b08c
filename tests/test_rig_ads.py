"""The rig's ADS transport against pyads' own ADS test server on loopback, alone and behind the
control-core process (``tdcr core --rig``). The server listens on 127.0.0.1 at ADS's fixed TCP
port 48898 (one test at a time on this machine: the others wait for it); the test is skipped
if that port is taken by something else. Every process is stopped by its PID."""

import fcntl
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np
import pytest

pyads = pytest.importorskip("pyads")
from pyads import constants  # noqa: E402
from pyads.testserver import AdsTestServer, AdvancedHandler, PLCVariable  # noqa: E402

from app.wire.bus import ZenohBus  # noqa: E402
from app.wire.messages import Mode, Reset, decode  # noqa: E402
from drivers.rig import load_rig  # noqa: E402
from drivers.rig.ads import AdsActuators  # noqa: E402
from drivers.rig.transports import ActuatorCommand  # noqa: E402
from processes import free_endpoint, operator, stop, wait_for  # noqa: E402

ADS_TCP_PORT = 48898
COUNTS = (1000, 2000, 3000, 4000)
RIG = """
[rig]
name = "loopback-plc"
rate = "60 Hz"

[ads]
ams_net_id = "127.0.0.1.1.1"
ams_port = 851
ip_address = "127.0.0.1"
timeout = "200 ms"

[ads.symbols]
setpoints = "GVL.aSetpoint"
enable = "GVL.bEnable"
heartbeat = "GVL.nHeartbeat"
counts = "GVL.aCounts"
forces = "GVL.aForce"
status = "GVL.nFault"

[scaling]
metres_per_count = "0.5 um"
newtons_per_unit = "1 N"

[tracker]
kind = "none"

[safety]
tension_max = "30 N"
hold_tension = "0.5 N"
settle_time = "0.2 s"
"""


class Setpoints(PLCVariable):
    """The setpoints, which the load cells then read: amplifiers that follow at once."""

    forces: PLCVariable | None = None

    def write(self, value: bytes, request=None) -> None:
        super().write(value, request)
        if self.forces is not None:
            self.forces.write(value, request)


def plc_handler() -> AdvancedHandler:
    """The PLC image the rig file names, with the types docs/hardware.md gives."""
    handler = AdvancedHandler()
    handler.add_variable(Setpoints("GVL.aSetpoint", struct.pack("<4d", *[0.0] * 4),
                                   constants.ADST_REAL64, "ARRAY [1..4] OF LREAL"))
    for name, value, ads_type, plc_type in (
            ("GVL.bEnable", struct.pack("<?", False), constants.ADST_BIT, "BOOL"),
            ("GVL.nHeartbeat", struct.pack("<I", 0), constants.ADST_UINT32, "UDINT"),
            ("GVL.aCounts", struct.pack("<4i", *COUNTS), constants.ADST_INT32,
             "ARRAY [1..4] OF DINT"),
            ("GVL.aForce", struct.pack("<4d", 0.5, 0.5, 0.5, 0.5), constants.ADST_REAL64,
             "ARRAY [1..4] OF LREAL"),
            ("GVL.nFault", struct.pack("<I", 0), constants.ADST_UINT32, "UDINT")):
        handler.add_variable(PLCVariable(name, value, ads_type, plc_type))
    handler.get_variable_by_name("GVL.aSetpoint").forces = handler.get_variable_by_name(
        "GVL.aForce")
    return handler


def symbol(handler: AdvancedHandler, name: str, fmt: str):
    return struct.unpack(fmt, handler.get_variable_by_name(name).value)


def _listening() -> bool:
    try:
        socket.create_connection(("127.0.0.1", ADS_TCP_PORT), timeout=0.2).close()
        return True
    except OSError:
        return False


@pytest.fixture
def ads_port():
    """ADS's fixed port for this test alone: a test that needs it on another xdist worker, or
    in another run of the suite on this machine, waits until this one is done (an exclusive
    lock on a file named after the port) instead of finding it taken and being skipped."""
    with open(Path(tempfile.gettempdir()) / f"tdcr-tests-ads-{ADS_TCP_PORT}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        yield ADS_TCP_PORT


@pytest.fixture
def plc(ads_port):
    with socket.socket() as probe:
        try:
            probe.bind(("127.0.0.1", ADS_TCP_PORT))
        except OSError:
            pytest.skip(f"127.0.0.1:{ADS_TCP_PORT} (ADS) is taken")
    handler = plc_handler()
    server = AdsTestServer(handler=handler, ip_address="127.0.0.1", port=ADS_TCP_PORT,
                           logging=False)
    server.start()
    wait_for(_listening, timeout=5.0, what="the ADS test server")  # it listens in its thread
    try:
        yield server, handler
    finally:
        server.stop()
        server.join(timeout=5)


@pytest.fixture
def rig_file(tmp_path):
    path = tmp_path / "loopback.toml"
    path.write_text(RIG, encoding="utf-8")
    return path


def test_ads_transport_writes_and_reads_the_named_symbols(plc, rig_file):
    _, handler = plc
    actuators = AdsActuators(load_rig(rig_file).ads)
    try:
        actuators.write(ActuatorCommand(setpoints=np.array([1.5, 0.0, 2.5, 0.0]), enable=True,
                                        heartbeat=7))
        assert symbol(handler, "GVL.aSetpoint", "<4d") == (1.5, 0.0, 2.5, 0.0)
        assert symbol(handler, "GVL.bEnable", "<?") == (True,)
        assert symbol(handler, "GVL.nHeartbeat", "<I") == (7,)
        sample = actuators.read()
        assert sample.counts.tolist() == list(COUNTS)
        assert sample.forces.tolist() == [1.5, 0.0, 2.5, 0.0]  # this image's cells follow
        assert sample.status == 0 and sample.velocities is None
    finally:
        actuators.close()


@pytest.fixture
def rig_core(plc, rig_file, tmp_path):
    """``tdcr core --rig`` on the loopback PLC; a console's bus to it. Stopped by PID."""
    endpoint = free_endpoint()
    with open(tmp_path / "core.log", "w") as log:  # a file, not a pipe nobody reads
        process = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "core", "--rig", str(rig_file), "--listen",
             endpoint, "--record", str(tmp_path / "runs")],
            stdout=log, stderr=subprocess.STDOUT, text=True)
    console = ZenohBus(connect=endpoint)
    try:
        yield process, console, plc
    finally:
        console.close()
        stop(process)


def _watch(console):
    statuses, alive = [], threading.Event()
    console.subscribe("tdcr/status", lambda key, payload: statuses.append(decode(payload)))
    console.watch_alive("tdcr/alive/core/*", lambda key, up: alive.set() if up else None)
    return statuses, alive


def test_the_core_drives_the_plc_and_leaves_it_disabled_when_stopped(rig_core):
    process, console, (_, handler) = rig_core
    statuses, alive = _watch(console)
    wait_for(alive.is_set, timeout=300.0, what="the core", process=process)
    wait_for(lambda: statuses and statuses[-1].mode == Mode.IDLE
             and statuses[-1].driver.startswith("rig loopback-plc"), timeout=300.0,
             what="IDLE on the rig", process=process)
    assert statuses[-1].rate_hz == 60.0
    beat = symbol(handler, "GVL.nHeartbeat", "<I")[0]
    wait_for(lambda: symbol(handler, "GVL.nHeartbeat", "<I")[0] >= beat + 30, timeout=120.0,
             what="the heartbeat", process=process)  # written every cycle
    assert symbol(handler, "GVL.bEnable", "<?") == (True,)
    assert min(symbol(handler, "GVL.aSetpoint", "<4d")) >= 0.0
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=60) == 0
    assert symbol(handler, "GVL.aSetpoint", "<4d") == (0.0,) * 4
    assert symbol(handler, "GVL.bEnable", "<?") == (False,)


def test_a_lost_plc_is_a_fault_and_a_reset_without_it_stays_one(rig_core):
    process, console, (server, _) = rig_core
    console.declare_alive("tdcr/alive/console/test")  # (long before it takes control)
    statuses, alive = _watch(console)
    wait_for(alive.is_set, timeout=300.0, what="the core", process=process)
    # IDLE after the start-up reset's hold (the mode is IDLE during the hold too: stopping the
    # PLC then fails the reset, not the cycles)
    wait_for(lambda: statuses and statuses[-1].mode == Mode.IDLE
             and not statuses[-1].message.startswith("resetting"), timeout=300.0,
             what="IDLE after the hold", process=process)
    server.stop()
    wait_for(lambda: statuses[-1].mode == Mode.FAULT, timeout=60.0, what="the fault",
             process=process)
    assert "actuators:" in statuses[-1].message
    operator(console)(Reset())
    wait_for(lambda: "driver reset failed" in statuses[-1].message, timeout=120.0,
             what="the failed reset", process=process)
    assert statuses[-1].mode == Mode.FAULT
    assert process.poll() is None  # the core itself goes on, safe, for the next Reset


@pytest.mark.parametrize("old, new, match", [
    ('counts = "GVL.aCounts"', 'counts = "GVL.aCount"', "'GVL.aCount' \\(ads.symbols.counts\\)"),
    ('status = "GVL.nFault"', 'status = "GVL.aForce"', "'GVL.aForce' \\(ads.symbols.status\\) "
                                                        "has 4 value"),
])
@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")  # the
# test server's handler thread dies on an unknown symbol (a real PLC answers with an error)
def test_a_missing_or_misshapen_symbol_is_named_at_connect(plc, tmp_path, old, new, match):
    path = tmp_path / "typo.toml"
    path.write_text(RIG.replace(old, new), encoding="utf-8")
    _, handler = plc
    with pytest.raises(ConnectionError, match=match):
        AdsActuators(load_rig(path).ads)
    assert symbol(handler, "GVL.bEnable", "<?") == (False,)  # nothing was enabled


# -- the soft PLC: the whole chain over ADS ---------------------------------------------------

@pytest.fixture
def soft_plc(ads_port, tmp_path):
    """``tdcr soft-plc`` (the ideal plant behind the bundled soft-plc rig), stopped by PID."""
    with socket.socket() as probe:
        try:
            probe.bind(("127.0.0.1", ADS_TCP_PORT))
        except OSError:
            pytest.skip(f"127.0.0.1:{ADS_TCP_PORT} (ADS) is taken")
    with open(tmp_path / "plc.log", "w") as log:
        process = subprocess.Popen([sys.executable, "-m", "app.cli", "soft-plc", "--plant",
                                    "ideal"], stdout=log, stderr=subprocess.STDOUT)
    try:
        wait_for(lambda: _listening() or process.poll() is not None, timeout=60.0,
                 what="the soft PLC")
        assert process.poll() is None, (tmp_path / "plc.log").read_text()
        yield process
    finally:
        stop(process)


def _analysed_and_corrected_on_the_rig(path, tmp_path, send, statuses, states, core):
    """Issue 23 on ``--rig``: the run analysed as the console's Model tab does it (no tracker:
    the force channel only), then a corrected model sent to the core, in force for the next
    run, whose log says so. The soft PLC's arm has a backbone damping the model does not
    declare (``ARM_DAMPING``) and acts a PLC cycle or two late; on one circle the analysis does
    not tell the two apart (``unexplained``, both named as qualifying), so the model sent is
    the one with the PLC's damping the test knows."""
    from app.console.analysis import AnalysisJob
    from app.records.runlog import read_run
    from app.wire.messages import Start, UseModel
    from drivers.rig.soft_plc import ARM_DAMPING

    job = AnalysisJob(path, tmp_path / "analysis")
    job.start()
    try:
        wait_for(lambda: not job.snapshot().running, timeout=900.0, what="the analysis")
    finally:
        job.stop()
    answer = job.snapshot()
    assert answer.error is None and answer.report["remainder"]["kinematic"]["has_skill"] is False
    qualified = {c["effect"] for c in answer.report["candidates"] if c["qualifies"]}
    assert "backbone_damping" in qualified, answer.report["candidates"]
    name = "soft-plc-damped"
    send(UseModel(name=name, effects={"backbone_damping": float(ARM_DAMPING)}))
    wait_for(lambda: statuses and statuses[-1].model == name, timeout=60.0,
             what="the corrected model in force", process=core)
    wait_for(lambda: (send(Start(controller="AFSMC-RA", trajectory="circle", period=6.0,
                                 cycles=1)),
                      states[-1].mode not in (Mode.IDLE, Mode.HOLD))[1], timeout=60.0,
             what="the second start", process=core)
    wait_for(lambda: states[-1].mode == Mode.HOLD, timeout=300.0, what="the second run's end",
             process=core)
    second = max((tmp_path / "runs").glob("*.csv"))
    assert second != path and read_run(second).sidecar["model"] == name
    assert read_run(second).robot.effects.backbone_damping == ARM_DAMPING


def test_a_run_through_the_soft_plc_tracks_and_a_killed_core_trips_its_watchdog(soft_plc,
                                                                                tmp_path):
    from app.wire.messages import Start, State
    from app.records.runlog import read_run
    from control_core import load_robot, tip_position

    endpoint = free_endpoint()
    with open(tmp_path / "core.log", "w") as log:
        core = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "core", "--rig", "soft-plc", "--listen", endpoint,
             "--record", str(tmp_path / "runs")], stdout=log, stderr=subprocess.STDOUT)
    console = ZenohBus(connect=endpoint)
    try:
        statuses, alive = _watch(console)
        states: list[State] = []
        console.subscribe("tdcr/state", lambda key, payload: states.append(decode(payload)))
        console.declare_alive("tdcr/alive/console/test")
        # safety nets, not budgets: a core that dies fails the wait at once
        wait_for(alive.is_set, timeout=300.0, what="the core", process=core)
        try:
            wait_for(lambda: states and states[-1].mode == Mode.IDLE, timeout=300.0,
                     what="IDLE after the hold", process=core)
        except AssertionError:
            raise AssertionError(f"not IDLE: {[s.message for s in statuses][-3:]}") from None
        send = operator(console)
        wait_for(lambda: (send(Start(controller="AFSMC-RA", trajectory="circle", period=10.0,
                                     cycles=1)),
                          states[-1].mode != Mode.IDLE)[1], timeout=60.0, what="the start",
                 process=core)
        wait_for(lambda: states[-1].mode == Mode.HOLD, timeout=300.0, what="the run's end",
                 process=core)
        assert all(min(s.command) >= 0.0 for s in states)
        (path,) = (tmp_path / "runs").glob("*.csv")
        run = read_run(path)
        robot = load_robot("experiment")
        tips = np.array([tip_position(robot, q) for q in run.q])  # no tracker: the model's tip
        error = np.sqrt(np.mean(np.sum((tips - run.tip_desired) ** 2, axis=1)))
        # tracked, over real ADS: about 1.1 mm on the 10 s circle, idle or with both cores busy
        # (the 6 s circle erred 1.8-2.0 mm, at the bound even on an idle machine)
        assert len(run) > 60 * 10 and error < 2e-3, error
        _analysed_and_corrected_on_the_rig(path, tmp_path, send, statuses, states, core)
        core.kill()  # no close, no last write: only the PLC's watchdog is left
        core.wait(timeout=10)
        plc = AdsActuators(load_rig("soft-plc").ads)
        try:
            wait_for(lambda: plc.read().status == 1, timeout=5.0, what="the watchdog")
            wait_for(lambda: plc.read().forces.max() < 0.05, timeout=5.0, what="no force")
        finally:
            plc.close()
    finally:
        console.close()
        stop(core)
