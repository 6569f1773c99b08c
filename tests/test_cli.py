"""The tdcr command line: the main job runs and bad input exits 2 with a named error."""

import pytest

from app.cli import main
from control_core import CONTROLLER_KINDS


def test_track_prints_a_table_row(capsys):
    assert main(["track", "--period", "6", "--cycles", "1", "--controllers", "AFSMC"]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("AFSMC"))
    rmse_mm, min_tension = float(row.split()[1]), float(row.split()[5])
    assert 0.0 < rmse_mm < 3.0 and min_tension >= 0.0


@pytest.mark.parametrize("argv, message", [
    (["track", "--robot", "nosuch"], "no robot set named 'nosuch'"),
    (["track", "--period", "-3"], "period"),
    (["track", "--cycles", "0"], "cycles"),
])
def test_bad_input_exits_2_naming_the_problem(capsys, argv, message):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_track_notes_a_path_faster_than_a_live_core_accepts(capsys):
    assert main(["track", "--period", "1", "--cycles", "1", "--controllers", "SMC"]) == 0
    assert "mm/s is above the 100 mm/s a live core (tdcr console) accepts" in \
        capsys.readouterr().out


def test_circle_given_by_path_still_gets_its_shape_error(capsys):
    from control_core.config import assets_dir
    circle = str(assets_dir() / "trajectories" / "circle.toml")
    assert main(["track", "--trajectory", circle, "--period", "6", "--cycles", "1",
                 "--controllers", "SMC"]) == 0
    row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("SMC"))
    assert float(row.split()[4]) > 0.0  # SE (Eq. 22) column, not "-"


@pytest.mark.parametrize("argv, message", [
    (["track", "--plant", "nosuch"], "no plant set named 'nosuch'"),
    (["track", "--robot", "/tmp/no-such-robot.toml"], "no-such-robot.toml"),  # not "--contr.."
    (["console", "--no-core", "--bus", "127.0.0.1:17447"], "is not a Zenoh endpoint"),
])
def test_more_bad_options(capsys, argv, message):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("command, name", [("track", "my-robot.toml"), ("console", "my.TOML"),
                                           ("core", "my-robot")])
def test_a_robot_file_of_ones_own_needs_its_controller_set_named(capsys, tmp_path, command,
                                                                name):
    from control_core.config import assets_dir
    robot = tmp_path / name
    robot.write_text((assets_dir() / "robots" / "experiment.toml").read_text())
    assert main([command, "--robot", str(robot)]) == 2  # nothing is started
    assert "--controller-set is required with a robot file of your own" in \
        capsys.readouterr().err


@pytest.mark.parametrize("port", ["0", "99999"])
def test_a_port_out_of_range_is_refused_by_the_parser(capsys, port):
    with pytest.raises(SystemExit) as exit_:
        main(["console", "--port", port])
    assert exit_.value.code == 2 and "a TCP port is 1-65535" in capsys.readouterr().err


def test_rerun_into_a_missing_folder_says_so(capsys, tmp_path):
    from residual_runs import recorded_run

    run = recorded_run(tmp_path / "runs", "circle", seed=0).path  # a tdcr-run/1 log, as written
    assert main(["rerun", str(run), "--out", str(tmp_path / "nodir" / "x.rrd")]) == 2
    assert "nodir: no such folder" in capsys.readouterr().err
    assert main(["rerun", str(run), "--out", str(tmp_path / "x.txt")]) == 2
    assert "x.txt: a Rerun recording is a .rrd file" in capsys.readouterr().err


def test_a_console_whose_port_is_taken_says_where_it_is_instead():
    import socket
    import subprocess
    import sys
    import threading

    from processes import free_endpoint, stop, wait_for

    with socket.socket() as taken:  # another console, say
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        process = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "console", "--no-core", "--port", str(port),
             "--bus", free_endpoint()],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        said: list[str] = []
        reader = threading.Thread(target=lambda: said.extend(process.stderr), daemon=True)
        reader.start()  # (a readline here would block if the line never came)
        try:
            wait_for(lambda: any("is taken" in line for line in said), timeout=60.0,
                     what="the console's word on its port")
            assert any(f"port {port} is taken (another console?); this one is on port" in line
                       for line in said)
        finally:
            stop(process)
            process.stderr.close()


def test_two_sigterms_a_few_ms_apart_stop_the_console_and_its_core_cleanly(tmp_path):
    """They once interrupted the shutdown itself: a console that hung on its port, or exited
    with a traceback."""
    import os
    import signal
    import subprocess
    import sys
    import threading
    import time

    from processes import free_endpoint, free_port, stop, wait_for

    bus, port = free_endpoint(), free_port()
    process = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "console", "--port", str(port), "--bus", bus,
         "--plant", "ideal", "--record", str(tmp_path / "runs")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    said: list[str] = []
    threading.Thread(target=lambda: said.extend(process.stdout), daemon=True).start()
    try:
        wait_for(lambda: any("console: http" in line for line in said), timeout=300.0,
                 what="the console up", process=None)
        os.kill(process.pid, signal.SIGTERM)
        time.sleep(0.002)
        os.kill(process.pid, signal.SIGTERM)
        assert process.wait(timeout=120) == 0
        assert not any("Traceback" in line for line in said), "".join(said)[-2000:]
        core = subprocess.run(["pgrep", "-f", f"app.cli core --listen {bus} "],
                              capture_output=True, text=True)
        assert core.stdout.strip() == "", "the console's core outlived it"
        import socket
        with socket.socket() as again:  # its port is free again
            again.bind(("127.0.0.1", port))
    finally:
        subprocess.run(["pkill", "-9", "-f", f"app.cli core --listen {bus} "],
                       capture_output=True)
        stop(process)


def test_a_bad_option_is_one_line_without_the_usage(capsys):
    """`tdcr core --rate 5000` printed seven lines of usage before the one that matters."""
    with pytest.raises(SystemExit) as exit_:
        main(["core", "--rate", "5000"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2
    assert err.splitlines() == ["tdcr core: error: argument --rate: must be a rate in [1, 1000] "
                                "Hz, got 5000", "(`tdcr core --help` lists the options)"]


def test_a_station_name_with_characters_a_bus_key_cannot_have_is_refused(capsys):
    with pytest.raises(SystemExit):
        main(["console", "--name", "bench 3/*"])
    assert "a station name is 1-64 letters, digits and _ . @ -" in capsys.readouterr().err


def test_the_readme_says_how_many_rows_tdcr_track_prints(capsys):
    """One row per default controller; the README's line for `tdcr track` says how many."""
    from pathlib import Path

    from app.cli import build_parser

    defaults = build_parser().parse_args(["track"]).controllers
    assert main(["track", "--period", "6", "--cycles", "1"]) == 0
    rows = [line.split()[0] for line in capsys.readouterr().out.splitlines()
            if line.split() and line.split()[0] in CONTROLLER_NAMES]
    assert rows == defaults
    readme = (Path(__file__).parents[1] / "README.md").read_text()
    said = readme[readme.index("tdcr track                           #"):]
    said = said[:said.index("tdcr experiment all")]
    words = {1: "one row", 2: "two rows", 3: "three rows", 4: "four rows"}
    assert words[len(defaults)] in said and all(name in said for name in defaults)


CONTROLLER_NAMES = CONTROLLER_KINDS


def test_the_core_says_what_it_does_while_its_kernels_load(tmp_path):
    """A cold start said nothing for ~20 s: the core's first line says it is loading (or on
    the first start after an install compiling) its kernels, before it takes that time."""
    import subprocess
    import sys

    from processes import free_port, stop

    core = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "core", "--listen",
         f"tcp/127.0.0.1:{free_port()}", "--plant", "ideal", "--record", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = [core.stdout.readline() for _ in range(3)]
    finally:
        stop(core)
    assert lines[0].startswith("control core: loading the control kernels (the first start "
                               "after an install compiles them: a minute or two)..."), lines
    assert lines[1].startswith("control core: kernels ready in "), lines
    assert lines[2].startswith("control core: experiment on "), lines
