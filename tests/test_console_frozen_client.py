"""A frozen browser must not slow the loop (issue: updates coalesced, the core keeps its rate).

`tdcr console` with its own core on loopback; one websocket client completes viser's handshake
and then never reads (a frozen tab: its TCP window fills), another reads as a page would. While
a run goes on, the reading client keeps getting updates, and the console's memory does not
grow with what the frozen client has not taken. (The core is a process of its own, which the
console's websockets cannot block; its rate under several browsers is bench/console_redraw.py's
to measure.)
"""

import base64
import os
import socket
import subprocess
import sys
import threading

import pytest
import viser
from processes import free_port, operator, stop_with_children, wait_for

from app.wire.bus import ZenohBus
from app.wire.messages import Mode, Start, State, Status, decode

websockets_sync = pytest.importorskip("websockets.sync.client")
from websockets.exceptions import ConnectionClosed  # noqa: E402 (viser's own dependency)
SUBPROTOCOL = f"viser-v{viser.__version__}"  # viser refuses a client of another version


def frozen_client(port: int) -> socket.socket:
    """A websocket client that shakes hands and then reads nothing, with a small receive
    buffer (a frozen tab): what the server sends it piles up on the server's side."""
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                  f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                  f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n")
                 .encode())
    reply = b""
    while b"\r\n\r\n" not in reply:
        reply += sock.recv(1)  # the handshake only, byte by byte: nothing after it is read
    assert reply.startswith(b"HTTP/1.1 101"), reply[:200]
    return sock


def resident_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmRSS:"))


def page_served(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=1.0):
            return True
    except OSError:
        return False


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads /proc")
def test_a_frozen_client_neither_slows_the_core_nor_grows_the_console(tmp_path):
    port, bus = free_port(), f"tcp/127.0.0.1:{free_port()}"
    console = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "console", "--port", str(port), "--bus", bus,
         "--plant", "ideal", "--record", str(tmp_path / "runs")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    peer = frozen = None
    received, received_bytes, reading = [0], [0], threading.Event()
    try:
        peer = ZenohBus(connect=bus)
        states, statuses = [], []
        peer.subscribe("tdcr/state", lambda key, payload: states.append(
            decode(payload, expect=State)))
        peer.subscribe("tdcr/status", lambda key, payload: statuses.append(
            decode(payload, expect=Status)))
        wait_for(lambda: statuses and page_served(port), timeout=300.0,
                 what="the core's status and the page", process=console)
        frozen = frozen_client(port)

        def read_as_a_page() -> None:
            with websockets_sync.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL],
                                         max_size=None) as page:
                while not reading.is_set():
                    try:
                        message = page.recv(timeout=0.5)
                        received[0] += 1
                        received_bytes[0] += len(message)
                    except TimeoutError:
                        pass
                    except ConnectionClosed:  # the console ended
                        return
        reader = threading.Thread(target=read_as_a_page, daemon=True)
        reader.start()
        send = operator(peer, "frozen-test", token=True)
        send(Start(trajectory="circle", period=10.0, cycles=3))
        wait_for(lambda: states and states[-1].mode == Mode.RUNNING, timeout=300.0,
                 what="the run", process=console)
        # the measurement: 20 s of the run (events: the states' own clock)
        memory_before = resident_kib(console.pid)
        start_t, count_before, bytes_before = states[-1].t, received[0], received_bytes[0]
        wait_for(lambda: states[-1].t - start_t > 20.0, timeout=600.0,
                 what="20 s of the run", process=console)
        pages, page_kib = received[0] - count_before, (received_bytes[0] - bytes_before) / 1024
        growth = resident_kib(console.pid) - memory_before
        waiting = len(frozen.recv(1 << 20, socket.MSG_PEEK | socket.MSG_DONTWAIT))
    finally:
        reading.set()
        if frozen is not None:
            frozen.close()
        if peer is not None:
            peer.close()
        stop_with_children(console)  # and the core it started
    print(f"page messages {pages} ({page_kib:.0f} KiB), console growth {growth} KiB, "
          f"{waiting} bytes waiting")
    assert waiting > 0  # the server did send to the frozen client, which took none of it
    # a console blocked on the frozen client would stop the page's updates altogether
    assert pages > 20 * 5, pages  # the reading page kept getting redraws (10 Hz, coalesced)
    # The frozen client was sent what the page was (one stream to both): a console that kept
    # it all would grow by about page_kib. Half of it leaves room for the allocator's noise.
    assert page_kib > 4 * 1024, page_kib  # (else the bound below would say nothing)
    assert growth < 0.5 * page_kib, (growth, page_kib)
