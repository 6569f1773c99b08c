"""The loop thread's scheduling (``app.live.realtime``): raised for the loop's thread; threads it
starts inherit it (zenoh's link threads, on purpose) unless they make themselves ordinary, as
the Start preparer does."""

import os
import subprocess
import sys

import pytest

PROBE = """
import os, threading
from app.live.realtime import ordinary_scheduling, prioritise_this_thread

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
print(got, "|", *seen["inheriting"], "|", *seen["ordinary"])
"""


@pytest.mark.skipif(not hasattr(os, "sched_getscheduler"), reason="Linux scheduling only")
def test_a_thread_of_the_loop_inherits_its_scheduling_unless_it_makes_itself_ordinary():
    out = subprocess.run([sys.executable, "-c", PROBE], text=True, capture_output=True,
                         timeout=60, check=True).stdout
    got, inheriting, ordinary = (part.split() for part in out.strip().split("|"))
    assert (int(ordinary[0]), int(ordinary[1])) == (os.SCHED_OTHER, 0), out
    if "SCHED_FIFO" in " ".join(got):
        assert int(inheriting[0]) == os.SCHED_FIFO, out
    elif "nice -10" in " ".join(got):
        assert int(inheriting[1]) == -10, out
    else:
        pytest.skip(f"this machine allows neither SCHED_FIFO nor a lower nice: {out}")
