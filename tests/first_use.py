"""A control core built as `tdcr core` builds it, warmed up, then served a session of every
command on an in-process bus, in a fresh interpreter: prints (as JSON) each numba function
whose first use (a compile, or a load from numba's cache) came inside the loop, and the cycle
it came in. tests/test_core.py runs it; in the suite's own process the kernels are loaded
already, and nothing would show."""

import json
import sys

import msgspec
from numba.core import dispatcher

from app.cli import _make_core, build_parser, warm_up
from app.live.core_process import serve
from app.wire.bus import MemoryBus
from app.wire.messages import (EmergencyStop, Reset, SetLoad, Start, Stop, TakeControl, decode,
                               encode)

folder, plant = sys.argv[1], sys.argv[2]
args = build_parser().parse_args(["core", "--record", folder, "--plant", plant])
core, driver = _make_core(args)
warm_up(core, driver, core.config)  # as `tdcr core` does
first_uses = []
compile_ = dispatcher.Dispatcher.compile


def compiled_on_first_use(self, sig):
    if core.seq > 0:  # a cycle has begun: inside the loop
        first_uses.append([core.seq, f"{self.py_func.__module__}.{self.py_func.__qualname__}"])
    return compile_(self, sig)


dispatcher.Dispatcher.compile = compiled_on_first_use
start = Start(controller="AFSMC-RA", trajectory="circle", period=6.0, cycles=1)
script = {1: [TakeControl()], 5: [start], 200: [SetLoad(grams=50.0, mode="pulley")],
          260: [SetLoad(grams=0.0)], 300: [EmergencyStop()], 400: [Reset()],
          410: [Start(controller="SMC", trajectory="compound", period=20.0, cycles=1,
                      smooth=True)],
          700: [Stop()]}
hub = MemoryBus.Hub()
console = MemoryBus(hub)
console.declare_alive("tdcr/alive/console/first-use")
modes = []


def on_state(key, payload):
    state = decode(payload)
    if not modes or modes[-1] != state.mode.value:
        modes.append(state.mode.value)
    for command in script.pop(state.seq, []):
        key = "tdcr/estop" if isinstance(command, EmergencyStop) else "tdcr/command"
        console.publish(key, encode(msgspec.structs.replace(command, console="first-use")))


console.subscribe("tdcr/state", on_state)
statuses = []
console.subscribe("tdcr/status", lambda key, payload: statuses.append(decode(payload).message))
serve(core, driver, MemoryBus(hub), max_cycles=760, pace=False)
print(json.dumps({"first_uses": first_uses, "modes": modes, "said": statuses}))
