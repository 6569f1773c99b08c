"""How a control core is set up: one typed, frozen :class:`CoreConfig`, built once from the
command line (``from_args``) and handed whole from there on.

``tdcr core`` builds its core from one (``core_process.build_core``); ``tdcr console`` gives the core it starts
one (``tdcr core --config JSON``) instead of an argv to parse again; every live run's sidecar
keeps it (``core``) beside the run header's config it resolves to (``run_config``:
``app.records.header``), and ``from_sidecar`` reads it back.
"""

from __future__ import annotations

import argparse
from typing import Literal

import msgspec

from app.records.header import Driver, RunConfig
from control_core.config import bundled_name

# A real backbone in its sheath rings down in well under a second; the paper's model has no
# damping, so the live simulator adds one (the paper gives no value: this is the project's
# choice, not a measurement). 0.25 of critical on the first bending mode decays with a time
# constant 1 / (zeta omega) of about 0.1 s on the experiment robot.
DAMPING_RATIO = 0.25
CONFIG_VERSION = 1


class CoreConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Everything a control core is made of, as ``tdcr core``'s options name it."""

    version: int = CONFIG_VERSION
    robot: str = "experiment"  # a bundled robot set or a TOML path
    controller_set: str | None = None  # None: the bundled set named as the bundled robot
    plant: str = "rig"  # the simulated plant (bundled name, TOML path, or mujoco)
    damping_ratio: float = DAMPING_RATIO  # the simulated backbone's structural damping
    rate: float | None = None  # Hz, the simulator's loop; None: the controller set's
    leakage: float = 0.0  # 1/s, Fuzzy_s's sigma-modification (0: Eq. 19 as printed)
    outer_integral: bool = True  # AFSMC-RA's outer-loop integral (off: Eq. 10 as printed)
    record: str = "runs"  # the run logs' folder
    replay: str | None = None  # a recorded run played back instead of the simulator
    rig: str | None = None  # the real arm's rig file instead of the simulator
    listen: str = "tcp/127.0.0.1:7447"  # the bus endpoint the core listens on
    arm: str = "tdcr"  # the arm's name on the bus (key prefix)
    users: str | None = None  # the bus's user dictionary (authentication), if any
    operators: str | None = None  # with users: who may command (comma-separated)
    scheduling: Literal["auto", "fifo", "normal"] = "auto"  # the loop thread's

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "CoreConfig":
        """From ``tdcr core``'s (or ``tdcr console``'s) parsed options."""
        def text(value) -> str | None:
            return None if value is None else str(value)
        return cls(robot=str(args.robot), controller_set=text(args.controller_set),
                   plant=str(args.plant), damping_ratio=float(args.damping_ratio),
                   rate=None if args.rate is None else float(args.rate),
                   leakage=float(args.leakage),
                   outer_integral=not getattr(args, "no_outer_integral", False),
                   record=str(args.record),
                   replay=text(args.replay), rig=text(args.rig),
                   listen=str(getattr(args, "listen", None) or getattr(args, "bus")),
                   arm=str(args.arm), users=text(args.users), operators=text(args.operators),
                   scheduling=args.scheduling)

    @classmethod
    def from_json(cls, text: str | bytes) -> "CoreConfig":
        """A config another process handed over; a clear error naming what is wrong."""
        try:
            config = msgspec.json.decode(text, type=cls)
        except msgspec.ValidationError as error:
            raise ValueError(f"core config: {error}") from None
        except msgspec.DecodeError as error:
            raise ValueError(f"core config: not JSON ({error})") from None
        if config.version != CONFIG_VERSION:
            raise ValueError(f"core config: version {config.version}, this core reads "
                             f"{CONFIG_VERSION}")
        return config

    @classmethod
    def from_sidecar(cls, sidecar: dict) -> "CoreConfig | None":
        """The config a live run's sidecar keeps (``core``; ``config`` before the run header
        was written); None: a log written before it kept one, or by an experiment."""
        kept = sidecar.get("core" if "header" in sidecar else "config")
        return None if kept is None else msgspec.convert(kept, type=cls)

    def driver(self) -> Driver:
        """What this core drives, as its runs' headers name it."""
        if self.replay is not None:
            return "replay"
        if self.rig is not None:
            return "rig"
        return "mujoco" if self.plant == "mujoco" else "simulator"

    def run_config(self, rate: float) -> RunConfig:
        """The header config of this core's runs, at the loop's ``rate`` (Hz: a rig's and a
        replay's are their own)."""
        simulated = self.replay is None and self.rig is None
        return RunConfig(robot=self.replay or self.robot,
                         controller_set=self.controller_set_name(), rate_hz=float(rate),
                         leakage=self.leakage, outer_integral=self.outer_integral,
                         driver=self.driver(), plant=self.plant if simulated else None,
                         damping_ratio=self.damping_ratio if simulated else None)

    def to_json(self) -> str:
        return msgspec.json.encode(self).decode()

    def to_builtins(self) -> dict:
        return msgspec.to_builtins(self)

    def controller_set_name(self) -> str:
        """The controller set this core loads (``controller_set_for``)."""
        return controller_set_for(self.robot, self.controller_set, self.replay)


def controller_set_for(robot: str, controller_set: str | None, replay: object = None) -> str:
    """``controller_set``, else the bundled set named as the bundled ``robot`` (a replay's:
    the experiment set); a robot file of one's own needs its set named."""
    if controller_set is not None:
        return str(controller_set)
    if replay is not None:
        return "experiment"
    name = bundled_name(robot, "robots")
    if name is None:
        raise ValueError(f"--controller-set is required with a robot file of your own "
                         f"({robot}): without it, the controller set is the bundled one "
                         "named as a bundled robot (experiment, simulation)")
    return name
