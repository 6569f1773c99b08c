"""The bus protocol between the control core and its consoles: every message, defined once.

Protocol ``tdcr-bus/4``. Messages are msgpack-encoded msgspec structs, tagged by type, and
carry the protocol version; a peer refuses a message of another version or of an unknown type
with :class:`ProtocolError` (naming the key, the type and the version) rather than guessing.
A name from a closed set (``Start.controller``, ``SetLoad.mode``) is a ``Literal``: a name
outside it is refused on decoding, naming the field, the name (bounded) and the names known.
Units are SI and frames those of CONVENTIONS.md.

Keys, for an arm named ``ARM`` (default ``tdcr``; :func:`keys`):

==========================  ===============  =========================================
key                         from -> to       message
==========================  ===============  =========================================
``ARM/state``               core -> all      :class:`State`, every control cycle
``ARM/status``              core -> all      :class:`Status`, on every change and at 1 Hz
``ARM/command``             console -> core  :data:`Command` (an emergency stop too)
``ARM/estop``               console -> core  :class:`EmergencyStop` (whatever arrives here
                                             is a stop, even a payload that does not decode)
``ARM/alive/core/PID``      core             liveliness token (PID: its process id)
``ARM/alive/console/NAME``  each console     liveliness token (NAME: in its commands)
==========================  ===============  =========================================

Control: every command names its console (``console``). The core obeys only the console in
control (``Status.operator``), which took it with :class:`TakeControl` while no other held it;
an :class:`EmergencyStop` is obeyed from any console. The name is what a peer says it is. By
default (loopback, no users file) any local process may join the bus and send under any
console's name. With a users file (``tdcr core --users FILE --operators NAMES``: Zenoh's
user/password authentication and access control, ``app.wire.bus.UserTable``, docs/bus.md)
only the users in it connect, and of those only the operators may put on ``ARM/command``;
from the others the core takes an emergency stop and nothing else (docs/bus.md says how). An
operator can still send under another console's name: the bus authenticates users, not
console names.
"""

from __future__ import annotations

import enum
import math
from typing import Literal, Union, get_args

import msgspec

PROTOCOL = "tdcr-bus"
VERSION = 4  # 2: State.force and State.true_friction; commands name their console; control
# 3: State.backbone (optional: a plant whose arm is not the CC curve of q, e.g. MuJoCo);
# Status.lateness_ms; the emergency stop on a key of its own (ARM/estop)
# 4: Status.load (the tip load in force), Status.message_age, Status.stall (the core's last
# stall, said to every console), Status.sensor_noise, Status.model, Status.open_loop; UseModel;
# State.integral
# (AFSMC-RA's outer-loop integral z, control_core/outer_integral.py). A new field is refused
# by a tdcr-bus/3 peer, whose structs forbid unknown fields: hence the bump. (Still 4 since
# Start.controller and SetLoad.mode became Literal: the same bytes, and the names a core of
# tdcr-bus/4 refused anyway.)

Pair = tuple[float, float]
Quad = tuple[float, float, float, float]
Pose = tuple[float, float, float, float, float, float, float]  # x, y, z (m), qw, qx, qy, qz


# the closed sets of names a command may carry (a test checks CONTROLLERS against the
# controllers control_core makes, control_core.CONTROLLER_KINDS)
Controller = Literal["SMC", "AFSMC", "AFSMC-RA", "SMC+Fuzzy_f", "SMC+Fuzzy_s", "RMRC"]
LoadMode = Literal["constant", "pulley"]  # hung from the tip; pulled sideways over a pulley
CONTROLLERS: tuple[str, ...] = get_args(Controller)
LOAD_MODES: tuple[str, ...] = get_args(LoadMode)


class ProtocolError(ValueError):
    """A payload that is not a valid message of this protocol version."""


class Mode(str, enum.Enum):
    """What the control core is doing (``Status.mode``, ``State.mode``)."""

    IDLE = "idle"  # holding the hold point (at start: the straight arm)
    APPROACH = "approach"  # moving to the start of a trajectory at a bounded speed
    RUNNING = "running"  # tracking a trajectory, recording the run
    HOLD = "hold"  # holding where the reference stopped (after stop, the end, a lost console)
    RELAXED = "relaxed"  # emergency stop: the controller is off, tensions at their minimum
    FAULT = "fault"  # a driver or controller error: tensions at their minimum until reset


class _Message(msgspec.Struct, frozen=True, tag_field="type", forbid_unknown_fields=True):
    version: int = VERSION


# -- core -> consoles ------------------------------------------------------------------------

class State(_Message, tag="state"):
    """One control cycle, as the core saw and commanded it."""

    seq: int = 0  # cycle counter since the core started
    t: float = 0.0  # s since the core started
    mode: Mode = Mode.IDLE
    q: Pair = (0.0, 0.0)  # m, encoder tendon-length changes
    dq: Pair = (0.0, 0.0)  # m/s
    tensions: Quad = (0.0, 0.0, 0.0, 0.0)  # N, measured
    command: Quad = (0.0, 0.0, 0.0, 0.0)  # N, commanded (never negative; a replay: NaN if unknown)
    tip: Pair | None = None  # m, tracker (None: no sample this cycle)
    tip_desired: Pair | None = None  # m, the reference the controller tracked
    f_hat: Pair = (0.0, 0.0)  # N, Fuzzy_f estimate
    switching: Pair = (0.0, 0.0)  # N, W sgn(s) or W_hat
    s: Pair = (0.0, 0.0)  # m/s, sliding variable
    run_time: float | None = None  # s into the running trajectory
    force: Pair = (0.0, 0.0)  # N, the controller's F_d (Q, Eq. 9) before Eq. (12); 0 when none
    true_friction: Pair | None = None  # N, a simulator's own friction per pair (None: unknown)
    integral: Pair = (0.0, 0.0)  # m, AFSMC-RA's outer-loop integral z (0: none, or off)
    # the plant's own arm, where it is not the CC curve of q (the MuJoCo plant): the frames of
    # its spacer disks from the base to the arc end, then the tip's; None: draw the CC curve
    backbone: tuple[Pose, ...] | None = None


class Load(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A simulator's tip load in force (``SetLoad``'s): ``grams`` (0: none) and how it hangs."""

    grams: float = 0.0
    mode: LoadMode = "constant"


class Status(_Message, tag="status"):
    """The core's configuration and health."""

    mode: Mode = Mode.IDLE
    robot: str = ""
    driver: str = ""
    controller: str = ""
    trajectory: str = ""
    rate_hz: float = 0.0
    late_cycles: int = 0  # control periods missed since the core started (a stall of n: n)
    # ms, how late the cycles started against their deadlines since the core started: p50,
    # p99, max; None where nothing was measured (a rig's drive paces the loop, not the core)
    lateness_ms: tuple[float, float, float] | None = None
    recording: str = ""  # the run log being written, "" when none
    message: str = ""  # why the last transition happened (errors in full)
    operator: str = ""  # the console in control (its liveliness name), "" when none
    # s between the message being said and this status (a console ages it from there on)
    message_age: float = 0.0
    load: Load | None = None  # the tip load in force; None: the driver has none to switch
    # the core's last stall (longer than a quarter second): its seconds, and the core's t just
    # after it; None if it never stalled. Every console says it, whatever it missed meanwhile.
    stall: tuple[float, float] | None = None
    # the sensors' stated RMS noise: the tracker's (m per axis), a load cell's (N); None where
    # the driver states none (the live model health's noise band)
    sensor_noise: tuple[float, float] | None = None
    model: str = ""  # the corrected model the next run uses (UseModel), "" the declared one
    open_loop: bool = False  # the driver plays recorded frames back (a replay): nothing runs


# -- consoles -> core ------------------------------------------------------------------------

class _Command(_Message):
    """A console's command. ``console`` names the sender (its liveliness token's last part):
    the core obeys only the console in control, except for an emergency stop."""

    console: str = ""


class TakeControl(_Command, tag="take"):
    """Become the console in control: granted when no console holds control (or this one
    does); a console in control must release it first (hand-over is explicit)."""


class ReleaseControl(_Command, tag="release"):
    """Give control up: no console is in control until one takes it."""


class Start(_Command, tag="start"):
    """Track a trajectory (from IDLE or HOLD): approach its start, then run and record it."""

    controller: Controller = "AFSMC-RA"  # the live default: bounded in long runs (README)
    trajectory: str = "circle"
    period: float = 20.0  # s per cycle
    cycles: int = 2
    smooth: bool = False  # the jerk-limited (FIR-smoothed) variant of the path


class Stop(_Command, tag="stop"):
    """End the run: hold where the reference is now."""


class Jog(_Command, tag="jog"):
    """Offset the reference by (dx, dy) m, rate-limited and bounded by the core."""

    dx: float = 0.0
    dy: float = 0.0


class EmergencyStop(_Command, tag="estop"):
    """Controller off, tensions ramped to their minimum (never a push): RELAXED until reset.
    Obeyed from any console."""


class SetLoad(_Command, tag="load"):
    """A simulator's tip load from now on (the paper's Figs. 9-10): ``grams`` at the tip, hung
    from it (``constant``) or pulled sideways through a fixed pulley (``pulley``); 0 g takes it
    off. The controller is not told of it."""

    grams: float = 0.0
    mode: LoadMode = "constant"


class UseModel(_Command, tag="model"):
    """Run the next runs with a corrected model: what ``tdcr residual`` wrote (model.toml), the
    declared robot's backbone modulus and capstan friction and its ``[model_effects]``; the
    core keeps its own geometry and limits. ``name`` says which model; "" goes back to the
    declared one. Taken in IDLE or HOLD, from the console in control."""

    name: str = ""
    E: float | None = None  # Pa (None: the declared)
    friction_mu: float | None = None  # the capstan coefficient (None: the declared)
    effects: dict[str, float] = msgspec.field(default_factory=dict)  # [model_effects] keys


class Reset(_Command, tag="reset"):
    """From RELAXED or FAULT back to IDLE, holding the straight arm."""


Command = Union[Start, Stop, Jog, EmergencyStop, Reset, TakeControl, ReleaseControl, SetLoad,
                UseModel]
Message = Union[State, Status, Start, Stop, Jog, EmergencyStop, Reset, TakeControl,
                ReleaseControl, SetLoad, UseModel]

_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(Message)


def encode(message: Message) -> bytes:
    return _encoder.encode(message)


MAX_PAYLOAD = 64 * 1024  # bytes: a state is about 300; anything larger is refused undecoded
MAX_REASON = 200  # characters of a decoder's complaint repeated in a refusal


def decode(payload: bytes, *, key: str = "?", expect: type | tuple[type, ...] = object
           ) -> Message:
    """The message in ``payload``; :class:`ProtocolError` names the key and what was wrong, in
    a bounded number of characters, whatever the payload (any size, any nesting)."""
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f"{key}: a payload of {len(payload)} bytes is over the "
                            f"{MAX_PAYLOAD}-byte limit of {PROTOCOL}/{VERSION}")
    try:
        message = _decoder.decode(payload)
    except (msgspec.DecodeError, RecursionError) as error:
        raw = _peek(payload)
        version = raw.get("version") if isinstance(raw, dict) else None
        if isinstance(version, int) and version != VERSION:
            raise ProtocolError(f"{key}: protocol version {version}, this peer speaks "
                                f"{PROTOCOL}/{VERSION}") from None
        unknown = _unknown_name(raw)
        if unknown is not None:
            raise ProtocolError(f"{key}: {unknown}") from None
        reason = str(error) if isinstance(error, msgspec.DecodeError) else "nested too deep"
        if len(reason) > MAX_REASON:
            reason = reason[:MAX_REASON] + "..."
        raise ProtocolError(f"{key}: not a {PROTOCOL}/{VERSION} message ({reason})") from None
    if message.version != VERSION:
        raise ProtocolError(f"{key}: protocol version {message.version}, this peer speaks "
                            f"{PROTOCOL}/{VERSION}")
    if not isinstance(message, expect):
        raise ProtocolError(f"{key}: a {type(message).__name__} message is not expected here")
    if isinstance(message, (Start, Jog, SetLoad, UseModel)):  # a State may report a NaN
        _check_finite(message, key)
    return message


def _peek(payload: bytes) -> object:
    """The payload as plain msgpack (None where it is not even that)."""
    try:
        return msgspec.msgpack.decode(payload)
    except (msgspec.DecodeError, RecursionError):  # (deep nesting: a hostile peer's)
        return None


# the commands' names from a closed set: (type tag, field) -> (the struct, what it names, the set)
_NAMED = {("start", "controller"): (Start, "controller", CONTROLLERS),
          ("load", "mode"): (SetLoad, "load mode", LOAD_MODES)}
MAX_NAME = 64  # characters of an unknown name repeated in a refusal


def _unknown_name(raw: object) -> str | None:
    """What is wrong with a command whose name from a closed set (``Literal``) is not one of
    it, in words and bounded (msgspec's own text ends with the field, which a long name would
    push past ``MAX_REASON``); None where that is not what is wrong."""
    if not isinstance(raw, dict):
        return None
    for (tag, field), (struct, what, known) in _NAMED.items():
        if raw.get("type") == tag and field in raw:
            value = raw[field]
            if not isinstance(value, str):
                return f"{struct.__name__}.{field}: a {type(value).__name__}, not a name"
            if value not in known:
                shown = (repr(value) if len(value) <= MAX_NAME
                         else repr(value[:MAX_NAME]) + "...")
                return (f"{struct.__name__}.{field}: unknown {what} {shown} (known: "
                        f"{', '.join(known)})")
    return None


def _check_finite(message: Message, key: str) -> None:
    """A command with a NaN or an infinity is refused here, before any policy sees it."""
    for name in message.__struct_fields__:
        value = getattr(message, name)
        values = (value if isinstance(value, tuple) else tuple(value.values())
                  if isinstance(value, dict) else (value,))
        if any(isinstance(v, float) and not math.isfinite(v) for v in values):
            raise ProtocolError(f"{key}: {type(message).__name__}.{name} is not finite "
                                f"({value})")


# A console's name on the bus: the last chunk of its liveliness key ``ARM/alive/console/NAME``
# and the ``console`` of its commands. No key-expression wildcard (``*``, ``$``) can be one, so
# a wildcard token cannot stand for a console.
CONSOLE_NAME = r"[A-Za-z0-9_.@-]{1,64}"


def keys(arm: str = "tdcr") -> dict[str, str]:
    """The key expressions of an arm's bus."""
    # the emergency stop has a key of its own, so that the bus's access control can let every
    # authenticated console stop the arm while only operators may command it
    return {"state": f"{arm}/state", "status": f"{arm}/status", "command": f"{arm}/command",
            "estop": f"{arm}/estop", "alive_core": f"{arm}/alive/core",
            "alive_console": f"{arm}/alive/console"}
