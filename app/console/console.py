"""The operator console: a viser web page on the bus, for one arm's control core.

It shows the arm (the constant-curvature backbone of the measured q, or the plant's own disks
where its state carries them - the MuJoCo plant's real shape -, the tracked tip and the
reference), the mode and the core's last message, live plots of the tracking error and the tendon
tensions, and of the controller's insides: F_d, the switching term (W_hat, or W sgn(s) for SMC),
the friction estimate f_hat beside a simulator's true friction, and the sliding variable s, all
over one time window the operator chooses. It sends the core its commands (start a trajectory,
stop, jog, emergency stop, reset). It holds no control policy: every command is a message of
``app.wire.messages``, and what the core does with it comes back in its status.

The page is served on 127.0.0.1 unless told otherwise. Scene and plots are redrawn at
``redraw_hz`` from the latest state; the states in between only feed the plots' history, and a
plot sends at most ``PLOT_POINTS`` points (every n-th row of its window), so what a redraw costs
the browsers does not grow with the core's rate or the window. The redraw runs in its own
thread, never in the bus's: a slow browser delays the page, not the states.
"""

from __future__ import annotations

import collections
import contextlib
import getpass
import re
import socket
import sys
import threading
import time
from pathlib import Path

import msgspec
import numpy as np

from control_core import CONTROLLER_KINDS, Robot
from control_core.kinematics import backbone, disk_frames, tendon_paths, tip_position
from control_core.trajectory_files import bundled_trajectories, read_trajectory_spec

from app.wire.bus import Bus
from app.console.history import History
from app.console.model_panel import ModelPanel
from app.wire.messages import (CONSOLE_NAME, Command, EmergencyStop, Jog, Load, Mode,
                               ProtocolError, ReleaseControl, Reset, SetLoad, Start, State,
                               Status, Stop, TakeControl, decode, encode, keys)

WINDOW_S = 10.0  # s of history the plots show, until the operator picks another window
MAX_WINDOW_S = 60.0  # s of history kept
PLOT_POINTS = 600  # points a plot sends at most per redraw
# the history's columns: t, tracked and model error (mm), T1..T4, F_d, W, f_hat, true f, s (mm/s),
# AFSMC-RA's outer-loop integral z (mm)
TIME, TRACKED, MODEL = 0, 1, 2
TENSIONS, FORCE, SWITCHING, F_HAT, TRUE_F, SURFACE = (slice(3, 7), slice(7, 9), slice(9, 11),
                                                      slice(11, 13), slice(13, 15),
                                                      slice(15, 17))
INTEGRAL = slice(17, 19)
# the initial camera and the point it looks at, in arm lengths (L + H): the arm's middle seen
# from 3 lengths away (the view between the two side panels), 70 degrees off its axis from
# the tip's side, between the x-z and y-z bending planes (35 degrees above x-z, from -x: the
# base on the left of the view, the tip on its right)
CAMERA_AT = np.array([0.0, 0.0, 0.5])
CAMERA_FROM = CAMERA_AT + 3.0 * np.array([-np.sin(np.radians(70.0)) * np.cos(np.radians(35.0)),
                                          np.sin(np.radians(70.0)) * np.sin(np.radians(35.0)),
                                          np.cos(np.radians(70.0))])
DISKS = 12  # spacer disks drawn (a drawing choice: the model has none)
TENSION_RED = 15.0  # N: a tendon at this tension or more is drawn red
SLACK, TAUT = np.array([170.0, 170.0, 170.0]), np.array([220.0, 40.0, 40.0])
STALE_AFTER = 0.5  # s without a state from a live core: the page says the arm shown is old
ERROR_TITLE = "tracking error (mm)"
TRAJECTORIES = bundled_trajectories()
MESSAGE_FRESH = 30.0  # s: an older status message is shown as an earlier one
PADDING = (14, 24, 0, 0)  # px about a plot (top, right, bottom, left): room for the top y label
Y_LABELS = 62  # px of the y axis: "-0.025" whole (uPlot's 50 cut its sign)
ASPECT = 2.4  # a plot's width over its height
INSIDES_WIDTH = 440  # px of the insides' panel: four plots in view on a laptop's screen
# the modes in which the core takes each command (app.live.core): the rest are disabled
STARTS_IN = (Mode.IDLE, Mode.HOLD)
STOPS_IN = (Mode.RUNNING, Mode.APPROACH)
JOGS_IN = (Mode.IDLE, Mode.APPROACH, Mode.RUNNING, Mode.HOLD)
RESETS_IN = (Mode.RELAXED, Mode.FAULT)


class Console:
    def __init__(self, robot: Robot, bus: Bus, *, host: str = "127.0.0.1", port: int = 8080,
                 arm: str = "tdcr", redraw_hz: float = 20.0, rerun_port: int | None = None,
                 name: str | None = None, record: Path | str = "runs") -> None:
        """``name``: this operator station's, on the bus (its token, its commands) and in every
        page; None: user@host, or user@host-2, -3... where a console of that name is on the
        bus already. A ``name`` taken on the bus is refused (ValueError)."""
        import viser

        self.robot, self.bus, self.names = robot, bus, keys(arm)
        self.id = station_name(bus, self.names["alive_console"], name)
        self.starting: str | None = None  # what the page says until a core is on the bus
        self.rerun = None
        if rerun_port is not None:  # states streamed to a Rerun viewer as they arrive
            from app.records.rerun_sink import LiveStream
            self.rerun = LiveStream(robot, rerun_port)
        self.redraw_period = 1.0 / redraw_hz
        self._lock = threading.Lock()
        self._state: State | None = None
        self._state_arrived = 0.0  # monotonic time of the latest state
        self._last_tip: tuple[float, float] | None = None  # the latest tracker sample
        self._status: Status | None = None
        self._said_at = 0.0  # when the status's message was said (time.time())
        self._latest_shown = 0.0  # monotonic time the latest values were last written
        # the columns of every state (TIME ... SURFACE), MAX_WINDOW_S of them at up to 1 kHz
        self._history = History(int(MAX_WINDOW_S * 1000), INTEGRAL.stop)
        self._trail: collections.deque[np.ndarray] = collections.deque(
            maxlen=int(WINDOW_S * 60))  # the tracked tip's last samples
        self._stop = threading.Event()
        self.server = viser.ViserServer(host=host, port=port, label="tdcr console",
                                        verbose=False)
        self.port = self.server.get_port()  # viser moves to the next free port if taken
        self._build_scene()
        self._build_gui()
        bus.subscribe(self.names["state"], self._on_state)
        bus.subscribe(self.names["status"], self._on_status)
        self.cores_alive: set[str] = set()  # the liveliness keys of the cores seen
        self.model_panel = ModelPanel(self, self._model_tab, Path(record))
        bus.watch_alive(self.names["alive_core"] + "/*", self._on_core_alive)
        bus.declare_alive(f"{self.names['alive_console']}/{self.id}")
        self._thread = threading.Thread(target=self._redraw_loop, name="console redraw",
                                        daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.port}"

    # -- layout ----------------------------------------------------------------------------
    def _build_scene(self) -> None:
        scene = self.server.scene
        scene.set_up_direction("+y")  # CONVENTIONS.md: gravity along -y
        length = self.robot.L + self.robot.H
        # a floor below the workspace, and a three-quarter view of the arm: from its side (the
        # backbone along z shows its whole length, not a stub inside the disks as seen along
        # it), above and between the x-z and y-z bending planes
        scene.add_grid("/grid", width=2 * length, height=2 * length, plane="xz",
                       cell_size=0.01, section_size=0.05, position=(0.0, -0.6 * length, 0.0))
        camera = self.server.initial_camera
        camera.position = CAMERA_FROM * length
        camera.look_at = CAMERA_AT * length
        camera.up = (0.0, 1.0, 0.0)
        # the backbone, its spacer disks, and the four tendons through them, coloured by their
        # measured tension (grey: slack, red: TENSION_RED N or more)
        self.arm = scene.add_spline_catmull_rom(
            "/arm", points=backbone(self.robot, np.zeros(2), 16), thickness=0.3 * self.robot.R,
            color=(70, 110, 160))
        centres, rotations = disk_frames(self.robot, np.zeros(2), DISKS)
        self.disks = None
        self._add_disks(centres, _quaternions(rotations))
        segments, colours = self._tendon_segments(np.zeros(2), np.zeros(4))
        self.tendons = scene.add_line_segments("/tendons", points=segments, colors=colours,
                                               thickness=0.0012)
        self.tip = scene.add_icosphere("/tip", radius=0.004, color=(40, 160, 60), visible=False)
        self.desired = scene.add_icosphere("/desired", radius=0.004, color=(220, 60, 40),
                                           opacity=0.8)
        self.trail = scene.add_point_cloud("/trail", points=np.zeros((1, 3)),
                                           colors=(40, 160, 60), point_size=0.0015,
                                           visible=False)

    def _add_disks(self, centres: np.ndarray, wxyzs: np.ndarray) -> None:
        """The spacer disks as one batch of ``len(centres)`` (replacing the batch there was)."""
        if self.disks is not None:
            self.disks.remove()
        vertices, faces = _disk_mesh(1.25 * self.robot.R, 0.001)
        self.disks = self.server.scene.add_batched_meshes_simple(
            "/disks", vertices, faces, batched_wxyzs=wxyzs, batched_positions=centres,
            batched_colors=(150, 150, 160), side="double", opacity=0.45)

    def _build_gui(self) -> None:
        gui = self.server.gui
        # a fixed side panel (the plots need the width), the 3-D view between it and the
        # insides: nothing floats over the arm
        gui.configure_theme(control_width="large")
        gui.main_panel.dock_right()  # (after configure_theme, which resets the placement)
        # on top of every tab: the status, who is in control, and the emergency stop
        self.status_text = gui.add_markdown("**waiting for the control core...**")
        self.control_text = gui.add_markdown(_control_markdown("", self.id))
        estop = gui.add_button("EMERGENCY STOP", color="red")
        self._build_controls()
        self._build_main_plots()
        # the insides in a panel of their own, docked on the left, all in view at once (in the
        # control panel they were below its fold); the operator may move it
        panel = gui.add_panel()
        self._insides = panel.add_tab("Controller insides")
        with self._insides:
            self._build_insides()
        # the model's health, "Analyse run" and "Use corrected model" (app/console/model_panel)
        self._model_tab = panel.add_tab("Model")
        panel.dock_left()
        panel.set_width(INSIDES_WIDTH)
        # what each control needs to be enabled (the emergency stop: always, from every
        # console): in control, and a mode in which the core takes it
        starts = (self.controller, self.trajectory, self.period, self.cycles, self.smooth,
                  self.start_button)
        self._needs: tuple = (
            *((control, "start") for control in starts), (self.stop_button, "stop"),
            (self.jog, "jog"), (self.jog_button, "jog"), (self.reset_button, "reset"),
            (self.load_grams, "load"), (self.load_mode, "load"), (self.apply_load, "load"),
            (self.release_button, "release"), (self.take_button, "take"))
        self._disabled: list[bool | None] = [None] * len(self._needs)
        self._set_controls(None, None)
        estop.on_click(lambda _: self.send(EmergencyStop()))

    def _build_controls(self) -> None:
        gui = self.server.gui
        with gui.add_folder("Control"):
            take = self.take_button = gui.add_button("Take control")
            release = self.release_button = gui.add_button("Release control")
        with gui.add_folder("Run"):
            self.controller = gui.add_dropdown("Controller", CONTROLLER_KINDS,
                                               initial_value=Start().controller)
            self.trajectory = gui.add_dropdown("Trajectory", TRAJECTORIES,
                                               initial_value="circle")
            lead_ins = ", ".join(f"{name} {read_trajectory_spec(name).lead_in:g} s"
                                 for name in TRAJECTORIES)
            self.period = gui.add_number(
                "Period (s)", 20.0, min=2.0, max=120.0, step=1.0,
                hint="one cycle of the path; the run also has the trajectory file's lead-in "
                     f"from the centre ({lead_ins})")
            self.cycles = gui.add_number("Cycles", 2, min=1, max=20, step=1)
            self.smooth = gui.add_checkbox(
                "Smooth", False, hint="the jerk-limited variant: the path through an FIR "
                                      "smoother, no jumps of velocity at its corners (Sec. 3.5)")
            start = self.start_button = gui.add_button("Start", icon=None)
            stop = self.stop_button = gui.add_button("Stop")
        with gui.add_folder("Jog"):
            self.jog = gui.add_vector2("Offset (mm)", (0.0, 0.0), min=(-10.0, -10.0),
                                       max=(10.0, 10.0), step=0.5)
            jog = self.jog_button = gui.add_button("Jog to offset")
        with gui.add_folder("Simulator load"):  # the paper's Figs. 9-10, switched live
            self.load_text = gui.add_markdown(_load_markdown(None))
            self.load_grams = gui.add_dropdown("Tip load", ("0 g", "50 g", "100 g"),
                                               initial_value="0 g",
                                               hint="the simulator's only; the controller is "
                                                    "not told of it")
            self.load_mode = gui.add_dropdown("Hung", ("constant", "pulley"),
                                              initial_value="constant",
                                              hint="from the tip, or sideways through a pulley")
            apply_load = self.apply_load = gui.add_button("Apply load")
        with gui.add_folder("After a stop"):
            reset = self.reset_button = gui.add_button(
                "Reset", hint="after an emergency stop or a fault: back to the straight arm, "
                              "the tip load off")
        start.on_click(lambda _: self.send(Start(
            controller=self.controller.value, trajectory=self.trajectory.value,
            period=float(self.period.value), cycles=int(self.cycles.value),
            smooth=bool(self.smooth.value))))
        stop.on_click(lambda _: self.send(Stop()))
        jog.on_click(lambda _: self.send(Jog(dx=self.jog.value[0] * 1e-3,
                                             dy=self.jog.value[1] * 1e-3)))
        reset.on_click(lambda _: self.send(Reset()))
        apply_load.on_click(lambda _: self.send(SetLoad(
            grams=float(self.load_grams.value.split()[0]), mode=self.load_mode.value)))
        take.on_click(lambda _: self.send(TakeControl()))
        release.on_click(lambda _: self.send(ReleaseControl()))

    def _plot(self, series: tuple[dict, ...], title: str, span: tuple[float, float]):
        """A live plot of ``len(series) - 1`` curves against time, its legend the curves' names
        (the latest values are in the line below it: a live legend reads "--" until hovered).
        ``span``: the y range it shows at least (uPlot's own for flat data, a controller off
        in RELAXED, was a single "0" tick or 0-100)."""
        low, high = span
        y_range = {"min": {"pad": 0.1, "soft": low, "mode": 1},
                   "max": {"pad": 0.1, "soft": high, "mode": 1}}
        return self.server.gui.add_uplot(
            data=(np.zeros(1),) * len(series), series=series, title=title, aspect=ASPECT,
            scales={"x": {"time": False},  # t is seconds, not a clock time
                    "y": {"range": y_range}},
            axes=({}, {"size": Y_LABELS}), legend={"live": False}, padding=PADDING)

    def _build_main_plots(self) -> None:
        gui = self.server.gui
        self.window = gui.add_slider(
            "Plot window (s)", min=2.0, max=MAX_WINDOW_S, step=1.0, initial_value=WINDOW_S,
            hint="the time every plot shows (these and the controller's insides), up to the "
                 "latest state")
        # the tracked tip's error is the true one; the model's tip from the encoders' q (Eq. 2)
        # is shown beside it, so a rig without a tracker has an error plot too, and the gap
        # between the two is what the kinematic model misses
        self._tracker_shown = False
        self.error_plot = self._plot(_error_series_config(False), ERROR_TITLE, (0.0, 0.5))
        self.error_latest = gui.add_markdown("")
        self.tension_plot = self._plot(
            ({"label": "t (s)"}, {"label": "T1", "stroke": "red"},
             {"label": "T2", "stroke": "green"}, {"label": "T3", "stroke": "blue"},
             {"label": "T4", "stroke": "orange"}), "tensions (N)", (0.0, 1.0))
        self.tension_latest = gui.add_markdown("")

    def _build_insides(self) -> None:
        gui = self.server.gui
        self.force_plot = self._plot(_pair_series("F_d"), "F_d (N), the force before Eq. 12",
                                     (-0.05, 0.05))
        self.force_latest = gui.add_markdown("")
        self.switching_plot = self._plot(_pair_series("W"),
                                         "switching term W_hat, SMC: W sgn(s) (N)",
                                         (-0.05, 0.05))
        self.switching_latest = gui.add_markdown("")
        self._truth_shown = False
        self.friction_plot = self._plot(_friction_series(False), "friction estimate f_hat (N)",
                                        (-0.05, 0.05))
        self.friction_latest = gui.add_markdown("")
        self.sliding_plot = self._plot(_pair_series("s"), "sliding variable s (mm/s)",
                                       (-0.5, 0.5))
        self.sliding_latest = gui.add_markdown("")
        self.integral_plot = self._plot(
            ({"label": "t (s)"}, *({"label": f"z {axis}", "stroke": colour}
                                   for axis, colour in zip("xy", _PAIR_COLOURS))),
            "outer-loop integral z (mm), AFSMC-RA's model-error estimate", (-0.05, 0.05))
        self.integral_latest = gui.add_markdown("")

    # -- bus ---------------------------------------------------------------------------------
    def send(self, command: Command) -> None:
        """Publish ``command`` as this console's (the core obeys the console in control)."""
        key = self.names["estop" if isinstance(command, EmergencyStop) else "command"]
        self.bus.publish(key, encode(msgspec.structs.replace(command, console=self.id)))

    def _set_controls(self, status: Status | None, alive: bool) -> None:
        """Enable what this console may use now, disable the rest (only on a change: every
        assignment is a message to every browser): nothing while no core is on the bus; Take
        control while this console is not in control (another's is asked to hand over, in the
        status); the rest while in control, each in the modes the core takes it in."""
        live = status is not None and alive
        mine = live and status.operator == self.id
        mode = status.mode if live else None
        runs = mine and not status.open_loop  # a replay plays its frames: nothing to run
        allowed = {"take": live and not mine, "release": mine,
                   "start": runs and mode in STARTS_IN, "stop": runs and mode in STOPS_IN,
                   "jog": runs and mode in JOGS_IN, "reset": mine and mode in RESETS_IN,
                   "load": runs and status.load is not None}
        for k, (control, need) in enumerate(self._needs):
            disabled = not allowed[need]
            if self._disabled[k] != disabled:
                self._disabled[k] = disabled
                control.disabled = disabled

    def _on_state(self, key: str, payload: bytes) -> None:
        try:
            state = decode(payload, key=key, expect=State)
        except ProtocolError:
            return  # another protocol's peer: shown nothing rather than misread
        with self._lock:
            if self._state is not None and state.t < self._state.t:  # the core was reset
                self._history.clear()
                self._trail.clear()
                self._last_tip = None
            self._state, self._state_arrived = state, time.monotonic()
            if state.tip is not None:  # every sample, not only those a redraw happens to see
                self._last_tip = state.tip
                self._trail.append(np.array([*state.tip, np.nan]))  # z: set when drawn
            truth = (np.nan, np.nan) if state.true_friction is None else state.true_friction
            self._history.append((state.t, *self._errors(state), *state.tensions,
                                  *state.force, *state.switching, *state.f_hat, *truth,
                                  *(1e3 * np.array(state.s)), *(1e3 * np.array(state.integral))))
        self.model_panel.add_state(state)
        if self.rerun is not None:
            self.rerun.add(state)

    def _errors(self, state: State) -> tuple[float, float]:
        """mm from the reference: of the tracked tip, and of the model's tip from q (NaN where
        there is no reference, or no tracker sample)."""
        if state.tip_desired is None:
            return np.nan, np.nan
        model = tip_position(self.robot, np.array(state.q))
        tracked = (np.nan if state.tip is None
                   else float(np.hypot(*np.subtract(state.tip, state.tip_desired))) * 1e3)
        return tracked, float(np.hypot(*(model - state.tip_desired))) * 1e3

    def _on_status(self, key: str, payload: bytes) -> None:
        try:
            status = decode(payload, key=key, expect=Status)
        except ProtocolError as error:
            status = Status(mode=Mode.FAULT, message=f"console: {error}")
        with self._lock:
            # on this machine's clock (the core's age of it, less the bus's milliseconds)
            self._said_at = time.time() - status.message_age
            self._status = status
        self.model_panel.add_status(status)

    def _on_core_alive(self, key: str, alive: bool) -> None:
        with self._lock:
            (self.cores_alive.add if alive else self.cores_alive.discard)(key)

    def core_is_up(self, pid: int) -> bool:
        """Whether the core with process id ``pid`` holds its liveliness token."""
        with self._lock:
            return f"{self.names['alive_core']}/{pid}" in self.cores_alive

    # -- drawing -----------------------------------------------------------------------------
    def _redraw_loop(self) -> None:
        reported: set[str] = set()
        while not self._stop.wait(self.redraw_period):
            try:
                self._redraw()
            except Exception as error:  # the page must keep updating: say it once, go on
                if type(error).__name__ not in reported:
                    reported.add(type(error).__name__)
                    print(f"console: redraw failed: {type(error).__name__}: {error}",
                          file=sys.stderr, flush=True)

    def _redraw(self) -> None:
        """One redraw of the page (``_redraw_loop``, every ``redraw_period``): what arrived,
        taken under the lock, then the texts, the arm and the plots."""
        with self._lock:
            state, status, alive = self._state, self._status, bool(self.cores_alive)
            state_age = None if state is None else time.monotonic() - self._state_arrived
            last_tip = self._last_tip
            history = self._history.window(float(self.window.value))
            trail = np.array(self._trail) if self._trail else None
        run_time = None if state is None else state.run_time
        said = None if status is None else self._said_at
        self._show_texts(status, alive, state_age, run_time, said)
        if self.rerun is not None:
            self.rerun.flush()
        if state is None:
            return
        self._draw_arm(state, last_tip, trail)
        if history is not None:
            self._draw_plots(state, history, run_time)

    def _show_texts(self, status: Status | None, alive: bool, state_age: float | None,
                    run_time: float | None, said: float | None) -> None:
        """The status, the control and the load lines, and the buttons' states."""
        text = _status_markdown(status, alive, state_age, run_time, said, self.starting)
        if text != self.status_text.content:
            self.status_text.content = text
        operator = status.operator if status is not None and alive else ""
        self._set_controls(status, alive)
        control = _control_markdown(operator, self.id)
        if control != self.control_text.content:
            self.control_text.content = control
        load = _load_markdown(status.load if status is not None and alive else None)
        if load != self.load_text.content:
            self.load_text.content = load

    def _draw_arm(self, state: State, last_tip, trail: np.ndarray | None) -> None:
        """The arm of ``state`` (the plant's own or the CC curve of q), its tendons, the tracked
        tip, its trail and the desired tip."""
        if state.backbone is not None:  # the plant's own arm (MuJoCo): its disks, its tip
            poses = np.array(state.backbone)
            points, centres, wxyzs = poses[:, :3], poses[:-1, :3], poses[:-1, 3:]
            segments, colours = _tendon_segments_of(self.robot.R, centres, _rotations(wxyzs),
                                                    np.array(state.tensions))
        else:  # the CC curve of the measured q
            points = backbone(self.robot, np.array(state.q), 16)
            centres, rotations = disk_frames(self.robot, np.array(state.q), DISKS)
            wxyzs = _quaternions(rotations)
            segments, colours = self._tendon_segments(np.array(state.q),
                                                      np.array(state.tensions))
        height = float(points[-1, 2])  # the tracker gives x, y: drawn at the tip's z
        if len(centres) != len(self.disks.batched_positions):  # another plant's disk count
            self._add_disks(centres, wxyzs)
        with self.server.atomic():
            self.arm.points = points
            self.disks.batched_positions = centres
            self.disks.batched_wxyzs = wxyzs
            self.tendons.points, self.tendons.colors = segments, colours
            self.tip.visible = last_tip is not None  # no tracker sample: no tracked-tip marker
            if last_tip is not None:
                self.tip.position = np.array([*last_tip, height])
            self.trail.visible = trail is not None  # (cleared by a core's reset)
            if trail is not None:
                trail[:, 2] = height
                self.trail.points = trail
            if state.tip_desired is not None:
                self.desired.position = np.array([*state.tip_desired, height])

    def _draw_plots(self, state: State, history: np.ndarray, run_time: float | None) -> None:
        """The plots of the history window (every n-th row, at most ``PLOT_POINTS``) and,
        every ``LATEST_PERIOD``, their latest values."""
        errors, tracked = _error_data(history)
        stride = max(1, -(-len(history) // PLOT_POINTS))  # every n-th row of the window
        if errors is not None:
            errors = tuple(column[::stride] for column in errors)
        history = history[::stride].copy()
        # the x axis: the run's own time while a run is on (its rows before the run start
        # below 0), else the core's (s since it started)
        offset = 0.0 if run_time is None else state.t - run_time
        history[:, TIME] -= offset
        if errors is not None:
            errors = (errors[0] - offset, *errors[1:])
        tensions = history[np.all(np.isfinite(history[:, TENSIONS]), axis=1)]
        truth = bool(np.all(np.isfinite(history[:, TRUE_F])))  # a simulator says its friction
        # no reference in the window (RELAXED, FAULT): the last window stays, and says so
        title = ERROR_TITLE if errors is not None else f"{ERROR_TITLE}: no reference now"
        with self.server.atomic():
            if title != self.error_plot.title:
                self.error_plot.title = title
            if errors is not None:
                if tracked != self._tracker_shown:
                    self._tracker_shown = tracked
                    self.error_plot = self._rebuilt(self.error_plot, None,
                                                    _error_series_config(tracked), errors)
                self.error_plot.data = errors
            if len(tensions) > 1:
                self.tension_plot.data = (tensions[:, TIME], *tensions[:, TENSIONS].T)
            t = history[:, TIME]
            self.force_plot.data = (t, *history[:, FORCE].T)
            self.switching_plot.data = (t, *history[:, SWITCHING].T)
            self.sliding_plot.data = (t, *history[:, SURFACE].T)
            self.integral_plot.data = (t, *history[:, INTEGRAL].T)
            friction = (t, *history[:, F_HAT.start:TRUE_F.stop if truth else F_HAT.stop].T)
            if truth != self._truth_shown:  # no NaN may reach uPlot: no truth, no series
                self._truth_shown = truth
                self.friction_plot = self._rebuilt(
                    self.friction_plot, self._insides, _friction_series(truth), friction,
                    title=("friction: f_hat and the simulator's (dashed) (N)" if truth
                           else "friction estimate f_hat (N)"))
            self.friction_plot.data = friction
            now = time.monotonic()
            if now - self._latest_shown >= LATEST_PERIOD:
                self._latest_shown = now
                self._show_latest(history, errors, tracked, run_time, truth)

    def _show_latest(self, history: np.ndarray, errors, tracked: bool,
                     run_time: float | None, truth: bool) -> None:
        """Each plot's latest values, in the line below it."""
        when = (f"run time {history[-1, TIME]:.1f} s" if run_time is not None
                else f"t {history[-1, TIME]:.1f} s since the core started")
        latest = history[-1]
        if errors is None:
            error = f"{when}: no reference"
        else:
            names = ("tracker", "model tip") if tracked else ("model tip",)
            values = [errors[1][-1], errors[2][-1]] if tracked else [errors[2][-1]]
            error = _latest(when, names, values, "mm")
        lines = ((self.error_latest, error),
                 (self.tension_latest, _latest(when, ("T1", "T2", "T3", "T4"),
                                               latest[TENSIONS], "N")),
                 (self.force_latest, _latest(when, ("F_d1", "F_d2"), latest[FORCE], "N")),
                 (self.switching_latest, _latest(when, ("W1", "W2"), latest[SWITCHING], "N")),
                 (self.sliding_latest, _latest(when, ("s1", "s2"), latest[SURFACE], "mm/s")),
                 (self.integral_latest, _latest(when, ("z x", "z y"), latest[INTEGRAL], "mm")),
                 (self.friction_latest, _latest(
                     when, ("f_hat1", "f_hat2") + (("true f1", "true f2") if truth else ()),
                     latest[F_HAT.start:TRUE_F.stop if truth else F_HAT.stop], "N")))
        for handle, text in lines:
            if handle.content != text:
                handle.content = text

    def _tendon_segments(self, q: np.ndarray, tensions: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray]:
        """Line segments (4 (DISKS - 1), 2, 3) of the tendons between the disks, and their
        colours by tension (a non-finite reading is drawn slack)."""
        paths = tendon_paths(self.robot, q, DISKS)
        segments = np.stack([paths[:, :-1], paths[:, 1:]], axis=2).reshape(-1, 2, 3)
        share = np.clip(np.nan_to_num(tensions, nan=0.0) / TENSION_RED, 0.0, 1.0)
        colours = ((1.0 - share)[:, None] * SLACK + share[:, None] * TAUT).astype(np.uint8)
        per_segment = np.repeat(colours, DISKS - 1, axis=0)
        return segments, np.repeat(per_segment[:, None, :], 2, axis=1)

    def _rebuilt(self, plot, folder, series: tuple[dict, ...], data: tuple[np.ndarray, ...],
                 title: str | None = None):
        """``plot`` with other series, as a new chart in its place: uPlot keeps the x-scale of
        a chart whose series change (it showed t from 1 to 9984 s over a 10 s window), while a
        new chart fits it to its data."""
        gui = self.server.gui
        keep = {"title": plot.title if title is None else title, "aspect": plot.aspect,
                "scales": plot.scales, "order": plot.order, "axes": plot.axes,
                "legend": plot.legend, "padding": plot.padding}
        plot.remove()
        with folder if folder is not None else contextlib.nullcontext():
            return gui.add_uplot(data=data, series=series, **keep)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.model_panel.close()
        self.bus.close()  # no more states: then the Rerun stream can end
        try:
            if self.rerun is not None:
                self.rerun.close()
        finally:
            self.server.stop()


def _disk_mesh(radius: float, thickness: float, sides: int = 24
               ) -> tuple[np.ndarray, np.ndarray]:
    """A flat cylinder about z (a spacer disk): vertices and triangle faces."""
    angles = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    ring = np.column_stack([radius * np.cos(angles), radius * np.sin(angles)])
    vertices = np.vstack([np.column_stack([ring, np.full(sides, z)])
                          for z in (-thickness / 2, thickness / 2)] +
                         [[0.0, 0.0, -thickness / 2], [0.0, 0.0, thickness / 2]])
    faces = []
    for i in range(sides):
        j = (i + 1) % sides
        faces += [(i, j, sides + i), (j, sides + j, sides + i),  # the rim
                  (2 * sides, j, i), (2 * sides + 1, sides + i, sides + j)]  # both faces
    return vertices.astype(np.float32), np.array(faces, dtype=np.uint32)


def _rotations(wxyzs: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotation matrices of (n, 4) unit quaternions wxyz."""
    w, x, y, z = np.asarray(wxyzs, dtype=float).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=1)


def _tendon_segments_of(R: float, centres: np.ndarray, rotations: np.ndarray,
                        tensions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """As ``Console._tendon_segments``, through disks given by their frames (the plant's own):
    tendon i at radius R on each disk's own x / y axes (CONVENTIONS.md)."""
    offsets = R * np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0],
                            [0.0, -1.0, 0.0]])
    paths = centres[None, :, :] + np.einsum("nij,tj->tni", rotations, offsets)
    segments = np.stack([paths[:, :-1], paths[:, 1:]], axis=2).reshape(-1, 2, 3)
    share = np.clip(np.nan_to_num(tensions, nan=0.0) / TENSION_RED, 0.0, 1.0)
    colours = ((1.0 - share)[:, None] * SLACK + share[:, None] * TAUT).astype(np.uint8)
    per_segment = np.repeat(colours, len(centres) - 1, axis=0)
    return segments, np.repeat(per_segment[:, None, :], 2, axis=1)


def _quaternions(rotations: np.ndarray) -> np.ndarray:
    """(n, 4) wxyz of (n, 3, 3) rotation matrices."""
    import viser.transforms as tf

    return np.array([tf.SO3.from_matrix(r).wxyz for r in rotations])


_PAIR_COLOURS = ("red", "green")
_TRUTH_COLOURS = ("darkorange", "royalblue")  # the simulator's friction: not f_hat's colours
LATEST_PERIOD = 1.0  # s between two writes of the plots' latest values (each one a message to
# every browser, which a software-rendered page on a busy machine pays for)


def _latest(when: str, names: tuple[str, ...], values, unit: str) -> str:
    """A plot's latest values, as the line below it says them."""
    shown = ", ".join(f"{name} {value:.3g}" for name, value in zip(names, values))
    return f"{when}: {shown} {unit}"


def _pair_series(name: str) -> tuple[dict, ...]:
    return ({"label": "t (s)"}, *({"label": f"{name}{k + 1}", "stroke": colour}
                                  for k, colour in enumerate(_PAIR_COLOURS)))


def _friction_series(truth: bool) -> tuple[dict, ...]:
    estimate = _pair_series("f_hat")
    if not truth:
        return estimate
    return estimate + tuple({"label": f"true f{k + 1} (dashed)", "stroke": colour,
                             "dash": (6.0, 4.0)} for k, colour in enumerate(_TRUTH_COLOURS))


def _error_series_config(tracked: bool) -> tuple[dict, ...]:
    """The error plot's series; without a tracker sample its first one is a hidden stand-in."""
    tracker = ({"label": "tracker (mm, held between samples)", "stroke": "red"} if tracked
               else {"label": "tracker (no sample)", "stroke": "red", "show": False,
                     "width": 0})  # (not drawn even if its legend entry is clicked)
    return ({"label": "t (s)"}, tracker,
            {"label": "model tip from q (mm)", "stroke": "royalblue", "width": 1.5,
             "dash": (6.0, 4.0)})


def _error_data(history: np.ndarray) -> tuple[tuple[np.ndarray, ...] | None, bool]:
    """The error plot's data, with no NaN in it: uPlot draws nothing at all if any value is
    NaN. The rows with a reference; the tracked error held from one sample to the next (and
    back from the first one), or without any sample in the window a hidden copy of the model's
    error; and whether a tracker sample is in the window. None: fewer than two rows."""
    rows = history[np.isfinite(history[:, MODEL])]
    if len(rows) < 2:
        return None, False
    t, tracked, model = rows[:, TIME], rows[:, TRACKED], rows[:, MODEL]
    seen = np.isfinite(tracked)
    if not seen.any():
        return (t, model.copy(), model), False
    last_seen = np.maximum.accumulate(np.where(seen, np.arange(len(rows)), 0))
    last_seen[:np.argmax(seen)] = np.argmax(seen)
    return (t, tracked[last_seen], model), True


def _control_markdown(operator: str, me: str) -> str:
    if operator == me:
        return f"**you are in control** (this station: `{me}`)"
    if operator:
        return (f"**station `{operator}` is in control**: you watch (this station: `{me}`; "
                "its controls are off, the emergency stop works from every station)")
    return f"no station is in control: take control to run the arm (this station: `{me}`)"


def _load_markdown(load: Load | None) -> str:
    if load is None:
        return "in force: none to switch (the simulator's only)"
    if load.grams == 0.0:
        return "in force: **no load**"
    return f"in force: **{load.grams:g} g ({load.mode})**"


def _age(seconds: float) -> str:
    """Coarse, so that the status line changes seldom (every change is a message)."""
    if seconds < 60.0:
        return "under a minute ago"
    if seconds < 3600.0:
        return f"{seconds / 60.0:.0f} min ago"
    return f"{seconds / 3600.0:.1f} h ago"


def _message_markdown(message: str, said_at: float | None) -> str:
    """The core's last message, time-stamped (this machine's clock) and aged: one older than
    ``MESSAGE_FRESH`` is shown as an earlier one, so a new viewer is not greeted by it as if
    it were news."""
    if said_at is None:
        return message
    age = max(time.time() - said_at, 0.0)
    stamp = time.strftime("%H:%M:%S", time.localtime(said_at))
    if age <= MESSAGE_FRESH:
        return f"{stamp}: {message}"
    return f"*last message, {stamp} ({_age(age)}): {message}*"


def _status_markdown(status: Status | None, core_alive: bool,
                     state_age: float | None = None, run_time: float | None = None,
                     said_at: float | None = None, starting: str | None = None) -> str:
    if not core_alive:
        if starting is not None:
            return f"**{starting}**  \nthe controls are off until it is on the bus"
        return ("**control core: not connected** (commands are not delivered; the controls "
                "are off)")
    if status is None:
        return "**control core connected**, waiting for its status"
    # a core that publishes no state (a rig's reset holding the arm, a stalled loop): the arm
    # and the plots shown are the last ones seen, and the page says so
    stale = (f"  \n**no state for {state_age:.1f} s**: the arm shown is the last one seen"
             if state_age is not None and state_age > STALE_AFTER else "")
    figures = ("" if status.lateness_ms is None else
               f" (start lateness p99 {status.lateness_ms[1]:.1f} ms, max "
               f"{status.lateness_ms[2]:.1f} ms)")
    late = (f", {status.late_cycles} missed cycle{'s' if status.late_cycles > 1 else ''} "
            f"since the core started{figures}" if status.late_cycles else "")
    # the core's own stall, said by every console whatever it missed while the links were down
    stall = (f"  \n**the control core stalled for {status.stall[0]:.2f} s** at t = "
             f"{status.stall[1]:.1f} s (the core's own, not a console's)"
             if status.stall is not None else "")
    load = ("" if status.load is None else
            f"  \ntip load: {_load_markdown(status.load)[len('in force: '):]}")
    recording = f"  \nrecording `{status.recording}`" if status.recording else ""
    if run_time is not None:  # the plots' time is the core's; the run's own clock is this
        recording += f"  \nrun time {run_time:.1f} s"
    return (f"**{status.mode.value.upper()}** - {status.robot} on {status.driver}, "
            f"{status.controller} at {status.rate_hz:g} Hz{late}{load}  \n"
            f"{_message_markdown(status.message, said_at)}{stall}{recording}{stale}")


def station_name(bus: Bus, tokens: str, name: str | None) -> str:
    """This console's name on the bus: ``name``, refused if a console of that name holds a
    token under ``tokens`` already; None: user@host (characters a name cannot have as "_"),
    with -2, -3... until one is free. (Two consoles starting at the same instant may still
    pick the same one: the bus has no atomic claim of a name.)"""
    taken = {key.rsplit("/", 1)[-1] for key in bus.alive_now(tokens + "/*")}
    if name is not None:
        if not re.fullmatch(CONSOLE_NAME, name):
            raise ValueError(f"a station name is 1-64 letters, digits and _ . @ -, got "
                             f"{name[:80]!r}")
        if name in taken:
            raise ValueError(f"a console named {name!r} is on the bus already: give this one "
                             "another --name")
        return name
    try:
        user = getpass.getuser()
    except (KeyError, OSError):  # no name for this uid (a container): the host says enough
        user = "operator"
    base = re.sub(r"[^A-Za-z0-9_.@-]", "_", f"{user}@{socket.gethostname()}")[:60]
    candidates = [base] + [f"{base}-{k}" for k in range(2, 100)]
    return next(c for c in candidates if c not in taken)


def run_console(console: Console, stop: threading.Event | None = None) -> None:
    """Serve until ``stop`` is set or Ctrl-C."""
    stop = stop or threading.Event()
    try:
        while not stop.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        console.close()
