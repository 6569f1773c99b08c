"""What the live benchmarks share (``live_rate.py``, ``console_redraw.py``): a free loopback port,
the measurement window on a core's bus, and stopping a process with the ones it started."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Window:
    """Counts the core's states and keeps its statuses, from a peer on its bus."""

    def __init__(self, peer, state_key: str = "tdcr/state",
                 status_key: str = "tdcr/status") -> None:
        from app.wire.messages import Status, decode

        self.states, self.statuses = 0, []
        peer.subscribe(state_key, lambda key, payload: self._count())
        peer.subscribe(status_key, lambda key, payload: self.statuses.append(
            decode(payload, expect=Status)))

    def _count(self) -> None:
        self.states += 1

    def measure(self, seconds: float) -> str:
        """Listen ``seconds`` (after 2 s for the first statuses); the figures, in words."""
        return self.figures(seconds)["words"]

    def figures(self, seconds: float) -> dict:
        """Listen ``seconds`` (after 2 s for the first statuses): states received per second,
        control periods missed and their share, the core's cycle-start lateness since it
        started (ms: p50, p99, max; None where the driver paces the loop), the machine's load,
        and all of them in words (``words``)."""
        time.sleep(2.0)
        start, self.states = time.monotonic(), 0
        missed_before = self.statuses[-1].late_cycles if self.statuses else 0
        time.sleep(seconds)
        elapsed = time.monotonic() - start
        last = self.statuses[-1]
        missed = last.late_cycles - missed_before
        lateness = ("not measured (the driver paces the loop)" if last.lateness_ms is None else
                    "p50 {:.3f} ms, p99 {:.3f} ms, max {:.3f} ms".format(*last.lateness_ms))
        load = os.getloadavg()
        share = missed / (elapsed * last.rate_hz)
        words = (f"{elapsed:.0f} s: cycle start lateness since the core started {lateness}; "
                 f"{self.states / elapsed:.1f} states/s received, {missed} control periods "
                 f"missed ({share * 100:.3f} %); mode {last.mode.value}; load average "
                 f"{load[0]:.2f} / {load[1]:.2f} (1 / 5 min) on {os.cpu_count()} cores")
        return {"seconds": elapsed, "states_per_s": self.states / elapsed, "missed": missed,
                "share": share, "lateness_ms": last.lateness_ms, "mode": last.mode.value,
                "load": load, "words": words}


def cpu_steal() -> tuple[int, int]:
    """(steal, total) jiffies of the whole machine so far (/proc/stat): the share of time the
    hypervisor ran something else on these CPUs, which no scheduling inside can win back."""
    with open("/proc/stat") as f:
        fields = [int(x) for x in f.readline().split()[1:]]
    return fields[7], sum(fields[:8])


def threads_of(pid: int) -> dict[int, tuple[str, str, int]]:
    """The threads of process ``pid``: {thread id: (name, scheduling policy, CPU ticks used)}
    (/proc: a thread's comm, its stat's policy and utime + stime)."""
    policies = {0: "other", 1: "fifo", 2: "rr", 3: "batch", 5: "idle"}
    found = {}
    for task in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{task}/comm") as f:
                name = f.read().strip()
            with open(f"/proc/{pid}/task/{task}/stat") as f:
                stat = f.read().rsplit(")", 1)[1].split()
        except OSError:  # it ended meanwhile
            continue
        # after the comm: state is field 3; utime 14, stime 15, policy 41 (1-based, proc(5))
        found[int(task)] = (name, policies.get(int(stat[38]), stat[38]),
                            int(stat[11]) + int(stat[12]))
    return found


def thread_census(before: dict, after: dict, seconds: float) -> str:
    """The CPU share of each named group of a process's threads over ``seconds``, with their
    scheduling policies, in words (e.g. the loop, zenoh's tx/rx threads)."""
    tick = os.sysconf("SC_CLK_TCK")
    groups: dict[tuple[str, str], float] = {}
    for tid, (name, policy, used) in after.items():
        group = (name.rstrip("0123456789").rstrip("-") or name, policy)
        start = before.get(tid, (name, policy, 0))[2]
        groups[group] = groups.get(group, 0.0) + (used - start) / tick / seconds
    return ", ".join(f"{name} ({policy}) {share * 100:.1f} %" for (name, policy), share in
                     sorted(groups.items(), key=lambda item: -item[1]) if share > 0.0005)


def stop_with_children(process: subprocess.Popen) -> None:
    """Stop ``process`` and what it started (a console's core), by PID: the children are found
    while it still runs."""
    out = subprocess.run(["pgrep", "-P", str(process.pid)], capture_output=True, text=True)
    children = [int(pid) for pid in out.stdout.split()]
    process.terminate()
    try:
        process.wait(timeout=30)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
    for pid in children:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:  # it ended with its parent
            pass


CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking"]


def console_page(browser, port: int, wait_s: float = 300.0):
    """A new page of the console served on ``port``, once it serves (a console starts its
    server after its kernels load: a first run compiles them)."""
    page = browser.new_page()
    deadline = time.monotonic() + wait_s
    while True:
        try:
            page.goto(f"http://127.0.0.1:{port}", timeout=5000)
            return page
        except Exception:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)
