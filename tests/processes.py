"""Loopback ports and the processes the tests start (always stopped by PID)."""

import contextlib
import os
import signal
import socket
import subprocess
import sys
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


def children_of(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(line) for line in out.split()]


def stop_with_children(process: subprocess.Popen) -> None:
    """Kill ``process`` and the processes it started (a console's core), by PID: the children
    are found while it still runs, so one that outlives it (re-parented) is still stopped."""
    children = children_of(process.pid) if process.poll() is None else []
    stop(process)
    for pid in children:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:  # it ended with its console
            pass


@contextlib.contextmanager
def cpu_hogs(count: int):
    """``count`` CPU-bound processes at ordinary priority (a busy machine) while the block
    runs, stopped by PID after it."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]
    try:
        yield hogs
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()


def wait_for(condition, timeout=20.0, what="condition", process=None):
    """Poll ``condition`` until it holds: never a fixed sleep (LIBRARY-NOTES). With
    ``process``, fail as soon as it has exited (its output in the message), so ``timeout`` can be
    a generous safety net for a busy machine rather than a budget the process must meet."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return
        if process is not None and process.poll() is not None:
            output = process.stdout.read()[-2000:] if process.stdout is not None else ""
            raise AssertionError(f"the process exited ({process.returncode}) while waiting for "
                                 f"{what}: {output}")
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def operator(bus, name: str = "test", key: str = "tdcr/command", *, token: bool = False):
    """Take control of the core on ``bus`` as console ``name`` (its liveliness token's name;
    ``token``: declare that token first - on an in-process bus, where it arrives in order) and
    return a ``send(command)`` that publishes commands as that console's."""
    import msgspec

    from app.wire.messages import TakeControl, encode

    if token:
        bus.declare_alive(f"{key.rsplit('/', 1)[0]}/alive/console/{name}")
    def send(command) -> None:
        bus.publish(key, encode(msgspec.structs.replace(command, console=name)))
    send(TakeControl())
    return send


def start_core(folder, *options: str, stdout=subprocess.PIPE,
               preexec_fn=None) -> tuple[subprocess.Popen, str]:
    """``tdcr core`` on the ideal plant on a free loopback endpoint, recording into
    ``folder/runs``, with further ``options``; its output to ``stdout`` (a pipe by default: the
    caller reads it, or not); the caller stops it by PID (``stop``)."""
    endpoint = free_endpoint()
    process = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "core", "--listen", endpoint, "--plant", "ideal",
         "--record", str(folder / "runs"), *options],
        stdout=stdout, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
        preexec_fn=preexec_fn)
    return process, endpoint
