"""tdcr: control core and console for tendon-driven continuum manipulators."""

from __future__ import annotations

import argparse
import os
import re
import sys
import threading
from pathlib import Path


from control_core import (CONTROLLER_KINDS, ConfigError, WorkspaceError, load_controller,
                          load_robot, make_controller)
from control_core.metrics import summarize
from control_core.trajectory_files import load_trajectory

from app.live.setup import DAMPING_RATIO


def _track(args: argparse.Namespace) -> int:
    """Closed-loop runs on the simulator, one table row per controller (Table 2 layout)."""
    from app.live.core import CoreSettings
    from app.studies.experiments import circle_center
    from app.loop.headless import run_closed_loop
    from drivers.plants import describe, load_any_plant, make_driver
    from drivers.simulator import PlantSpec

    robot = load_robot(args.robot)  # first: a robot file that is not there says so
    params = load_controller(_controller_set(args))
    trajectory = load_trajectory(args.trajectory, robot, period=args.period, cycles=args.cycles,
                                 smooth=args.smooth)
    plant = load_any_plant(args.plant)
    center = circle_center(trajectory)
    limit = CoreSettings().max_speed
    if trajectory.max_speed > limit:  # the simulator runs it; a live core would refuse it
        print(f"note: the path's tip speed {trajectory.max_speed * 1e3:.0f} mm/s is above the "
              f"{limit * 1e3:.0f} mm/s a live core (tdcr console) accepts")
    told = ("Dahl/capstan tendon friction the controllers are not told of"
            if isinstance(plant, PlantSpec)
            else "a plant the controllers' model was not built from")
    print(f"robot {robot.name}, controller set {params.name}, trajectory {args.trajectory} "
          f"({trajectory.duration:.1f} s), {params.rate:g} Hz, {describe(plant)} ({told})")
    print(f"{'controller':<13} {'RMSE mm':>8} {'rel %':>6} {'SD mm':>7} {'SE mm':>7} "
          f"{'min T N':>8} {'max T N':>8}")
    for kind in args.controllers:
        controller = make_controller(kind, robot, params, seed=args.seed)
        run = run_closed_loop(robot, controller, trajectory,
                              make_driver(robot, plant, params.rate), seed=args.seed)
        # scored on the true tip: the tracker's own noise is not a tracking error
        row = summarize(run.true_tip, run.tip_desired, robot.L)
        if center is not None:  # Eq. (22) on the circle itself, after the lead-in
            on_path = run.t >= _path_start(trajectory)
            row["se_mm"] = summarize(run.true_tip[on_path], run.tip_desired[on_path], robot.L,
                                     center=center)["se_mm"]
        se = "-" if row["se_mm"] is None else f"{row['se_mm']:.3f}"
        print(f"{kind:<13} {row['rmse_mm']:>8.3f} {row['rmse_rel_pct']:>6.2f} "
              f"{row['sd_mm']:>7.3f} {se:>7} {run.tensions.min():>8.3f} "
              f"{run.tensions.max():>8.2f}")
    return 0


def _controller_set(args: argparse.Namespace) -> str:
    """The controller set ``args`` name (``setup.controller_set_for``)."""
    from app.live.setup import controller_set_for

    return controller_set_for(args.robot, args.controller_set, getattr(args, "replay", None))


def _port(text: str) -> int:
    value = int(text)
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"a TCP port is 1-65535, got {value}")
    return value


def _non_negative_float(text: str) -> float:
    value = float(text)
    if not value >= 0.0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def _control_rate(text: str) -> float:
    value = float(text)
    if not 1.0 <= value <= 1000.0:
        raise argparse.ArgumentTypeError(f"must be a rate in [1, 1000] Hz, got {text}")
    return value


def _station_name(text: str) -> str:
    from app.wire.messages import CONSOLE_NAME

    if not re.fullmatch(CONSOLE_NAME, text):
        raise argparse.ArgumentTypeError(f"a station name is 1-64 letters, digits and _ . @ -, "
                                         f"got {text[:80]!r}")
    return text


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {value}")
    return value


def _path_start(trajectory: object) -> float:
    """Time at which the (possibly smoothed) reference has left the lead-in."""
    base = getattr(trajectory, "base", trajectory)
    return float(getattr(base, "lead_in", 0.0)) + sum(getattr(trajectory, "windows", ()))


def _experiment(args: argparse.Namespace) -> int:
    """Run one or all of the paper's experiments and write their reports."""
    import time

    from app.studies.experiments import EXPERIMENTS, run_experiments

    names = list(EXPERIMENTS) if args.name == "all" else [args.name]
    if args.name != "all" and args.name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {args.name!r} "
                         f"(known: {', '.join(EXPERIMENTS)}, all)")
    if args.cycles is not None and args.cycles < 1:
        raise ValueError(f"--cycles must be >= 1, got {args.cycles}")
    start = time.perf_counter()
    # one pool for all of them: it starts once, and no core waits at an experiment's end
    folders = run_experiments(names, args.out, progress=not args.quiet, cycles=args.cycles,
                              rate=args.rate, seeds=args.seeds, jobs=args.jobs,
                              reference_rate=args.reference_rate, plant=args.plant,
                              cluster=args.cluster)
    for name, folder in zip(names, folders):
        print(f"{name}: {folder / 'report.md'}")
    print(f"wall time {time.perf_counter() - start:.1f} s")
    return 0


def _residual(args: argparse.Namespace) -> int:
    """Residual analysis of recorded runs against their declared model."""
    from app.studies.residual import analyse

    if not 0.0 < args.alpha < 1.0:
        raise ValueError(f"--alpha must be in (0, 1), got {args.alpha}")
    report = analyse(args.runs, args.out, alpha=args.alpha, retrack_runs=args.retrack,
                     progress=lambda stage: print(f"residual: {stage}", file=sys.stderr,
                                                  flush=True))
    for note in report["cut_short"]:
        print(f"note: {note}", file=sys.stderr)
    print(f"effect: {report['effect']}  parameters: {report['parameters']}  "
          f"complete: {str(report['complete']).lower()}")
    for key in ("tip_rmse_mm", "force_rmse_N", "sim_rmse_mm"):
        print(f"  {key:<13} before {report['before'][key]:.4g}  after {report['after'][key]:.4g}"
              "  (held out)")
    if args.retrack and report.get("retrack") is None:
        print("  retrack: not run, as no effect was found (nothing to correct)")
    if report.get("retrack"):
        print(f"  retrack RMSE: declared model {report['retrack']['declared_rmse_mm']:.3f} mm, "
              f"corrected model {report['retrack']['corrected_rmse_mm']:.3f} mm")
    print(f"report: {args.out / 'report.md'}")
    return 0


def _rerun(args: argparse.Namespace) -> int:
    """A recorded run as a Rerun recording."""
    from app.records.rerun_sink import export_run
    from app.records.runlog import read_run

    run = read_run(args.run)
    if run.cut_short:
        print(f"note: {run.cut_short}", file=sys.stderr)
    out = args.out or args.run.with_suffix(".rrd")
    if out.suffix != ".rrd":
        raise ValueError(f"{out}: a Rerun recording is a .rrd file")
    if not out.parent.is_dir():
        raise FileNotFoundError(f"{out.parent}: no such folder for the recording")
    export_run(run, out)
    print(f"{out}: {len(run)} cycles of {args.run.name}; open it with `rerun {out}`")
    return 0


def _register(args: argparse.Namespace) -> int:
    """Tracker-to-base registration from paired points, as a rig file's table."""
    from drivers.rig.registration import read_points, register

    registration = register(*read_points(args.points))
    for k, residual in enumerate(registration.residuals, start=1):
        print(f"# point {k}: residual {residual * 1e3:.3f} mm")
    print(registration.toml(), end="")
    return 0


def _soft_plc(args: argparse.Namespace) -> int:
    """The rig's PLC contract on loopback with the simulator behind it."""
    import signal
    import threading

    from drivers.rig import load_rig
    from drivers.rig.soft_plc import ADS_TCP_PORT, SoftPlc
    from drivers.simulator import load_plant

    rig, robot, plant = load_rig(args.rig), load_robot(args.robot), load_plant(args.plant)
    plc = SoftPlc(rig, robot, plant, damping=args.damping).start()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"soft PLC: the symbols of rig {rig.name} on 127.0.0.1:{ADS_TCP_PORT} (AMS "
          f"{rig.ads.ams_net_id}), the simulated {robot.name} arm on plant {plant.name}; "
          f"try `tdcr console --rig {args.rig}`. Ctrl-C stops", flush=True)
    try:
        stop.wait()
    finally:
        plc.stop()
    return 0


def _robot(args: argparse.Namespace):
    """The arm: the replayed run's declared model, or ``--robot``."""
    if args.replay is not None:
        from app.records.runlog import read_run
        return read_run(args.replay).robot
    return load_robot(args.robot)


def _make_core(args: argparse.Namespace):
    """The core and driver of ``tdcr core``'s options (or of its ``--config``)."""
    from app.live.core_process import build_core
    from app.live.setup import CoreConfig

    config = (CoreConfig.from_json(args.config) if getattr(args, "config", None)
              else CoreConfig.from_args(args))
    core, driver = build_core(config)
    if config.rig is not None and core.robot.limits.pretension < driver.rig.scaling.taut_tension:
        print(f"note: the robot's pretension ({core.robot.limits.pretension:g} N) is below the "
              f"rig's taut_tension ({driver.rig.scaling.taut_tension:g} N): a slack drive does "
              "not follow its tendon, so q steps when a pair switches (docs/hardware.md)",
              flush=True)
    return core, driver


def _core(args: argparse.Namespace) -> int:
    """The control-core process: the loop against the simulator, on the Zenoh bus."""
    import signal
    import threading
    import time

    from app.wire.bus import ZenohBus
    from app.live.core_process import serve
    from app.live.terminal import lines_off_the_terminal
    from app.live.realtime import (follow_bus_threads, freeze_heap, prioritise_this_thread,
                                   switch_threads_often)

    if hasattr(signal, "SIGXFSZ"):  # a file-size limit fails the run log's write, not the core
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    core, driver = _make_core(args)
    config = core.config
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):  # stop between cycles, never inside one
        signal.signal(sig, lambda *_: stop.set())
    # the loop never waits for the terminal (a Ctrl-S, a pipe nobody reads)
    with lines_off_the_terminal() as terminal:
        bus_threads = None
        try:
            if args.parent_pid is not None:  # started by `tdcr console`: never outlive it
                threading.Thread(target=_stop_when_orphaned, args=(args.parent_pid, stop),
                                 daemon=True).start()
            bus = ZenohBus(listen=config.listen, users=_user_table(config), arm=config.arm)
            terminal.say(f"control core: {KERNELS}...")
            began = time.monotonic()
            warm_up(core, driver, config)
            terminal.say(f"control core: kernels ready in {time.monotonic() - began:.1f} s")
            # after the bus's threads have started (they keep the ordinary policy)
            scheduling = prioritise_this_thread(config.scheduling)
            bus_threads = follow_bus_threads()  # zenoh's tx/rx threads at the loop's priority
            if bus_threads is not None:
                scheduling += ", and for zenoh's tx/rx threads"
            switch_threads_often()
            freeze_heap()
            terminal.say(f"control core: {core.robot.name} on {core.driver_name}, "
                         f"{1 / core.dt:g} Hz, bus {config.listen}, run logs in {config.record}; "
                         f"{scheduling}")
            serve(core, driver, bus, arm=config.arm, stop=stop, report=terminal.report)
        finally:
            if bus_threads is not None:
                bus_threads.close()
    return 0


def warm_up(core, driver, config) -> None:
    """Load (or on a first start compile) everything the loop uses, before its first cycle:
    the core's kernels, its Start's checks and its run log's writer (``ControlCore.warm_up``),
    and the simulator's compiled step (a reset and a step at the pretension; the loop resets
    it again). A rig or a replay is not stepped here: that is the loop's to do."""
    import numpy as np

    core.warm_up()
    if config.rig is None and config.replay is None:
        driver.reset()
        driver.step(np.full(4, core.robot.limits.pretension))


def _user_table(options):
    """The core's accepted users and operators (``options.users``, ``.operators``: the command
    line's or a ``CoreConfig``'s), checked; None: no authentication (loopback on one machine)."""
    from app.wire.bus import UserTable, read_users

    if options.users is None:
        if options.operators:
            raise ValueError("--operators needs --users (the file of users and passwords)")
        return None
    path = Path(options.users)
    users = set(read_users(path))
    operators = frozenset(name for name in (options.operators or "").split(",") if name)
    unknown = sorted(operators - users)
    if unknown:
        raise ValueError(f"--operators: {', '.join(u[:64] for u in unknown[:5])} not in "
                         f"{path}")
    if not operators:
        raise ValueError("--users needs --operators: the users who may command the arm "
                         "(comma-separated; the others only watch)")
    return UserTable(path, operators)


def _credentials(args: argparse.Namespace):
    """This console's user and password on the bus (--user, --password-file), or None."""
    from app.wire.bus import Credentials, read_password

    if (args.user is None) != (args.password_file is None):
        raise ValueError("--user and --password-file go together")
    if args.user is None:
        return None
    return Credentials(args.user, read_password(args.password_file))


def _stop_when_orphaned(parent: int, stop) -> None:
    """Set ``stop`` once the process ``parent`` is no longer this one's parent (it ended, maybe
    before this process got this far: then it is so at the first look)."""
    while os.getppid() == parent and not stop.wait(0.5):
        pass
    stop.set()


def _console(args: argparse.Namespace) -> int:
    """The browser console, with a control-core process of its own unless --no-core."""
    import signal
    import subprocess

    from app.wire.bus import ZenohBus
    from app.console.console import Console, run_console
    from app.live.setup import CoreConfig
    from app.live.terminal import lines_off_the_terminal

    robot = _robot(args)
    credentials = _credentials(args)
    if not args.no_core:
        config = CoreConfig.from_args(args)  # the core's whole set-up, handed to it as one
        config.controller_set_name()  # a mistake the core would make is said here, before it starts
        if _user_table(args) is not None and credentials is None:
            raise ValueError("with --users this console needs --user and --password-file to "
                             "join its own core")
        _check_bus_free(args.bus)  # ... and a taken endpoint, before the page is served
    # SIGINT and SIGTERM end the console once, between its steps, so the finally below stops
    # the core we started (SIGINT too, which a shell leaves ignored in a process it starts in
    # the background); a second signal while it stops changes nothing (two SIGTERMs a few ms
    # apart once interrupted the shutdown itself and left the console hanging on its port)
    stop = threading.Event()
    child = None

    def on_signal(*_) -> None:
        if not stop.is_set():  # the first: stop, and make sure the process does end
            stop.set()
            threading.Thread(target=_end_after, args=(SHUTDOWN_LIMIT, lambda: child),
                             daemon=True).start()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    if not args.no_core:
        child = subprocess.Popen([sys.executable, "-m", "app.cli", "core",
                                  "--config", config.to_json(), "--parent-pid", str(os.getpid())])
    try:
        console = Console(robot, ZenohBus(connect=args.bus, credentials=credentials),
                          host=args.host, port=args.port, arm=args.arm,
                          rerun_port=args.rerun_port, name=args.name, record=args.record)
        print(f"console: station {console.id}", flush=True)
        if child is not None:
            console.starting = STARTING  # said in the page until the core is on the bus
            _wait_for_core(console, child, args.bus, stop)
            console.starting = None
        if console.port != args.port:  # viser takes the next free port: say it plainly
            print(f"console: port {args.port} is taken (another console?); this one is on "
                  f"port {console.port}", file=sys.stderr, flush=True)
        print(f"console: {console.url} (Ctrl-C to stop)", flush=True)
        if console.rerun is not None:
            print(f"rerun: `rerun --connect {console.rerun.url}`", flush=True)
        with lines_off_the_terminal():  # the page's threads never wait for the terminal
            run_console(console, stop)
    finally:
        if child is not None:  # stop our core by its PID, and wait for it
            child.terminate()
            try:
                child.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
    return 0


CORE_START_TIMEOUT = 180.0  # s: the first start compiles the kernels
# what a console and its core say while the core loads its kernels (compiled on the first
# start after an install: 74 s at a load average of 17 on 2 cores, `python
# bench/cold_start.py`; loaded from numba's cache in seconds afterwards)
KERNELS = ("loading the control kernels (the first start after an install compiles them: "
           "a minute or two)")
STARTING = f"the control core is starting: {KERNELS}"
SHUTDOWN_LIMIT = 15.0  # s a console may take to stop once told to, before it is ended


def _end_after(seconds: float, child_of) -> None:
    """If the console has not ended ``seconds`` after a stop signal (a frozen peer can block a
    bus or server close), kill its core and end the process: told to stop, it stops."""
    import time

    time.sleep(seconds)
    child = child_of()
    if child is not None and child.poll() is None:
        child.kill()
    print(f"console: did not stop within {seconds:g} s; ended", file=sys.stderr, flush=True)
    os._exit(3)


def _check_bus_free(endpoint: str) -> None:
    """A loopback TCP endpoint another process already listens on is refused here, with what to
    do instead (our core would only fail to listen on it, after the page was up)."""
    import socket

    match = re.fullmatch(r"tcp/(127\.\d+\.\d+\.\d+|localhost):(\d+)", endpoint)
    if match is None:
        return  # another host or protocol: the core says what it finds
    with socket.socket() as probe:
        # as a listener binds (SO_REUSEADDR): a stopped core's TIME_WAIT sockets are no owner
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((match.group(1), int(match.group(2))))
            probe.listen()
        except OSError as error:
            raise OSError(f"the bus endpoint {endpoint} is taken ({error.strerror}): is a "
                          "control core running there? Join it with `tdcr console --no-core "
                          f"--bus {endpoint}`, or start this console's own core on another "
                          "endpoint with --bus tcp/127.0.0.1:PORT") from None


def _wait_for_core(console, child, endpoint: str, stop: threading.Event) -> None:
    """Until our own core (by its PID) is on the bus, or ``stop``; a core that exits or never
    comes up is an error, and so is another core already on the endpoint (ours then fails to
    listen)."""
    import time

    deadline = time.monotonic() + CORE_START_TIMEOUT
    while not console.core_is_up(child.pid) and not stop.is_set():
        code = child.poll()
        if code is not None:
            console.close()
            raise OSError(f"the control core exited with code {code} before it came up on "
                          f"{endpoint} (its output is above)")
        if time.monotonic() > deadline:
            console.close()
            raise OSError(f"the control core did not come up on {endpoint} within "
                          f"{CORE_START_TIMEOUT:g} s")
        time.sleep(0.1)


def _add_core_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robot", default="experiment", help="robot set or TOML path")
    parser.add_argument("--controller-set", default=None,
                        help="controller set or TOML path (None: the robot's name)")
    parser.add_argument("--plant", default="rig",
                        help="simulated plant set or TOML path (mujoco: the arm in MuJoCo, "
                             "the mujoco extra)")
    parser.add_argument("--record", type=Path, default=Path("runs"),
                        help="folder of the run logs (tdcr-run/1), one per run")
    parser.add_argument("--rate", type=_control_rate, default=None, metavar="HZ",
                        help="the simulator's control rate (default: the controller set's, 60 "
                             "Hz), up to 1000 Hz")
    parser.add_argument("--damping-ratio", type=_non_negative_float, default=DAMPING_RATIO,
                        help="the simulated backbone's structural damping, as the damping ratio "
                             "of its first bending mode (0: none, the paper's model; on the "
                             "MuJoCo plant, its joint damping); the controllers are not told of "
                             "it")
    parser.add_argument("--arm", default="tdcr", help="the arm's name on the bus (key prefix)")
    parser.add_argument("--users", type=Path, default=None, metavar="FILE",
                        help="authenticate every peer of the core's bus against this Zenoh "
                             "dictionary (one user:password per line; others cannot connect)")
    parser.add_argument("--operators", default=None, metavar="NAMES",
                        help="with --users: the users who may command the arm (comma-"
                             "separated); the others watch and may only stop it (docs/bus.md)")
    parser.add_argument("--scheduling", choices=("auto", "fifo", "normal"), default="auto",
                        help="the control loop thread's scheduling: auto takes SCHED_FIFO where "
                             "allowed (else nice -10, else none), fifo insists, normal leaves it "
                             "(app/live/realtime.py)")
    source = parser.add_mutually_exclusive_group()  # what the core drives
    source.add_argument("--replay", type=Path, default=None,
                        help="play back a recorded run (NAME.csv, tdcr-run/1) instead of the "
                             "simulator: open loop, to look at it")
    source.add_argument("--rig", default=None,
                        help="drive the real arm of this rig file (assets/rigs/NAME.toml or a "
                             "path; needs the rig extra: pip install -e '.[rig]') instead of the "
                             "simulator")
    parser.add_argument("--leakage", type=_non_negative_float, default=0.0,
                        help="Fuzzy_s leakage in 1/s (default 0: Eq. 19 as printed). The "
                             "default controller, AFSMC-RA, needs none; the paper's AFSMC bursts "
                             "within minutes at 60 Hz on the experiment robot, and 0.3 only "
                             "delays that (docs/reproduction.md item 8)")
    parser.add_argument("--no-outer-integral", action="store_true",
                        help="AFSMC-RA without its outer-loop integral: Eq. (10) as printed, "
                             "proportional, which leaves d / (1 + k_p) of a steady model error "
                             "d (control_core/outer_integral.py)")


class _Parser(argparse.ArgumentParser):
    """argparse's parser, whose error is the one line that matters and where to read more
    (argparse prints the whole usage first: seven lines for ``tdcr core``)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n(`{self.prog} --help` lists the "
                     "options)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="tdcr", description=__doc__)  # (its subcommands' parsers are too)
    commands = parser.add_subparsers(dest="command", required=True)
    _add_track(commands)
    _add_experiment(commands)
    _add_residual(commands)
    _add_rerun(commands)
    _add_register(commands)
    _add_soft_plc(commands)
    _add_core(commands)
    _add_console(commands)
    return parser


def _add_track(commands: "argparse._SubParsersAction") -> None:
    """``tdcr track``: the simulator's headless runs."""
    track = commands.add_parser(
        "track", help="track a trajectory on the simulator (headless)",
        description="Closed-loop runs of the chosen controllers on the simulated plant; prints "
                    "the paper's table row per controller.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    track.add_argument("--robot", default="simulation", help="robot set or TOML path")
    track.add_argument("--controller-set", default=None,
                       help="controller set or TOML path (None: the robot's name)")
    track.add_argument("--controllers", nargs="+", default=["SMC", "AFSMC", "AFSMC-RA"],
                       choices=CONTROLLER_KINDS, metavar="KIND",
                       help=f"controllers to run ({', '.join(CONTROLLER_KINDS)})")
    track.add_argument("--trajectory", default="circle", help="trajectory set or TOML path")
    track.add_argument("--period", type=float, default=None, help="path period in s")
    track.add_argument("--cycles", type=int, default=None, help="number of cycles")
    track.add_argument("--smooth", action="store_true", default=None,
                       help="use the jerk-limited variant (None: the trajectory file's)")
    track.add_argument("--plant", default="ideal",
                       help="plant set or TOML path (ideal: Appendix B; rig: with sensor noise; "
                            "mujoco: the arm in MuJoCo)")
    track.add_argument("--seed", type=_non_negative_int, default=None,
                       help="seed of the fuzzy initial values (None: the controller file's)")
    track.set_defaults(func=_track)


def _add_experiment(commands: "argparse._SubParsersAction") -> None:
    """``tdcr experiment``: the paper's experiments."""
    experiment = commands.add_parser(
        "experiment", help="reproduce the paper's experiments on the simulator",
        description="Writes OUT/NAME/report.md, report.json, figures and tdcr-run/1 logs.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    experiment.add_argument("name", help="appendix-b, free-space, ablation, load-constant, "
                                         "load-variable, speeds or all")
    experiment.add_argument("--out", type=Path, default=Path("out"), help="output folder")
    experiment.add_argument("--cycles", type=int, default=None,
                            help="override the number of cycles (the paper: 2)")
    experiment.add_argument("--rate", type=float, default=None, metavar="HZ",
                            help="control rate of every run, up to 1000 Hz (default: the "
                                 "controller file's, 60 Hz; the paper does not give the rate of "
                                 "its Appendix B simulation: docs/reproduction.md item 1)")
    experiment.add_argument("--reference-rate", type=float, default=1000.0, metavar="HZ",
                            help="every run again at this rate, reported in a column of its own "
                                 "beside the RMSE as the near-continuous reference (0: none)")
    experiment.add_argument("--seeds", type=int, default=1, metavar="N",
                            help="every run with seeds 0..N-1 (initial rule centres, sensor "
                                 "noise): each table gives mean and 95 %% interval over seeds, "
                                 "and the per-path comparisons are paired by seed")
    experiment.add_argument("--plant", default=None,
                            help="run every run on this plant (set or TOML path, e.g. mujoco) "
                                 "instead of each experiment's own (ideal or rig)")
    experiment.add_argument("--jobs", type=int, default=None, metavar="N",
                            help="runs at once in separate processes (default: one per core)")
    experiment.add_argument("--cluster", default=None, metavar="ADDRESS",
                            help="run the runs on the Dask distributed scheduler at ADDRESS "
                                 "(tcp://HOST:8786; pip install -e '.[cluster]'; the workers "
                                 "need this package installed): the same reports as the local "
                                 "pool, the logs and figures written here")
    experiment.add_argument("--quiet", action="store_true", help="no progress bar")
    experiment.set_defaults(func=_experiment)


def _add_residual(commands: "argparse._SubParsersAction") -> None:
    """``tdcr residual``: the residual analysis."""
    residual = commands.add_parser(
        "residual", help="find and attribute the residual of recorded runs (tdcr-run/1)",
        description="Residuals of the declared model, their diagnosis, the effect of the "
                    "catalogue that explains them, a corrected model file, errors before/after.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    residual.add_argument("runs", nargs="+", type=Path, help="NAME.csv files (with NAME.json)")
    residual.add_argument("--out", type=Path, default=Path("residual"), help="output folder")
    residual.add_argument("--alpha", type=float, default=0.05, help="significance level")
    residual.add_argument("--retrack", action="store_true",
                          help="rerun the run's trajectory in the simulator with the effect, "
                               "declared vs corrected model in the controller")
    residual.set_defaults(func=_residual)


def _add_rerun(commands: "argparse._SubParsersAction") -> None:
    """``tdcr rerun``: a run log to a Rerun recording."""
    rerun = commands.add_parser(
        "rerun", help="convert a recorded run (tdcr-run/1) to a Rerun recording (.rrd)",
        description="Writes the run's backbone, tip, reference, error, tensions, commands and "
                    "extra columns on the timeline 'time'; open the file with `rerun FILE`.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    rerun.add_argument("run", type=Path, help="NAME.csv (with NAME.json)")
    rerun.add_argument("--out", type=Path, default=None, help="the .rrd file (None: NAME.rrd)")
    rerun.set_defaults(func=_rerun)


def _add_register(commands: "argparse._SubParsersAction") -> None:
    """``tdcr register``: the tracker's registration."""
    register = commands.add_parser(
        "register", help="tracker-to-base registration of a rig from paired points",
        description="Reads a CSV of points measured by the tracker and the same points' base "
                    "coordinates (header tracker_x,tracker_y,tracker_z,base_x,base_y,base_z; "
                    "metres) and prints the rigid least-squares transform as the rig file's "
                    "[tracker.registration] table, with each point's residual and the FRE.")
    register.add_argument("points", type=Path, help="the CSV of paired points")
    register.set_defaults(func=_register)


def _add_soft_plc(commands: "argparse._SubParsersAction") -> None:
    """``tdcr soft-plc``: the soft PLC."""
    soft_plc = commands.add_parser(
        "soft-plc", help="serve a rig's PLC contract on loopback, the simulator behind it",
        description="A soft PLC (drivers/rig/soft_plc.py): the ADS symbols of the rig file on "
                    "127.0.0.1:48898, a latching heartbeat watchdog, and the simulated arm, so "
                    "that `tdcr console --rig` runs through the real ADS transport without "
                    "hardware (no tracker).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    soft_plc.add_argument("--rig", default="soft-plc", help="rig set or TOML path (127.0.0.1)")
    soft_plc.add_argument("--robot", default="experiment", help="robot set or TOML path")
    soft_plc.add_argument("--plant", default="rig", help="simulated plant set or TOML path")
    from drivers.rig.soft_plc import ARM_DAMPING

    soft_plc.add_argument("--damping", type=_non_negative_float, default=ARM_DAMPING,
                          help="backbone damping in N s/m added to the plant, so the arm comes "
                               "to rest as a real one does (drivers/rig/soft_plc.py)")
    soft_plc.set_defaults(func=_soft_plc)


def _add_core(commands: "argparse._SubParsersAction") -> None:
    """``tdcr core``: the control-core process."""
    from app.wire.bus import DEFAULT_ENDPOINT

    core = commands.add_parser(
        "core", help="the control-core process (simulator or rig) on the Zenoh bus",
        description="Runs the control loop at the controller set's rate against the simulator "
                    "(or a replay, or the real arm of --rig at its rate) and serves it on the "
                    "bus (loopback by default).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    _add_core_options(core)
    core.add_argument("--config", default=None, metavar="JSON",
                      help="the whole set-up as one CoreConfig (app/live/setup.py), as `tdcr "
                           "console` hands it to the core it starts, instead of the options")
    core.add_argument("--listen", default=DEFAULT_ENDPOINT, help="Zenoh endpoint to listen on")
    core.add_argument("--parent-pid", type=int, default=None,
                      help="stop when this process (the one that started the core) ends")
    core.set_defaults(func=_core)


def _add_console(commands: "argparse._SubParsersAction") -> None:
    """``tdcr console``: the browser console."""
    from app.wire.bus import DEFAULT_ENDPOINT

    console = commands.add_parser(
        "console", help="the browser console (starts a control core: simulator, replay or rig)",
        description="Serves the operator console (viser) and, unless --no-core, starts a "
                    "control-core process on the simulator; both on loopback by default.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    _add_core_options(console)
    console.add_argument("--bus", default=DEFAULT_ENDPOINT, help="Zenoh endpoint of the core")
    console.add_argument("--host", default="127.0.0.1", help="address the page is served on")
    console.add_argument("--port", type=_port, default=8080,
                         help="port of the page (the next free one if it is taken)")
    console.add_argument("--user", default=None,
                         help="this console's user on an authenticated bus (docs/bus.md)")
    console.add_argument("--password-file", type=Path, default=None, metavar="FILE",
                         help="the file whose first line is --user's password")
    console.add_argument("--no-core", action="store_true",
                         help="connect to a running core instead of starting one")
    console.add_argument("--rerun-port", type=_port, default=None,
                         help="also stream the states to a Rerun viewer on this port")
    console.add_argument("--name", type=_station_name, default=None,
                         help="this operator station's name on the bus and in every page "
                              "(default: user@host, with -2, -3... if that one is taken)")
    console.set_defaults(func=_console)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, WorkspaceError, OSError, ValueError, ImportError) as exc:  # OSError:
        # paths and connections; ImportError: an optional extra that is not installed
        print(f"tdcr: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
