"""The control core's policy: modes, references, safety and recording, one call per cycle.

:class:`ControlCore` owns no thread, clock or socket. The process around it
(``app.live.core_process``) calls, per control cycle and in this order:

1. :meth:`ControlCore.handle` for each command that arrived since the last cycle;
2. :meth:`ControlCore.cycle` with the driver's latest :class:`SensorFrame`: it picks the
   reference of the mode, runs the controller and the allocation (Eq. 12), records the cycle
   while a run is on, and returns the tensions to apply and the :class:`State` to publish;
3. the driver applies the tensions (``driver.step``); if that raises, :meth:`fault`.

Safety: a tension is never negative (the allocation never pushes; RELAXED ramps the last command
down to the pretension, FAULT commands the pretension at once); a sensor frame with a non-finite
value, a controller error or a driver error puts the core in FAULT, which only :meth:`reset_driver`
leaves; the loss of the console in control while a run is on stops the run and holds where the
reference was (HOLD); every recorded cycle stays in the run log (``RunLogWriter`` flushes at least
every second and is closed on every way out of a run)."""

from __future__ import annotations

import math
import shutil
import tempfile
import time
from dataclasses import dataclass, replace
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Callable, NamedTuple

import msgspec
import numpy as np

from control_core import (CONTROLLER_KINDS, ConfigError, Controller, Observation, Robot,
                          WorkspaceError, make_controller)
from control_core.cycle import (APPROACH_BASE, FORCE_NOT_FINITE, HOLD_BASE, LIVE_OK,
                                SENSORS_NOT_FINITE, TABLE_BASE, Approach, base_reference,
                                live_reference)
from control_core.config import read_section
from control_core.gains import ControllerParams
from control_core.jog import Jog as JogOffset
from control_core.laws import F_HAT, FORCE, SURFACE, SWITCHING
from control_core.robot import FRICTION_SCHEMA, MODEL_EFFECTS_SCHEMA, ROBOT_SCHEMA, ModelEffects
from control_core.trajectories import Reference, Trajectory, check_workspace
from control_core.trajectory_files import bundled_trajectories, load_trajectory
from drivers.base import SensorFrame

from app import software_version
from app.live.live_cycle import LiveCycle
from app.live.timing import LatenessHistogram
from app.loop.allocators import antagonistic
from app.records.header import RunConfig, RunHeader, RunRequest
from app.records.runlog import BASE_COLUMNS, LIVE_COLUMNS, RunLogWriter
from app.records.shape_columns import ShapeRows, shape_column_names, shape_sidecar
from app.wire.bus import LEASE_S
from app.wire.messages import (LOAD_MODES, Command, EmergencyStop, Jog, Load, Mode,
                               ReleaseControl, Reset, SetLoad, Start, State, Status, Stop,
                               TakeControl, UseModel)

# (name, sidecar, extra columns): a run's log writer
if TYPE_CHECKING:  # (app.live.setup builds cores: it imports this module)
    from app.live.setup import CoreConfig

RecorderFactory = Callable[[str, dict, tuple[str, ...]], RunLogWriter]


@dataclass(frozen=True)
class CoreSettings:
    approach_speed: float = 0.01  # m/s, peak tip speed while moving to a trajectory's start
    jog_offset: float = 0.01  # m, largest jog offset from the reference
    jog_rate: float = 0.005  # m/s, fastest change of the jog offset
    max_cycles: int = 20  # a Start asks for at most this many cycles
    max_period: float = 120.0  # s, longest period a Start may ask for
    max_speed: float = 0.1  # m/s, fastest path a Start may ask for (the paper's D3: 0.073)
    # what a console may name: the bundled files, no paths
    trajectories: tuple[str, ...] = bundled_trajectories()
    seed: int = 0
    # s: an emergency stop is IEC 60204-1 stop category 1 - the controller goes off at once, the
    # tensions ramp from the last command to the pretension over this time (the actuators still
    # powered), then stay there. Category 0 (every tendon released at once) lets an arm inside
    # a patient spring back to straight; category 2 (a powered hold) is not allowed for an
    # emergency stop. A FAULT is category 0: its cause may be the very sensor or controller a
    # controlled stop would need.
    estop_ramp: float = 1.0


@dataclass(frozen=True)
class PreparedStart:
    """A Start's costly part, done: its checked trajectory and a fresh controller."""

    command: Start
    trajectory: Trajectory
    controller: Controller
    epoch: int  # ``ControlCore.epoch`` when the Start was accepted for preparation


class ControlCore:
    """Modes (``messages.Mode``), references and safety around a controller and a driver."""

    def __init__(self, robot: Robot, params: ControllerParams, *, driver_name: str,
                 controller: str = Start().controller, settings: CoreSettings = CoreSettings(),
                 recorder: RecorderFactory | None = None, open_loop: bool = False,
                 compiled: bool = True, run_config: RunConfig | None = None,
                 config: "CoreConfig | None" = None) -> None:
        """``open_loop``: the driver ignores the tensions (a replay): nothing can be run, and
        the states show what the frames recorded (the desired tip, the command) instead of
        running the controller. ``compiled``: a cycle whose controller and allocation
        ``app.live.live_cycle`` models is one compiled call (the same states as the objects');
        False always runs the objects. ``run_config``: the world of every run's header
        (``app.records.header``: what a retrack reruns); None (a core made by hand, in a test):
        a simulator the header names no plant of. ``config``: how the process set the core up
        (``app.live.setup``), kept in every run's sidecar."""
        self.robot, self.params, self.settings = robot, params, settings
        self.model, self.model_name = robot, ""  # the controllers' model (UseModel), its name
        self.driver_name, self.open_loop = driver_name, open_loop
        self.run_config = run_config or RunConfig(
            robot=robot.name, controller_set=params.name, rate_hz=params.rate,
            leakage=params.fuzzy_s.leakage, outer_integral=params.outer_integral.enabled,
            driver="replay" if open_loop else "simulator", plant=None, damping_ratio=None)
        self.config = config
        self.dt = 1.0 / params.rate
        self.allocator = antagonistic(robot)
        self.live = LiveCycle(self.dt) if compiled else None
        self.recorder_factory = recorder
        self.mode = Mode.IDLE
        self.said = _Said(f"{driver_name}: the recorded frames, open loop; it starts again at "
                          "its end" if open_loop else "started: holding the straight arm")
        self.controller_name = controller
        self.controller: Controller = make_controller(controller, robot, params,
                                                      seed=settings.seed)
        self.jog = JogOffset(settings.jog_offset, settings.jog_rate)
        self.hold_point = np.zeros(2)  # the straight arm's tip
        self.trajectory: Trajectory | None = None
        self.trajectory_name = ""
        self.run_request: Start | None = None  # the Start of the run under way
        self.run_time = 0.0
        self.approach: Approach | None = None
        self.record: _Record | None = None  # the run log of the run under way
        self.closing: list[RunLogWriter] = []  # run logs whose writers are closing them
        self.backbone_points: int | None = None  # ... of the last frame's, if it had one
        self.seq = 0
        self.t = 0.0
        self.late_cycles = 0
        self.operator: str | None = None  # the console in control (its liveliness name)
        self.consoles_alive: set[str] = set()  # the consoles whose tokens are on the bus
        self.relink_until = -math.inf  # wall time until which a lost token is not judged
        self.lost_while_relinking: set[str] = set()  # ... those lost meanwhile
        self.stall: tuple[float, float] | None = None  # the last stall: seconds, at core t
        self.sensor_noise: tuple[float, float] | None = None  # the driver's (Status)
        self.switched_load: dict | None = None  # the load a console switched on, if any
        self.load_switchable = False  # whether the driver has a load to switch (the process's)
        self.software = software_version()  # (once: it reads the installed metadata)
        self.last_tensions = self._minimum_tensions()  # the last cycle's command
        self.release = _Release(self.last_tensions, self.last_tensions, settings.estop_ramp)
        self.lateness = LatenessHistogram()  # every cycle's start since the core started
        self.wall = math.nan  # the process's monotonic clock at this cycle's start (s)
        self.runs_started = 0
        self.status_changed = True
        # Counts what a Start being prepared must not outlive: a change of mode, of the console
        # in control, or a Stop (the operator's "no" to the run it asked for, even in IDLE).
        self.epoch = 0

    # -- commands ----------------------------------------------------------------------------
    def may_command(self, command: Command) -> bool:
        """On arrival (any thread): False for a command that ``obeys`` would refuse because
        another console is in control - such a flood is dropped before it queues."""
        operator = self.operator  # (one read: it may change meanwhile, obeys decides again)
        return (isinstance(command, (EmergencyStop, TakeControl, ReleaseControl))
                or operator is None or command.console == operator)

    def console_seen(self, who: str, alive: bool) -> None:
        """A console's liveliness token came or went. Within ``RELINK`` of a stall of the core
        a loss is not judged yet: the core's own links lapsed while it stood still, and the
        console's token comes back as they are made again (``clock`` judges it after)."""
        if alive:
            self.consoles_alive.add(who)
            self.lost_while_relinking.discard(who)
        else:
            self.consoles_alive.discard(who)
            if self.wall < self.relink_until:
                self.lost_while_relinking.add(who)
            else:
                self.console_lost(who)

    def obeys(self, command: Command) -> bool:
        """Whether ``command`` comes from the console in control (an emergency stop, and taking
        or giving up control, from any); a refusal is said in the status."""
        if isinstance(command, (EmergencyStop, TakeControl, ReleaseControl)):
            return True
        what = type(command).__name__.lower()
        if self.operator is None:
            self._refuse(f"{what} from console {_name(command.console)} refused: no console is "
                         "in control (take control first)")
            return False
        if command.console != self.operator:
            self._refuse(f"{what} from console {_name(command.console)} refused: console "
                         f"{_name(self.operator)} is in control")
            return False
        return True

    def handle(self, command: Command) -> None:
        """Apply a console's command if it ``obeys`` it (``apply``)."""
        if self.obeys(command):
            self.apply(command)

    def apply(self, command: Command) -> None:
        """Apply a command the core obeys (the caller checked ``obeys``, once); one that cannot
        be applied now is refused with a message in the status, and the mode is kept."""
        if isinstance(command, TakeControl):
            self._take_control(command.console)
        elif isinstance(command, ReleaseControl):
            if command.console and command.console == self.operator:
                self.operator, self.epoch = None, self.epoch + 1
                if self.mode in (Mode.RUNNING, Mode.APPROACH):  # nobody would supervise it
                    self._hold(self._reference_point(),
                               f"console {_name(command.console)} released control: run "
                               "stopped, holding")
                else:
                    self._say(f"console {_name(command.console)} released control: no "
                              "console is in control")
            else:
                self._refuse(f"release refused: console {_name(command.console)} is not in "
                             "control")
        elif isinstance(command, EmergencyStop) and self.mode == Mode.FAULT:
            noted = "; emergency stop: already at the pretension"
            if not self.message.endswith(noted):  # the fault stays, and why (noted once)
                self._say(self.message + noted)
        elif isinstance(command, EmergencyStop):
            note = self._end_run("emergency stop")
            if self.mode != Mode.RELAXED:  # (a second one does not restart the ramp)
                self.release = _Release(self.last_tensions, self._minimum_tensions(),
                                        self.settings.estop_ramp)
            pretension, ramp = self.robot.limits.pretension, self.settings.estop_ramp
            slack = ": every tendon slack" if pretension == 0.0 else ""
            self._set(Mode.RELAXED, (f"emergency stop: {self.driver_name} plays on (open loop)"
                                     if self.open_loop else
                                     f"emergency stop (category 1): controller off, tensions "
                                     f"ramp from the last command to the pretension, "
                                     f"{pretension:g} N, over {ramp:g} s, then stay there"
                                     f"{slack}") + self._load_note() + note)
        elif isinstance(command, Reset):  # the process resets the driver, then reset_driver()
            raise ValueError("Reset is the process's to apply: driver.reset(), then "
                             "reset_driver()")
        elif isinstance(command, Stop):
            self.epoch += 1  # (cancels a Start still being prepared)
            if self.mode in (Mode.RUNNING, Mode.APPROACH):
                self._hold(self._reference_point(), "stopped by the operator")
            else:
                self._refuse(f"stop: nothing is running ({self.mode.value})")
        elif isinstance(command, Jog):
            if self.mode in (Mode.RELAXED, Mode.FAULT):
                self._refuse(f"jog refused in {self.mode.value}")
            elif not math.hypot(command.dx, command.dy) <= 1.0:  # also catches an overflow
                self._refuse(f"jog refused: ({command.dx:g}, {command.dy:g}) m is not an offset")
            else:
                accepted = self.jog.set_target((command.dx, command.dy))
                dx, dy = accepted.target * 1e3
                self._say(f"jog to ({dx:.1f}, {dy:.1f}) mm" + (
                    f", clipped to {self.settings.jog_offset * 1e3:.0f} mm"
                    if accepted.clipped else ""))
        elif isinstance(command, Start):
            self._start(command)
        elif isinstance(command, UseModel):
            self.use_model(command)

    def use_model(self, command: UseModel) -> None:
        """The model the next runs' controllers use (``UseModel``): the declared robot with the
        command's modulus, friction and effects, checked against the robot file's ranges; the
        geometry and the limits stay the core's. In IDLE or HOLD only (not mid-run)."""
        if self.open_loop or self.mode not in (Mode.IDLE, Mode.HOLD):
            where = "a replay plays its recorded frames" if self.open_loop else \
                f"not in {self.mode.value}: stop first"
            self._refuse(f"model refused: {where}")
            return
        if not command.name:
            self.model, self.model_name = self.robot, ""
            self.epoch += 1  # (a Start being prepared with the other model is cancelled)
            self._say("the declared model is in force for the next run")
            return
        try:
            model = corrected_model(self.robot, command)
        except (ConfigError, ValueError) as error:
            self._refuse(f"model refused: {error}")
            return
        self.model, self.model_name = model, _name(command.name)
        self.epoch += 1
        effects = ", ".join(f"{k} {v:g}" for k, v in model.effects.nonzero().items())
        self._say(f"model {self.model_name} in force for the next run "
                  f"({effects or 'no effects'}; E {model.E:.4g} Pa)")

    def _start(self, command: Start) -> None:
        if self.start_refusal(command) is None:
            self.begin(self.prepare_start(command, self.epoch))

    def start_refusal(self, command: Start) -> str | None:
        """Why the core cannot start a run now (an open-loop driver, its mode), said in the
        status; None if it can."""
        reason = None
        if self.open_loop:
            reason = (f"start refused: {self.driver_name} is open loop (it plays frames back "
                      "whatever is commanded)")
        elif self.mode not in (Mode.IDLE, Mode.HOLD):
            first = "reset" if self.mode in (Mode.RELAXED, Mode.FAULT) else "stop"
            reason = f"start refused in {self.mode.value}: {first} first"
        if reason is not None:
            self._refuse(reason)
        return reason

    def prepare_start(self, command: Start, epoch: int) -> PreparedStart | str:
        """What a Start costs milliseconds for (the trajectory, its checks, a fresh
        controller), from the core's fixed configuration only (robot, gains, settings), so the
        process may run it off the loop's thread; a reason (str) where the Start is refused.
        ``epoch``: ``self.epoch`` when the loop accepted the Start (read on the loop's thread).
        ``begin`` then swaps it in at a cycle boundary."""
        if command.controller not in CONTROLLER_KINDS:  # (decoding refuses it off the bus)
            return (f"unknown controller {_shown(command.controller)} "
                    f"(known: {', '.join(CONTROLLER_KINDS)})")
        settings = self.settings
        if not (1 <= command.cycles <= settings.max_cycles
                and 0.0 < command.period <= settings.max_period):
            return (f"start refused: cycles must be 1-{settings.max_cycles} and the period "
                    f"in (0, {settings.max_period:g}] s, got {command.cycles}, "
                    f"{command.period:g} s")
        if command.trajectory not in settings.trajectories:
            return (f"start refused: unknown trajectory {_shown(command.trajectory)} (known: "
                    f"{', '.join(settings.trajectories)})")
        try:
            trajectory = self._checked_trajectory(command.trajectory, command.period,
                                                  command.cycles, command.smooth)
        except (ConfigError, WorkspaceError, FileNotFoundError, ValueError) as error:
            return f"start refused: {error}"
        problem = getattr(self.recorder_factory, "problem", None)
        if problem is not None:  # a run that cannot be recorded does not start, nor approach
            why = problem(int(trajectory.duration / self.dt) + 1,
                          len(BASE_COLUMNS) + len(LIVE_COLUMNS)
                          + len(shape_column_names(self.backbone_points or 0)))
            if why is not None:
                return f"start refused: {why}"
        controller = make_controller(command.controller, self.model, self.params,
                                     seed=self.settings.seed)
        return PreparedStart(command, trajectory, controller, epoch)

    def begin(self, prepared: PreparedStart | str) -> None:
        """Start the prepared run (or say why it was refused), if nothing it was accepted
        under has changed: while it was being prepared the operator may have pressed Stop or
        released control, the console in control may have gone, the core may have faulted."""
        if isinstance(prepared, str):
            self._refuse(prepared)
            return
        if prepared.epoch != self.epoch or prepared.command.console != self.operator:
            self._refuse("start cancelled: a stop, a change of mode or of the console in "
                         "control came while it was being prepared")
            return
        if self.start_refusal(prepared.command) is not None:
            return
        command, trajectory = prepared.command, prepared.trajectory
        self.controller_name, self.controller = command.controller, prepared.controller
        self.trajectory, self.trajectory_name = trajectory, command.trajectory
        self.run_request = command
        # from the hold point: the jog offset, returning to zero, stays on top of it
        self.approach = Approach(self.hold_point, trajectory.start_point,
                                 self.settings.approach_speed)
        self.jog.set_target((0.0, 0.0))
        self._set(Mode.APPROACH, f"moving to the start of {command.trajectory} "
                                 f"({self.approach.duration:.1f} s)")

    # -- events from the process -------------------------------------------------------------
    def accepts_reset(self) -> bool:
        """A Reset (driver reset, back to IDLE) only leaves RELAXED or FAULT: elsewhere the arm
        is where the reference is, and a reset would move it at once."""
        if self.mode not in (Mode.RELAXED, Mode.FAULT):
            self._refuse(f"reset refused in {self.mode.value}: only after an emergency stop or "
                         "a fault")
            return False
        return True

    def refuse(self, message: str) -> None:
        """Report a command the process could not even decode."""
        self._refuse(message)

    def _take_control(self, who: str) -> None:
        if not who:
            self._refuse("take control refused: the command names no console")
        elif len(who) > NAME_LIMIT:
            self._refuse(f"take control refused: a console name of {len(who)} characters is "
                         f"over {NAME_LIMIT}")
        elif who not in self.consoles_alive:  # control of a console already gone would stick
            self._refuse(f"take control refused: console {_name(who)} has no liveliness token "
                         "on the bus")
        elif self.operator in (None, who):
            self.epoch += self.operator != who
            self.operator = who
            self._say(f"console {_name(who)} in control")
        else:  # hand-over is explicit: the console in control releases it first
            self._refuse(f"console {_name(who)} asked for control: console "
                         f"{_name(self.operator)} holds it and must release it")

    def accepts_load(self, command: SetLoad, switchable: bool) -> bool:
        """Whether the process may switch the driver's tip load as ``command`` asks (it is
        said in the status either way, and a run's log records it when it closes)."""
        if not switchable:
            self._refuse(f"load refused: {self.driver_name} has no load to switch (the "
                         "simulator's only)")
            return False
        if command.mode not in LOAD_MODES:  # (decoding refuses it off the bus)
            self._refuse(f"load refused: mode {_shown(command.mode)} is neither constant nor "
                         "pulley")
            return False
        if not 0.0 <= command.grams <= MAX_LOAD_G:
            self._refuse(f"load refused: {command.grams:g} g is outside 0-{MAX_LOAD_G:g} g")
            return False
        asked = {"grams": command.grams, "mode": command.mode} if command.grams else None
        if asked == self.switched_load:  # no change: nothing to switch, nothing to record
            self._refuse(f"load: {'no load' if asked is None else _load_text(asked)} is on "
                         "already")
            return False
        record = self.record
        if record is not None:
            record.load_changes.append({
                "t": 0.0 if record.started_at is None else self.t - record.started_at,
                "grams": command.grams, "mode": command.mode})
        self.switched_load = asked
        self._say(f"load {command.grams:g} g ({command.mode}) on from t = {self.t:.2f} s"
                  if command.grams else f"load off from t = {self.t:.2f} s")
        return True

    def console_lost(self, who: str) -> None:
        """A console's liveliness token went: if it was in control, nobody is, and a run
        under way stops and holds; another console's loss changes nothing."""
        if who != self.operator:
            return
        self.operator, self.epoch = None, self.epoch + 1
        if self.mode in (Mode.RUNNING, Mode.APPROACH):
            self._hold(self._reference_point(),
                       f"console {_name(who)}, in control, lost: run stopped, holding")
        else:
            self._say(f"console {_name(who)}, in control, lost: no console is in control")

    def fault(self, reason: str) -> None:
        """The driver or controller failed: end the run, command the pretension only."""
        reason = reason.strip()
        note = self._end_run(f"fault: {reason}")
        self._set(Mode.FAULT, reason + note)  # the mode says it is a fault

    def resetting(self) -> None:
        """The process is about to reset the driver (a rig first holds the arm for seconds)."""
        self._say(f"resetting {self.driver_name}: the arm is held straight first")

    def reset_driver(self) -> None:
        """The process has reset the driver (the straight arm): back to IDLE from any mode."""
        note = self._end_run("reset")
        self.controller.reset(self.settings.seed)
        self.hold_point = np.zeros(2)
        self.jog = JogOffset(self.settings.jog_offset, self.settings.jog_rate)
        done = (f"{self.driver_name} from its first frame" if self.open_loop
                else "holding the straight arm")
        if self.switched_load is not None:  # the process has taken it off the driver
            done += f"; the {_load_text(self.switched_load)} tip load taken off"
            self.switched_load = None
        self._set(Mode.IDLE, f"reset done: {done}{note}")

    def removes_load_on_reset(self) -> bool:
        """Whether the process takes the tip load off the driver with a Reset (after
        ``driver.reset()``, before ``reset_driver``). A Reset brings the simulated world back
        to how the core started it, straight arm and no load, so that the next run starts as
        the first did; an emergency stop keeps the load, as a weight hung on a real tip stays
        there (README, "What survives a Reset")."""
        return self.switched_load is not None and self.load_switchable

    def _load_note(self) -> str:
        """What a message adds while a switched load is on (the E-stop's ramp lowers the arm
        under it)."""
        if self.switched_load is None:
            return ""
        return f"; the {_load_text(self.switched_load)} tip load stays on (Reset takes it off)"

    def _checked_trajectory(self, name: str, period: float, cycles: int,
                            smooth: bool = False) -> Trajectory:
        """A Start's trajectory, checked for the tip speed and the workspace (with the jog's
        margin). It runs between two cycles: one cycle of the path (it repeats), at 1 mm."""
        settings = self.settings
        trajectory = load_trajectory(name, period=period, cycles=cycles, smooth=smooth)
        if trajectory.max_speed > settings.max_speed:
            raise ValueError(f"its tip speed {trajectory.max_speed * 1e3:.1f} mm/s exceeds "
                             f"{settings.max_speed * 1e3:.0f} mm/s: lengthen the period")
        check_workspace(self.robot, load_trajectory(name, period=period, cycles=1,
                                                    smooth=smooth),
                        margin_m=settings.jog_offset, step_s=1e-3 / trajectory.max_speed)
        return trajectory

    def warm_up(self) -> None:
        """Load the compiled kernels (each one's first call takes a while, longer than a real
        rig's watchdog) before the loop starts: a cycle of each controller at the hold point,
        and a Start's trajectory checks."""
        for kind in CONTROLLER_KINDS:
            spare = make_controller(kind, self.robot, self.params, seed=self.settings.seed)
            output = spare.step(Observation(q=np.zeros(2), dq=np.zeros(2), tip=self.hold_point),
                                self._reference(), self.dt)
            self.allocator(output.force)
            if self.live is not None:  # and the compiled path's kernels, on another spare
                self.live.warm_up(make_controller(kind, self.robot, self.params),
                                  self.allocator, JogOffset(1.0, 1.0))
        self._reference_point()  # (a Stop's: its kernel is not the cycle's)
        for name in self.settings.trajectories:
            for smooth in (False, True):
                self._checked_trajectory(name, self.settings.max_period, 1, smooth)
        self._warm_recorder()

    def _warm_recorder(self) -> None:
        """A run log's first rows, written and closed in a folder of its own: the writer's
        text is decided and compiled on first use (``runlog._format_rows``: a probe against
        ``repr``, then ``app.records.repr_text``; 0.4 s on a cold cache, which a run's first
        row paid inside the loop)."""
        import tempfile

        columns = LIVE_COLUMNS
        with tempfile.TemporaryDirectory(prefix="tdcr-warm-up-") as folder:
            with RunLogWriter(Path(folder) / "warm-up", self._run_sidecar(Start()),
                              columns) as writer:
                for k in range(2):
                    writer.write_row(k * self.dt, np.zeros(2), np.zeros(2), np.ones(4),
                                     None if k else np.zeros(2), np.zeros(2), np.ones(4),
                                     np.r_[np.full(4, np.nan), np.zeros(len(columns) - 4)])

    def shutdown(self, timeout: float = 10.0) -> None:
        """The process is ending: close the run log (every recorded row stays), and wait for
        the logs still closing (``timeout`` s at most for each)."""
        self._end_run("control core stopped")
        for recorder in self.closing:
            recorder.wait_closed(timeout)
        self._closed_logs()

    def late(self, missed: int = 1) -> None:
        """A cycle started ``missed`` periods late (the process's clock says so): each missed
        period counts (a long one is also a stall: ``stalled``)."""
        self.late_cycles += max(int(missed), 1)
        self.status_changed = True

    def stalled(self, seconds: float) -> None:
        """The process stood still for ``seconds`` between two cycle starts (longer than
        ``STALL``; called by the loop before this cycle's liveliness events): said as the core's
        own, to every console (``Status.stall``); a run under way that long without control
        (over ``RUN_STALL``) stops and holds, its operator stays in control; and for ``RELINK``
        a console's lost token is not yet judged lost (``console_seen``)."""
        self.stall = (round(seconds, 3), self.t)
        self.relink_until = self.wall + RELINK
        said = (f"the control core stalled for {seconds:.2f} s ({int(seconds / self.dt)} "
                "cycles missed; the core's own, not a console's)")
        if seconds > RUN_STALL and self.mode in (Mode.RUNNING, Mode.APPROACH):
            self._hold(self._reference_point(), f"{said}: run stopped, holding")
        else:
            self._say(said)

    def clock(self, wall: float, lateness: float = math.nan) -> None:
        """This cycle's start on the process's monotonic clock and how late it started
        against its deadline (s; NaN where the loop does not pace it): the run log's ``t_wall``
        column and the lateness figures of the status and of the run log's sidecar."""
        self.wall = wall
        if self.said.wall != self.said.wall:  # said before the first cycle: aged from it
            self.said.wall = wall
        self.lateness.add(lateness)
        if self.closing:
            self._closed_logs()
        if self.lost_while_relinking and wall >= self.relink_until:
            for who in sorted(self.lost_while_relinking):  # not back: lost after all
                self.console_lost(who)
            self.lost_while_relinking.clear()
        if self.record is not None:
            self.record.lateness.add(lateness)

    # -- one cycle -------------------------------------------------------------------------
    def cycle(self, frame: SensorFrame) -> tuple[np.ndarray, State]:
        """The tensions for this cycle and the state to publish (the step order above): the
        controller's step (compiled where ``app.live.live_cycle`` models it, else the
        objects'), the state, the run log's row, the mode's clock."""
        self.seq += 1
        self.t = frame.t
        self.backbone_points = None if frame.backbone is None else len(frame.backbone)
        tip = frame.tip
        if tip is not None and not all(map(math.isfinite, _floats(tip))):
            tip = None  # a lost tracker sample: the outer loop holds its last correction
        live, mode = self.live, self.mode
        step = (self._compiled_step(frame, tip)
                if (live is not None and mode is not _RELAXED and mode is not _FAULT
                    and not self.open_loop and live.supports(self.controller, self.allocator))
                else self._objects_step(frame, tip))
        self.last_tensions = np.asarray(step.tensions, dtype=float).copy()
        if self.open_loop:  # what the replayed run tracked and commanded (NaN: not recorded)
            step = step._replace(desired=frame.recorded_desired, shown=_floats(
                np.full(4, np.nan) if frame.recorded_command is None
                else frame.recorded_command))
        state = self._state(frame, tip, step)
        if self.record is not None and state.mode is _RUNNING and not self._record(frame, tip,
                                                                                  step):
            return step.tensions, state
        self._advance()
        return step.tensions, state

    def _compiled_step(self, frame: SensorFrame, tip) -> "_Step":
        """The objects' steps on the same state, in one call (``app.live.live_cycle``); the
        state is read off its arrays, a list each. A failure is a FAULT at the pretension."""
        live, reason = self.live, None
        try:
            status = live.cycle(self, frame.q, frame.dq, frame.tensions, tip)
        except (ValueError, ArithmeticError) as error:
            status, reason = FORCE_NOT_FINITE, f"controller: {error}"
        if status == LIVE_OK:
            sensors, rows = live.sensors.tolist(), live.out.tolist()
            return _Step(live.command.copy(), (sensors[0], sensors[1]), (sensors[2], sensors[3]),
                         sensors[4:8], live.command.tolist(), live.reference[0], live.output,
                         ((*rows[F_HAT],), (*rows[SWITCHING],), (*rows[SURFACE],),
                          (*rows[FORCE],)))
        if status == SENSORS_NOT_FINITE:
            reason = self._not_finite(frame)
        elif reason is None:
            reason = f"controller: generalized force is not finite: {live.command[:2].tolist()}"
        self.fault(reason)
        return _Step(self._minimum_tensions(), _pair(frame.q), _pair(frame.dq),
                     _floats(frame.tensions), None, None, None, _NO_INSIDES)

    def _objects_step(self, frame: SensorFrame, tip) -> "_Step":
        """The controller object's step and the allocation; the emergency stop's ramp in
        RELAXED, the pretension in FAULT and on a replay (which plays its frames whatever)."""
        q, dq, measured = _pair(frame.q), _pair(frame.dq), _floats(frame.tensions)
        if (not all(map(math.isfinite, (*q, *dq, *measured)))
                and self.mode not in (Mode.RELAXED, Mode.FAULT)):
            self.fault(self._not_finite(frame))
        desired = output = None
        if self.mode == Mode.RELAXED and not self.open_loop:
            tensions = self.release.step(self.dt)
        elif self.mode in (Mode.RELAXED, Mode.FAULT) or self.open_loop:
            tensions = self._minimum_tensions()
        else:
            try:
                reference = self._reference()
                desired = reference.p
                output = self.controller.step(Observation(q=frame.q, dq=frame.dq, tip=tip),
                                              reference, self.dt)
                tensions = self.allocator(output.force)
            except (ValueError, ArithmeticError) as error:
                self.fault(f"controller: {error}")
                tensions, desired, output = self._minimum_tensions(), None, None
        insides = _NO_INSIDES if output is None else (
            _pair(output.f_hat), _pair(output.switching), _pair(output.s), _pair(output.force))
        return _Step(tensions, q, dq, measured, None, desired, output, insides)

    def _state(self, frame: SensorFrame, tip, step: "_Step") -> State:
        mode = self.mode  # (a fault in the step changed it)
        shown = _floats(step.tensions) if step.shown is None else step.shown
        f_hat, switching, s, force = step.insides
        return State(
            seq=self.seq, t=frame.t, mode=mode, q=step.q, dq=step.dq,
            tensions=(*step.measured,), command=(*shown,),
            tip=None if tip is None else _pair(tip),
            tip_desired=None if step.desired is None else _pair(step.desired),
            f_hat=f_hat, switching=switching, s=s,
            run_time=self.run_time if mode is _RUNNING else None, force=force,
            true_friction=(None if frame.true_friction is None
                           else _pair(frame.true_friction)),
            integral=_integral(self.controller),
            backbone=(None if frame.backbone is None
                      else tuple(tuple(row) for row in frame.backbone.tolist())))

    def _record(self, frame: SensorFrame, tip, step: "_Step") -> bool:
        """The run log's row of this cycle; False where it could not be taken (the run then
        stops and holds: a full disk must not stop the control)."""
        record = self.record
        try:
            if record.started_at is None:  # the run's first row: its clock starts
                record.started_at, record.wall_start = frame.t, self.wall
                record.late_at_start = self.late_cycles
            # the sensors' own time (a rig's clock, late cycles included), from the run's first
            # row; the reference's clock is run_time
            t = frame.t - record.started_at
            extras = (*_internals(frame, step.output), self.wall - record.wall_start)
            if record.shape is not None:
                extras = (*extras, *record.shape.row(t, frame.backbone))
            record.writer.write_row(t, frame.q, frame.dq, frame.tensions, tip, step.desired,
                                    step.tensions, extras)
            return True
        except (OSError, ValueError) as error:
            self._hold(step.desired,
                       f"recording failed, run stopped: {type(error).__name__}: {error}")
            return False

    def _not_finite(self, frame: SensorFrame) -> str:
        return (f"non-finite sensor value at t = {frame.t:.3f} s: q {list(frame.q)}, "
                f"dq {list(frame.dq)}, tensions {list(frame.tensions)}")

    def statuses(self) -> list[Status]:
        """A status for each message said since the last ones (several refusals in one cycle
        are each said, once, at most ``SAID_PER_STATUS`` of them and then their count), or the
        current status where nothing was said (the periodic one)."""
        said = self.said.take()
        now = self.status()
        return [msgspec.structs.replace(now, message=m) for m in said] or [now]

    def status(self) -> Status:
        """The core's status now, its message the last one said."""
        self.status_changed = False
        age = self.wall - self.said.wall  # (NaN before the loop's first cycle: 0)
        load = (None if not self.load_switchable else
                Load(**self.switched_load) if self.switched_load else Load())
        return Status(mode=self.mode, robot=self.robot.name, driver=self.driver_name,
                      controller=self.controller_name, trajectory=self.trajectory_name,
                      rate_hz=1.0 / self.dt, late_cycles=self.late_cycles,
                      lateness_ms=self.lateness.summary_ms() if self.lateness.count else None,
                      recording=str(self.record.writer.csv_path) if self.record else "",
                      message=self.message, operator=self.operator or "",
                      message_age=age if age > 0.0 else 0.0, load=load, stall=self.stall,
                      sensor_noise=self.sensor_noise, model=self.model_name,
                      open_loop=self.open_loop)

    # -- internals -------------------------------------------------------------------------
    def _base(self) -> tuple:
        """The mode's base of the reference, as ``control_core.cycle.base_reference`` takes
        it: (base, hold point, approach, table of the trajectory sampled at the run clock)."""
        if self.mode == Mode.APPROACH:
            return APPROACH_BASE, self.hold_point, self.approach.state, _NO_TABLE
        if self.mode == Mode.RUNNING:
            now = self.trajectory.sample(self.run_time)
            return TABLE_BASE, self.hold_point, _NO_APPROACH, np.array([[now.p, now.v, now.a]])
        return HOLD_BASE, self.hold_point, _NO_APPROACH, _NO_TABLE

    def _reference(self) -> Reference:
        """This cycle's reference: the jog moved by one cycle on top of the mode's base, by the
        compiled cycle's own ``control_core.cycle.live_reference``."""
        out = np.empty((3, 2))
        base, hold, approach, table = self._base()
        live_reference(base, hold, approach, table, 0, self.jog.state, self.jog.max_rate_m_s,
                       self.dt, np.empty(2), out)
        return Reference(p=out[0], v=out[1], a=out[2])

    def _reference_point(self) -> np.ndarray:
        """Where the reference is now (without advancing anything)."""
        out = np.empty((3, 2))
        base_reference(*self._base(), 0, out)
        return out[0] + self.jog.offset

    def _advance(self) -> None:
        """Move the mode's clock by one cycle, and change mode where a phase ends."""
        mode = self.mode
        if mode is _APPROACH:
            self.approach.elapsed += self.dt
            if self.approach.elapsed >= self.approach.duration:
                self._begin_run()
        elif mode is _RUNNING:
            self.run_time += self.dt
            if self.run_time >= self.trajectory.duration:
                self._hold(self.trajectory.end_point + self.jog.offset,
                           "run complete: holding its end point")

    def _begin_run(self) -> None:
        self.run_time = 0.0
        self.controller.reset(self.settings.seed)  # every recorded run starts alike
        if self.recorder_factory is not None:
            self.runs_started += 1
            name = (f"{time.strftime('%Y%m%d-%H%M%S')}-{self.runs_started:03d}_"
                    f"{self.trajectory_name}_{self.controller_name}").replace("+", "-")
            sidecar = self._run_sidecar(self.run_request)
            points = self.backbone_points
            shape = None if points is None else ShapeRows(points)
            if points is not None:  # as an experiment's log on this plant says it
                sidecar["shape"] = shape_sidecar(points)
            try:
                self.record = _Record(self.recorder_factory(
                    name, sidecar, LIVE_COLUMNS + (() if shape is None else shape.names)),
                    shape, self.late_cycles)
            except (OSError, ValueError) as error:  # no run without its record
                self._hold(self._reference_point(),  # (the approach's end)
                           f"run not started: cannot record it: {type(error).__name__}: "
                           f"{error}")
                return
        self._set(Mode.RUNNING, f"running {self.trajectory_name} with {self.controller_name} "
                                f"for {self.trajectory.duration:.1f} s")

    def _run_sidecar(self, request: Start) -> dict:
        """The sidecar of a run log that ``request`` starts now."""
        header = RunHeader(
            name=self.model.name, model=self.model_name or "declared", software=self.software,
            config=self.run_config,
            request=RunRequest(controller=self.controller_name,
                               trajectory=self.trajectory_name, period_s=request.period,
                               cycles=request.cycles, smooth=request.smooth,
                               seed=self.settings.seed, load_g=0.0, load_mode="constant",
                               allocation="antagonistic", mu=None))
        # the model the controller used is the run's declared one (CONVENTIONS.md)
        sidecar = {**header.sidecar(self.model.sidecar()), "driver_name": self.driver_name,
                   "started": datetime.now().astimezone().isoformat(timespec="seconds"),
                   # a tip load switched on from a console (declared: the run log has it)
                   "switched_load_at_start": self.switched_load,
                   # the sensors' stated noise (the model health's noise band), if stated
                   "sensor_noise": None if self.sensor_noise is None else
                   [float(v) for v in self.sensor_noise]}
        if self.config is not None:  # how the process set the core up, read back whole
            sidecar["core"] = self.config.to_builtins()
        return sidecar

    def _hold(self, point: np.ndarray, why: str) -> None:
        note = self._end_run(why)
        self.hold_point = np.asarray(point, dtype=float) - self.jog.offset
        self._set(Mode.HOLD, why + note)

    def _end_run(self, why: str) -> str:
        """Close the run log, if a run is on, on its writer's thread (the loop never waits for
        the disk: ``_closed_logs`` says later how it went); what to add to the status message
        (nothing today: kept for the callers' messages)."""
        if self.record is not None:
            record, self.record = self.record, None
            # (none measured where the loop does not pace itself: null, not a zero)
            lateness = record.lateness
            p50, p99, latest = (lateness.summary_ms() if lateness.count
                                else (None, None, None))
            record.writer.close(wait=False, ended=why, rows=record.writer.rows_written,
                                late_cycles=self.late_cycles - record.late_at_start,
                                lateness_ms={"p50": p50, "p99": p99, "max": latest,
                                             "cycles": lateness.count},
                                load_changes=record.load_changes)
            self.closing.append(record.writer)
        self.approach = None
        return ""

    def _closed_logs(self) -> None:
        """Say how the run logs closed since the last cycle went, where it went wrong."""
        for recorder in [r for r in self.closing if r.done]:
            self.closing.remove(recorder)
            name = recorder.csv_path.name
            if recorder.close_error is not None:
                error = recorder.close_error
                self._say(f"closing the run log {name} failed: {type(error).__name__}: "
                          f"{error}; its rows are on disk, its sidecar lacks how it ended")
            elif recorder.cut_short:
                self._say(f"the run log {name} is cut short: {recorder.cut_short}")

    def _minimum_tensions(self) -> np.ndarray:
        return np.full(4, self.robot.limits.pretension)

    def _set(self, mode: Mode, message: str) -> None:
        self.mode = mode
        self.epoch += 1
        self._say(message)

    def _refuse(self, message: str) -> None:
        """Say why a command is not carried out (the mode is kept)."""
        self._say(message)

    def _say(self, message: str) -> None:
        """Say ``message`` in the next statuses (each said once: ``statuses``)."""
        self.said.say(message, self.wall)
        self.status_changed = True

    @property
    def message(self) -> str:
        """The last message said: the status's (the process adds to the first one)."""
        return self.said.last

    @message.setter
    def message(self, message: str) -> None:
        self.said.last = message


class _Record:
    """The run log of the run under way (``writer``), its plant's own arm columns (``shape``,
    MuJoCo's), and what its sidecar says when it closes: the tip loads switched during the
    run, the lateness of its cycles and the late cycles since its first row."""

    def __init__(self, writer: RunLogWriter, shape: ShapeRows | None, late_cycles: int) -> None:
        self.writer, self.shape = writer, shape
        self.load_changes: list[dict] = []
        self.lateness = LatenessHistogram()
        self.started_at: float | None = None  # the first row's frame t (the run's clock)
        self.wall_start = math.nan  # ... and the process's clock then
        self.late_at_start = late_cycles  # the core's late cycles then (set again at it)


class _Said:
    """What the core says: the last message (``last``, the status's), the wall time it was
    said at (``wall``; NaN before the loop), and those said since the last statuses, each
    once, in order, at most ``SAID_PER_STATUS`` and then their count."""

    def __init__(self, first: str) -> None:
        self.last, self.wall = first, math.nan
        self.unsaid: list[str] = []
        self.cut = 0  # messages beyond SAID_PER_STATUS since the last statuses

    def say(self, message: str, wall: float) -> None:
        self.last, self.wall = _bounded(message), wall
        if len(self.unsaid) < SAID_PER_STATUS:
            self.unsaid.append(self.last)
        else:
            self.cut += 1

    def take(self) -> list[str]:
        """The messages said since the last ``take``, the count of those cut last."""
        said, cut = self.unsaid, self.cut
        self.unsaid, self.cut = [], 0
        if cut:
            said.append(f"{cut} more message{'s' if cut > 1 else ''} in the same cycle, not "
                        f"shown; the last: {self.last}")
        return said


class _Release:
    """The emergency stop's ramp: from the last command before it (``start``) down to the
    pretension (``floor``) along a straight line over ``ramp`` s, never below either (so never
    negative); the pretension once it is over. Made by the emergency stop, stepped by each
    RELAXED cycle."""

    def __init__(self, start: np.ndarray, floor: np.ndarray, ramp: float) -> None:
        self.start, self.floor = np.array(start, dtype=float), np.array(floor, dtype=float)
        self.ramp, self.elapsed = ramp, 0.0

    def step(self, dt: float) -> np.ndarray:
        """This cycle's tensions (the ramp is under way from its first cycle)."""
        self.elapsed += dt
        remaining = max(0.0, 1.0 - self.elapsed / self.ramp) if self.ramp > 0.0 else 0.0
        return self.floor + remaining * np.maximum(self.start - self.floor, 0.0)


class _Step(NamedTuple):
    """One cycle's step, as ``ControlCore.cycle`` publishes and records it."""

    tensions: np.ndarray  # N, the command
    q: tuple  # the state's sensors, as published
    dq: tuple
    measured: list
    shown: list | None  # the state's command where the step has it as a list already
    desired: np.ndarray | None  # m, the reference's tip (None: no controller ran)
    output: object  # the controller's ControlOutput (None: none ran)
    insides: tuple  # f_hat, the switching term, s, F_d: a pair each


_NO_INSIDES = ((0.0, 0.0),) * 4
_NO_APPROACH, _NO_TABLE = np.zeros(6), np.zeros((1, 3, 2))  # (a base that reads neither)


def _floats(values: object) -> list[float]:
    """Python floats of an array or a sequence (at 1 kHz, numpy's scalars cost: a list)."""
    return np.asarray(values, dtype=float).tolist()


def _integral(controller: object) -> tuple[float, float]:
    """AFSMC-RA's outer-loop integral z (m) after this cycle; (0, 0) for the other controllers."""
    outer = getattr(controller, "outer_loop", None)
    return (0.0, 0.0) if outer is None else (float(outer.state[3]), float(outer.state[4]))


def _pair(values: object) -> tuple[float, float]:
    a, b = np.asarray(values, dtype=float).tolist()
    return (a, b)


class RunFolder:
    """Where a live core's run logs go: ``NAME.csv`` / ``NAME.json`` (tdcr-run/1), with the
    columns an experiment's logs have too (``INTERNAL_COLUMNS``) and the wall clock
    (``LIVE_COLUMNS``). Called by ``ControlCore`` as its recorder factory."""

    BYTES_PER_FIELD = 22  # a float's shortest repr and its comma, at most about

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)

    def __call__(self, name: str, sidecar: dict,
                 columns: tuple[str, ...] = LIVE_COLUMNS) -> RunLogWriter:
        return RunLogWriter(self.folder / name, sidecar, columns, background=True)

    def problem(self, rows: int, fields: int) -> str | None:
        """Why a log of ``rows`` rows of ``fields`` fields cannot be written here, or None:
        the folder refuses a file, or has less room than the log needs. Called by
        ``ControlCore.prepare_start`` before the approach, off the loop's thread."""
        try:
            with tempfile.TemporaryFile(dir=self.folder, prefix=".tdcr-probe-") as probe:
                probe.write(b"\n")
                probe.flush()
            free = shutil.disk_usage(self.folder).free
        except OSError as error:
            return (f"cannot write run logs in {self.folder}: {type(error).__name__}: "
                    f"{error.strerror or error}")
        needed = rows * fields * self.BYTES_PER_FIELD
        if free < needed:
            return (f"the record folder {self.folder} has {free / 1e6:.1f} MB free; this run's "
                    f"log needs about {needed / 1e6:.1f} MB")
        return None


def recorder_in(folder: Path) -> RunFolder:
    """The run logs written to ``folder`` (``RunFolder``)."""
    return RunFolder(folder)


def corrected_model(robot: Robot, command: UseModel) -> Robot:
    """``robot`` with ``command``'s modulus, capstan coefficient and effects, each checked
    against the robot file's range (``control_core.robot``'s schemas)."""
    source = f"model {_name(command.name)}"
    effects = {key: int(value) if MODEL_EFFECTS_SCHEMA.get(key) is not None
               and MODEL_EFFECTS_SCHEMA[key].kind == "int" and float(value).is_integer()
               else value for key, value in command.effects.items()}
    values = read_section(effects, MODEL_EFFECTS_SCHEMA, source=source, section="model_effects")
    changes: dict = {"effects": ModelEffects(**values), "name": _name(command.name)}
    if command.E is not None:
        changes["E"] = read_section({"E": command.E}, {"E": ROBOT_SCHEMA["E"]}, source=source,
                                    section="robot")["E"]
    if command.friction_mu is not None:
        if robot.friction is None:
            raise ValueError("the declared model has no friction to rescale")
        mu = read_section({"mu": command.friction_mu}, {"mu": FRICTION_SCHEMA["mu"]},
                          source=source, section="friction")["mu"]
        changes["friction"] = replace(robot.friction, mu=mu)
    return robot.replace(**changes)


def _internals(frame: SensorFrame, output) -> np.ndarray:
    """The ``INTERNAL_COLUMNS`` of a recorded row: the simulator's truth (NaN on a real
    plant), then f_hat, the switching term, s and F_d."""
    nan2 = (np.nan, np.nan)
    truth = [*(nan2 if frame.true_tip is None else frame.true_tip),
             *(nan2 if frame.true_friction is None else frame.true_friction)]
    return np.array([*truth, *output.f_hat, *output.switching, *output.s, *output.force])


# the modes a cycle compares with, looked up once: on Python 3.11 an enum member's lookup
# (``Mode.RUNNING``) costs about 0.2 us, and a cycle makes a dozen
_APPROACH, _RUNNING, _RELAXED, _FAULT = Mode.APPROACH, Mode.RUNNING, Mode.RELAXED, Mode.FAULT
STALL = 0.25  # s: a cycle this late is a stall of the core, said in the status
RUN_STALL = 1.0  # s: a run that went this long without control stops (the operator holds)
# s: after a stall, how long the core waits for its links to be made again before it judges
# a console's lost token: the lease (a link lapses after it) and zenoh's reconnection attempts
RELINK = 2 * LEASE_S + 1.0
MAX_LOAD_G = 200.0  # g: a switched load at most twice the paper's largest
NAME_LIMIT = 64  # characters of a console's name a message repeats


MESSAGE_LIMIT = 1000  # characters of a status message (a driver's error text may be long)
# messages said in one cycle's statuses, at most: a cycle takes at most COMMANDS_PER_CYCLE (16)
# commands, and a refused flood is said in one counted message, so more is a rare burst
SAID_PER_STATUS = 24


def _load_text(load: dict | None) -> str:
    return "no load" if load is None else f"{load['grams']:g} g ({load['mode']})"


def _name(who: str) -> str:
    """A console's name as a message says it: bounded (a peer may send any string)."""
    return who if len(who) <= NAME_LIMIT else who[:NAME_LIMIT] + "..."


def _shown(value: str) -> str:
    """A string a command sent, quoted as a refusal repeats it: bounded."""
    return repr(value) if len(value) <= NAME_LIMIT else repr(value[:NAME_LIMIT]) + "..."


def _bounded(message: str) -> str:
    return message if len(message) <= MESSAGE_LIMIT else message[:MESSAGE_LIMIT] + "..."
