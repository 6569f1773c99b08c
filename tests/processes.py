"""Loopback ports and the processes the tests start (always stopped by PID)."""

import socket
import subprocess
import time


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def stop(process: subprocess.Popen) -> None:
    """Kill ``process`` if it still runs, reap it and close its output pipe."""
    if process.poll() is None:
        process.kill()
    process.wait(timeout=10)
    if process.stdout is not None:
        process.stdout.close()


def wait_for(condition, timeout=20.0, what="condition"):
    """Poll ``condition`` until it holds: never a fixed sleep (LIBRARY-NOTES)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")
