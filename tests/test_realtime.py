"""The loop thread's scheduling (``app.live.realtime``): what it raises, it raises for the loop's
thread alone; threads started afterwards (zenoh's callbacks, the Start preparer) are ordinary."""

import os
import subprocess
import sys

import pytest

PROBE = """
import os, threading
from app.live.realtime import prioritise_this_thread

got = prioritise_this_thread({policy!r})
seen = {{}}

def later():
    seen["policy"] = os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
    seen["nice"] = os.getpriority(os.PRIO_PROCESS, 0)

thread = threading.Thread(target=later)
thread.start()
thread.join()
mine = os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
print(got, "|", mine, os.getpriority(os.PRIO_PROCESS, 0), "|", seen["policy"], seen["nice"])
"""


@pytest.mark.skipif(not hasattr(os, "sched_getscheduler"), reason="Linux scheduling only")
def test_only_the_loops_thread_gets_the_raised_scheduling():
    out = subprocess.run([sys.executable, "-c", PROBE.format(policy="auto")], text=True,
                         capture_output=True, timeout=60, check=True).stdout
    got, mine, later = (part.split() for part in out.strip().split("|"))
    policy, nice = int(later[0]), int(later[1])
    assert policy == os.SCHED_OTHER and nice >= 0, out  # a later thread: ordinary
    if "SCHED_FIFO" in " ".join(got):
        assert int(mine[0]) == os.SCHED_FIFO, out
    elif "nice -10" in " ".join(got):
        assert int(mine[1]) == -10, out
    else:
        pytest.skip(f"this machine allows neither SCHED_FIFO nor a lower nice: {out}")
