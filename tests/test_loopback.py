"""Every server the project starts listens on 127.0.0.1 by default: the console's page, the
Zenoh endpoint of the core, and the live Rerun stream."""

import shutil
import subprocess

import pytest

from app.wire.bus import MemoryBus, ZenohBus
from app.console.console import Console
from app.wire.messages import State
from control_core import load_robot
from processes import free_port

pytestmark = pytest.mark.skipif(shutil.which("ss") is None, reason="needs ss (iproute2)")


def listening_addresses(port: int) -> set[str]:
    out = subprocess.run(["ss", "-ltnH"], capture_output=True, text=True, check=True).stdout
    return {line.split()[3].rsplit(":", 1)[0] for line in out.splitlines()
            if line.split()[3].rsplit(":", 1)[1] == str(port)}


def test_console_core_bus_and_rerun_stream_listen_on_loopback_only():
    robot = load_robot("experiment")
    bus_port, page_port, rerun_port = free_port(), free_port(), free_port()
    core_bus = ZenohBus(listen=f"tcp/127.0.0.1:{bus_port}")
    console = Console(robot, MemoryBus(), port=page_port, rerun_port=rerun_port)
    try:
        console.rerun.add(State(q=(-1e-3, 0.0), tip=(0.01, 0.0), tip_desired=(0.01, 0.0)))
        console.rerun.flush(force=True)
        for port in (bus_port, console.port, rerun_port):
            assert listening_addresses(port) == {"127.0.0.1"}, port
    finally:
        console.close()
        core_bus.close()
