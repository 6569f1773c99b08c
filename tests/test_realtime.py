"""The loop thread's scheduling (``app.live.realtime``): raised for the loop's thread; threads it
starts inherit it unless they make themselves ordinary, as the Start preparer does; zenoh's
tx/rx threads, which zenoh starts from threads of its own, are raised to it by name."""

import os
import subprocess
import sys

import pytest

PROBE = """
import os, sys, threading
from app.live.realtime import ordinary_scheduling, prioritise_this_thread

if sys.argv[1] == "no-fifo":  # a platform without SCHED_FIFO: the loop's thread gets a nice
    del os.SCHED_FIFO

started = os.getpriority(os.PRIO_PROCESS, 0)  # the nice the test was run at
got = prioritise_this_thread("auto")
seen = {}

def later(name, ordinary):
    if ordinary:
        ordinary_scheduling()
    seen[name] = (os.sched_getscheduler(0), os.getpriority(os.PRIO_PROCESS, 0))

for name, ordinary in (("inheriting", False), ("ordinary", True)):
    thread = threading.Thread(target=later, args=(name, ordinary))
    thread.start()
    thread.join()
print(got, "|", *seen["inheriting"], "|", *seen["ordinary"], "|", started)
"""


@pytest.mark.skipif(not hasattr(os, "sched_getscheduler"), reason="Linux scheduling only")
@pytest.mark.parametrize("platform", ["fifo", "no-fifo"])
def test_a_thread_of_the_loop_inherits_its_scheduling_unless_it_makes_itself_ordinary(platform):
    # started at a nice of 3 more than the suite's: an ordinary thread goes back to it
    out = subprocess.run([sys.executable, "-c", PROBE, platform], text=True,
                         capture_output=True, timeout=60, check=True,
                         preexec_fn=lambda: os.nice(3)).stdout
    got, inheriting, ordinary, started = (part.split() for part in out.strip().split("|"))
    # ordinary: the nice the process was started at (the suite may run under nice)
    assert (int(ordinary[0]), int(ordinary[1])) == (os.SCHED_OTHER, int(started[0])), out
    if got[0] == "SCHED_FIFO":
        assert int(inheriting[0]) == os.SCHED_FIFO, out
    elif " ".join(got).startswith("nice -10"):
        assert int(inheriting[1]) == -10, out
    else:
        pytest.skip(f"this machine allows neither SCHED_FIFO nor a lower nice: {out}")


BUS_PROBE = """
import os, threading, time
from app.live import realtime
from app.live.realtime import BusThreads, prioritise_this_thread

def named(name, ready, done):  # a thread the OS knows by ``name`` (as zenoh names its own)
    with open(f"/proc/self/task/{threading.get_native_id()}/comm", "w") as f:
        f.write(name)
    ready.put(threading.get_native_id())
    done.wait()

import queue
ready, done = queue.SimpleQueue(), threading.Event()
def start(name):
    threading.Thread(target=named, args=(name, ready, done), daemon=True).start()
    return ready.get()

# all started before the loop's thread is raised (a thread it starts later inherits its policy)
before = {name: start(name) for name in ("tx-0", "rx-1", "other-2")}
later = start("waiting-3")
got = prioritise_this_thread("fifo")
follower = BusThreads(10, period=0.05)
with open(f"/proc/self/task/{later}/comm", "w") as f:  # a link that comes up afterwards
    f.write("rx-2")
time.sleep(0.5)
policy = {name: os.sched_getscheduler(tid) for name, tid in (*before.items(), ("later", later))}
follower.close()
print(policy["tx-0"], policy["rx-1"], policy["other-2"], policy["later"], follower.raised)
done.set()
"""


@pytest.mark.skipif(not hasattr(os, "sched_getscheduler"), reason="Linux scheduling only")
def test_zenohs_tx_and_rx_threads_follow_the_loop_to_sched_fifo_and_no_others():
    result = subprocess.run([sys.executable, "-c", BUS_PROBE], text=True, capture_output=True,
                            timeout=60)
    if "SCHED_FIFO for the control loop was refused" in result.stderr:
        pytest.skip("this machine does not allow SCHED_FIFO")
    assert result.returncode == 0, result.stderr
    tx, rx, other, later, raised = map(int, result.stdout.split())
    assert (tx, rx, later) == (os.SCHED_FIFO,) * 3 and other == os.SCHED_OTHER, result.stdout
    assert raised == 3
