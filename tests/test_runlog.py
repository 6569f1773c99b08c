"""Run logs (tdcr-run/1): exact round trips, crash safety, every rejection naming file and row/key."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from app.records.runlog import (BASE_COLUMNS, MIN_COLUMNS, RunLogError, RunLogWriter, read_run,
                        write_run)
from control_core.robot import DahlCapstan, Limits, Robot
from processes import wait_for

ROOT = Path(__file__).resolve().parent.parent

ROBOT = Robot(name="bench", L=0.148, H=0.044, R=0.01, m1=0.019, m2=0.025, E=56.278e9, I=5.153e-13,
              gravity=np.array([0.0, -9.8, 0.0]),
              friction=DahlCapstan(mu=0.3, sigma=1000.0, alpha=1.0))


def sidecar(**extra: object) -> dict:
    return {**ROBOT.sidecar(), "controller": "afsmc", **extra}


def bits(a: np.ndarray) -> np.ndarray:
    """Compare float64 bit patterns: exact, tells -0.0 from 0.0, NaN equal to NaN."""
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def nasty(rng: np.random.Generator, n: int) -> np.ndarray:
    """Floats that a short decimal format would not round-trip."""
    values = rng.standard_normal(n) * 10.0 ** rng.integers(-300, 300, n)
    values[:4] = [1 / 3, 5e-324, -0.0, 0.1 + 0.2]
    return values


def columns(n: int = 40, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    cols = {name: nasty(rng, n) for name in BASE_COLUMNS}
    cols["t"] = np.cumsum(rng.uniform(1e-4, 0.02, n)) + 1 / 3
    for name in ("f1", "f2", "f3", "f4", "u1", "u2", "u3", "u4"):
        cols[name] = np.abs(cols[name])
    cols["x"][[2, 5]] = np.nan
    cols["y"][[2, 5]] = np.nan
    cols["xd"][7] = cols["yd"][7] = np.nan
    cols["u3"][[1, 9]] = np.nan
    cols["friction1"] = nasty(rng, n)
    cols["f_hat1"] = nasty(rng, n)
    cols["f_hat1"][3] = np.nan
    return cols


# ------------------------------------------------------------------------------ round trips


def test_write_run_round_trip_is_bit_exact(tmp_path: Path) -> None:
    cols = columns(2000)
    csv_path, json_path = write_run(tmp_path / "run", sidecar(gains=np.array([20.0, 20.0])), cols)
    assert (csv_path, json_path) == (tmp_path / "run.csv", tmp_path / "run.json")
    run = read_run(csv_path)
    assert run.columns == BASE_COLUMNS + ("friction1", "f_hat1")
    np.testing.assert_array_equal(bits(run.t), bits(cols["t"]))
    for name, got in (("q", run.q), ("dq", run.dq), ("f", run.tensions), ("u", run.command)):
        want = np.column_stack([cols[f"{name}{i}"] for i in range(1, got.shape[1] + 1)])
        np.testing.assert_array_equal(bits(got), bits(want))
    np.testing.assert_array_equal(bits(run.tip), bits(np.column_stack([cols["x"], cols["y"]])))
    np.testing.assert_array_equal(bits(run.tip_desired),
                                  bits(np.column_stack([cols["xd"], cols["yd"]])))
    assert set(run.extras) == {"friction1", "f_hat1"}
    for name in run.extras:
        np.testing.assert_array_equal(bits(run.extras[name]), bits(cols[name]))
    # empty fields are NaN and nothing else is
    assert np.isnan(run.tip).sum() == 4 and np.isnan(run.tip[[2, 5]]).all()
    assert np.isnan(run.command).sum() == 2 and np.isnan(run.command[[1, 9], 2]).all()
    assert np.isnan(run.extras["f_hat1"]).sum() == 1
    text = csv_path.read_text().splitlines()
    assert text[0] == ",".join(run.columns)
    assert text[3].split(",")[9:11] == ["", ""] and "nan" not in csv_path.read_text()
    assert run.sidecar["format"] == "tdcr-run/1" and run.sidecar["gains"] == [20.0, 20.0]
    assert run.rate == pytest.approx(float(np.median(1 / np.diff(cols["t"]))), rel=1e-15)


def test_writer_round_trip_is_bit_exact(tmp_path: Path) -> None:
    cols = columns(30, seed=1)
    with RunLogWriter(tmp_path / "live", sidecar(name="rig A"), ["friction1", "f_hat1"]) as writer:
        for k in range(30):
            tip = None if k == 2 else [cols["x"][k], cols["y"][k]]  # row 6: NaN pair
            command = None if k == 0 else [cols[f"u{i}"][k] for i in range(1, 5)]
            writer.write_row(cols["t"][k], [cols["q1"][k], cols["q2"][k]],
                             np.array([cols["dq1"][k], cols["dq2"][k]]),
                             [cols[f"f{i}"][k] for i in range(1, 5)], tip,
                             [cols["xd"][k], cols["yd"][k]], command,
                             [cols["friction1"][k], cols["f_hat1"][k]])
    run = read_run(tmp_path / "live.csv")
    assert len(run) == 30
    np.testing.assert_array_equal(bits(run.t), bits(cols["t"]))
    np.testing.assert_array_equal(bits(run.q), bits(np.column_stack([cols["q1"], cols["q2"]])))
    np.testing.assert_array_equal(bits(run.dq), bits(np.column_stack([cols["dq1"], cols["dq2"]])))
    np.testing.assert_array_equal(bits(run.tensions),
                                  bits(np.column_stack([cols[f"f{i}"] for i in range(1, 5)])))
    want_command = np.column_stack([cols[f"u{i}"] for i in range(1, 5)])
    want_command[0] = np.nan
    np.testing.assert_array_equal(bits(run.command), bits(want_command))
    assert np.isnan(run.tip[[2, 5]]).all() and not np.isnan(np.delete(run.tip, [2, 5], 0)).any()
    np.testing.assert_array_equal(bits(run.extras["f_hat1"]), bits(cols["f_hat1"]))
    # the declared model comes back as a Robot
    robot = run.robot
    assert robot.name == "rig A" and robot.limits == Limits(8e-3, 1.2, 20.0, 0.0)
    assert (robot.L, robot.H, robot.R, robot.m1, robot.m2, robot.E, robot.I) == \
        (0.148, 0.044, 0.01, 0.019, 0.025, 56.278e9, 5.153e-13)
    assert robot.friction == DahlCapstan(mu=0.3, sigma=1000.0, alpha=1.0)
    np.testing.assert_array_equal(robot.gravity, [0.0, -9.8, 0.0])


def hostile(rng: np.random.Generator, n: int) -> np.ndarray:
    """Floats whose text is easy to get wrong: random bit patterns (every exponent, subnormals),
    magnitudes around repr's switches to an exponent (1e-4, 1e16), numbers whose digits hold
    '0.0000' (10.00001), the extremes, negative zero, NaN."""
    raw = rng.integers(0, 2 ** 64, n, dtype=np.uint64, endpoint=False).view(np.float64)
    near = rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(-8.0, 20.0, n)
    shortened = np.array([float(f"{v:.{k}g}") for v, k in zip(near, rng.integers(1, 18, n))])
    edges = np.array([0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 1e-5, 1.5e-5, 1e-4,
                      1e-6, 1e-7, 1e-10, 1e15, 1e16, 1e22, 10.00001, -100.0000123, 1.0,
                      9999999999999998.0, 1.7976931348623157e308, -1.7976931348623157e308])
    with np.errstate(over="ignore"):  # (the largest float's next is infinity: dropped below)
        edges = np.concatenate([edges, np.nextafter(edges, np.inf),
                                np.nextafter(edges, -np.inf)])
    # NaN bit patterns stay (empty fields); infinity is refused before any text is written
    values = np.concatenate([raw, near, shortened, edges, [np.nan]])
    return values[~np.isinf(values)]


def test_every_number_is_written_as_its_repr_byte_for_byte(tmp_path: Path) -> None:
    """The writer's text is repr's, field for field, NaN as an empty field (whatever it does to
    be fast): compared with a CSV built here with repr alone."""
    rng = np.random.default_rng(7)
    values = hostile(rng, 30_000)
    rng.shuffle(values)
    n = values.size // 3
    cols = {"t": np.arange(n) * 1e-3, **{name: np.zeros(n) for name in BASE_COLUMNS[1:]}}
    extras = ("a", "b", "c")  # extra columns: any number, or empty
    cols.update({name: values[k * n:(k + 1) * n] for k, name in enumerate(extras)})
    csv_path, _ = write_run(tmp_path / "hostile", sidecar(), cols)
    names = list(BASE_COLUMNS + extras)
    want = [",".join(names)] + [
        ",".join("" if np.isnan(v) else repr(v) for v in row)
        for row in np.column_stack([cols[name] for name in names]).tolist()]
    got = csv_path.read_text().split("\n")
    assert got[-1] == "" and len(got) - 1 == len(want)
    for k, (line, expected) in enumerate(zip(got, want)):
        assert line == expected, f"line {k + 1}"


def test_the_fast_number_text_checks_itself_and_falls_back_to_repr(tmp_path: Path,
                                                                    monkeypatch) -> None:
    from app.records import runlog

    assert runlog._fast_ok()  # with the tested msgspec the fast text is the one written
    cols = columns(500, seed=3)
    fast = write_run(tmp_path / "fast", sidecar(), cols)[0].read_text()
    # a layout rewrite that breaks (1e-07 written 1e-7) is caught by the probe, and repr writes
    from app.records import repr_text
    rewrite = repr_text.rows_text
    monkeypatch.setattr(repr_text, "rows_text", lambda text: rewrite(text).replace(b"e-0", b"e-"))
    assert not runlog._fast_ok()
    monkeypatch.setattr(runlog, "_FAST_OK", False)
    assert write_run(tmp_path / "repr", sidecar(), cols)[0].read_text() == fast


def test_robot_name_defaults_to_stem_and_friction_may_be_null(tmp_path: Path) -> None:
    declared = {**ROBOT.sidecar(), "friction": None, "gravity": [0.0, 0.0, -9.81]}
    write_run(tmp_path / "sim_circle", declared, columns(12))
    robot = read_run(tmp_path / "sim_circle.csv").robot
    assert robot.name == "sim_circle" and robot.friction is None
    np.testing.assert_array_equal(robot.gravity, [0.0, 0.0, -9.81])


def test_write_run_without_commands_writes_seventeen_columns_empty(tmp_path: Path) -> None:
    cols = {k: v for k, v in columns(12).items() if k in MIN_COLUMNS}
    write_run(tmp_path / "r", sidecar(), cols)
    lines = (tmp_path / "r.csv").read_text().splitlines()
    assert lines[0] == ",".join(BASE_COLUMNS)
    assert all(line.endswith(",,,,") for line in lines[1:])
    run = read_run(tmp_path / "r.csv")
    assert np.isnan(run.command).all() and run.command.shape == (12, 4) and run.extras == {}


def test_reader_accepts_a_file_that_stops_after_yd(tmp_path: Path) -> None:
    cols = columns(15)
    write_run(tmp_path / "full", sidecar(), cols)
    lines = (tmp_path / "full.csv").read_text().splitlines()
    short = [",".join(line.split(",")[:len(MIN_COLUMNS)]) for line in lines]
    (tmp_path / "short.csv").write_text("\n".join(short) + "\n")
    (tmp_path / "short.json").write_text((tmp_path / "full.json").read_text())
    run, full = read_run(tmp_path / "short.csv"), read_run(tmp_path / "full.csv")
    assert run.columns == MIN_COLUMNS and run.extras == {}
    assert run.command.shape == (15, 4) and np.isnan(run.command).all()
    np.testing.assert_array_equal(bits(run.q), bits(full.q))
    np.testing.assert_array_equal(bits(run.tip_desired), bits(full.tip_desired))


def test_sidecar_is_on_disk_when_the_writer_opens(tmp_path: Path) -> None:
    writer = RunLogWriter(tmp_path / "open", sidecar(notes="before any row"))
    try:
        data = json.loads((tmp_path / "open.json").read_text())
        assert data["format"] == "tdcr-run/1" and data["notes"] == "before any row"
        assert data["robot"]["L"] == 0.148 and data["friction"]["model"] == "dahl_capstan"
        assert (tmp_path / "open.csv").read_text() == ",".join(BASE_COLUMNS) + "\n"
    finally:
        writer.close()


def test_close_adds_how_the_run_ended_to_the_sidecar(tmp_path: Path) -> None:
    writer = RunLogWriter(tmp_path / "ended", sidecar(notes="kept"))
    _write_rows(writer, 12)
    writer.close(ended="stopped by the operator", rows=12)
    writer.close(ended="twice")  # closed already: nothing changes
    run = read_run(tmp_path / "ended.csv")
    assert len(run) == 12 and run.sidecar["notes"] == "kept"
    assert run.sidecar["ended"] == "stopped by the operator" and run.sidecar["rows"] == 12


def test_close_does_not_change_what_the_sidecar_declared(tmp_path: Path) -> None:
    writer = RunLogWriter(tmp_path / "declared", sidecar(notes="kept"))
    _write_rows(writer, 12)
    with pytest.raises(ValueError, match="has friction, notes already"):
        writer.close(friction=None, notes="changed", ended="x")
    writer.close(ended="stopped")
    run = read_run(tmp_path / "declared.csv")
    assert run.sidecar["notes"] == "kept" and run.sidecar["friction"]["model"] == "dahl_capstan"


def test_a_sidecar_rewrite_that_fails_keeps_the_old_one_and_no_temporary(tmp_path: Path,
                                                                         monkeypatch) -> None:
    import os
    writer = RunLogWriter(tmp_path / "full", sidecar(notes="kept"))
    _write_rows(writer, 12)

    def disk_full(fd):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(os, "fsync", disk_full)
    with pytest.raises(OSError, match="No space left"):
        writer.close(ended="stopped")
    monkeypatch.undo()
    assert json.loads((tmp_path / "full.json").read_text())["notes"] == "kept"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["full.csv", "full.json"]
    assert len(read_run(tmp_path / "full.csv")) == 12  # every row on disk


# ---------------------------------------------------------------------------- crash safety


def _write_rows(writer: RunLogWriter, n: int, t0: float = 0.0) -> None:
    for k in range(n):
        writer.write_row(t0 + k * 0.01, [1e-3 * k, -2e-3], [0.1, 0.2], [1.0, 0.0, 2.0, 0.5],
                         [0.01, 0.02], None, [1.0, 0.0, 2.0, 0.5])


def test_rows_reach_the_file_within_the_flush_interval_without_close(tmp_path: Path) -> None:
    writer = RunLogWriter(tmp_path / "crash", sidecar(), flush_interval=0.05)
    _write_rows(writer, 25)
    # no further write, no flush(), no close(): only the writer's thread may save them (within
    # the interval on a machine that gives it the CPU; waited for, not timed, on a busy one)
    wait_for(lambda: (tmp_path / "crash.csv").read_text().count("\n") == 26, timeout=60.0,
             what="the rows on disk")
    run = read_run(tmp_path / "crash.csv")
    assert len(run) == 25 and run.q[24, 0] == pytest.approx(0.024, abs=0)  # 1e-3*24
    np.testing.assert_array_equal(run.t, np.arange(25) * 0.01)
    writer.close()


def test_explicit_flush_keeps_every_row_so_far(tmp_path: Path) -> None:
    writer = RunLogWriter(tmp_path / "flushed", sidecar(), flush_interval=1.0)
    _write_rows(writer, 12)
    writer.flush()
    assert len(read_run(tmp_path / "flushed.csv")) == 12
    _write_rows(writer, 3, t0=1.0)
    writer.close()
    run = read_run(tmp_path / "flushed.csv")
    assert len(run) == 15 and run.t[-1] == 1.02


def test_killed_process_keeps_rows_older_than_the_interval(tmp_path: Path) -> None:
    # a separate process, so the kill is real; it imports only the writer (tests/ needs pytest)
    script = (
        "import json, os, signal, sys, time\n"
        "sys.path.insert(0, sys.argv[1])\n"
        "from app.records.runlog import RunLogWriter\n"
        "w = RunLogWriter(sys.argv[2], json.loads(sys.argv[3]), flush_interval=0.05)\n"
        "for k in range(20):\n"
        "    w.write_row(k * 0.01, [1e-3 * k, 0], [0, 0], [1, 0, 2, 0.5], None, None, [1, 0, 2, 0.5])\n"
        "time.sleep(0.2)\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n")
    proc = subprocess.run([sys.executable, "-c", script, str(ROOT), str(tmp_path / "killed"),
                           json.dumps({**sidecar(), "started": "2026-12-18T05:00:00+00:00"})],
                          cwd=ROOT, capture_output=True, timeout=30)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()
    run = read_run(tmp_path / "killed.csv")
    assert len(run) == 20 and run.command[19, 2] == 2.0
    assert run.cut_short.startswith("killed.csv was never closed")  # and the reader says so


# ------------------------------------------------------------------------- writer refusals


def test_writer_refuses_time_that_does_not_increase(tmp_path: Path) -> None:
    with RunLogWriter(tmp_path / "w", sidecar()) as writer:
        _write_rows(writer, 3)  # t = 0, 0.01, 0.02
        for t in (0.02, 0.015):
            with pytest.raises(RunLogError, match=r"w\.csv: row 4, column t: t=0\.0(2|15) is not "
                                                  r"greater than the previous row's t=0\.02"):
                writer.write_row(t, [0, 0], [0, 0], [1, 1, 1, 1], None, None, None)
        writer.write_row(0.03, [0, 0], [0, 0], [1, 1, 1, 1], None, None, None)
    run = read_run(tmp_path / "w.csv", min_rows=2)
    np.testing.assert_array_equal(run.t, [0.0, 0.01, 0.02, 0.03])  # refused rows were not written


@pytest.mark.parametrize("kwargs, where", [
    ({"tensions": [1.0, -0.5, 0.0, 2.0]}, "row 1, column f2: negative tension -0.5"),
    ({"command": [1.0, 0.0, -1e-9, 2.0]}, "row 1, column u3: negative tension -1e-09"),
    ({"q": [0.0, np.nan]}, "row 1, column q2: empty"),
    ({"dq": [np.inf, 0.0]}, "row 1, column dq1: inf is not finite"),
    ({"tip": [0.01, np.nan]}, "row 1, column y: y is empty but x is not"),
    ({"t": -0.1}, "row 1, column t: negative time"),
    ({"tensions": [1.0, 1.0, 1.0]}, "row 1, tensions: expected 4 values, got 3"),
])
def test_writer_refuses_rows_the_reader_would_reject(tmp_path: Path, kwargs: dict,
                                                     where: str) -> None:
    row = {"t": 0.0, "q": [0.0, 0.0], "dq": [0.0, 0.0], "tensions": [1.0, 1.0, 1.0, 1.0],
           "tip": None, "tip_desired": None, "command": None, **kwargs}
    with RunLogWriter(tmp_path / "w", sidecar()) as writer:
        with pytest.raises(RunLogError) as info:
            writer.write_row(**row)
    assert str(tmp_path / "w.csv") in str(info.value) and where in str(info.value)
    assert (tmp_path / "w.csv").read_text() == ",".join(BASE_COLUMNS) + "\n"


@pytest.mark.parametrize("missing", ["robot", "gravity", "friction"])
def test_writer_requires_the_declared_model(tmp_path: Path, missing: str) -> None:
    declared = sidecar()
    del declared[missing]
    with pytest.raises(ValueError, match=rf"w\.json: {missing}: missing required key"):
        RunLogWriter(tmp_path / "w", declared)
    assert not (tmp_path / "w.csv").exists() and not (tmp_path / "w.json").exists()


def test_writer_never_overwrites_a_recording_unless_asked(tmp_path: Path) -> None:
    with RunLogWriter(tmp_path / "w", sidecar()) as writer:
        _write_rows(writer, 2)
    with pytest.raises(FileExistsError, match=r"w\.csv"):
        RunLogWriter(tmp_path / "w", sidecar())
    assert len(read_run(tmp_path / "w.csv", min_rows=2)) == 2
    RunLogWriter(tmp_path / "w", sidecar(), overwrite=True).close()
    assert (tmp_path / "w.csv").read_text() == ",".join(BASE_COLUMNS) + "\n"


@pytest.mark.parametrize("change, where", [
    ({"f2": ("at", 6, -1.0)}, "row 7, column f2: negative tension -1.0"),
    ({"t": ("at", 4, np.nan)}, "row 5, column t: empty"),
    ({"x": ("at", 0, np.nan)}, "row 1, column x: x is empty but y is not"),
    ({"t": ("at", 9, 0.0)}, "row 10, column t: t=0.0 is not greater"),
    ({"u2": ("drop",)}, "column u2: missing: give all of u1..u4 or none"),
    ({"yd": ("drop",)}, "column yd: missing from columns"),
    ({"q1": ("short",)}, "column q1: has 11 rows, t has 12"),
])
def test_write_run_refuses_bad_arrays_and_writes_nothing(tmp_path: Path, change: dict,
                                                         where: str) -> None:
    cols = {k: v for k, v in columns(12).items() if k in BASE_COLUMNS}
    cols["x"][:] = 0.01
    cols["y"][:] = 0.02
    (name, (action, *args)), = change.items()
    if action == "at":
        cols[name][args[0]] = args[1]
    elif action == "drop":
        del cols[name]
    else:
        cols[name] = cols[name][:-1]
    with pytest.raises(RunLogError) as info:
        write_run(tmp_path / "bulk", sidecar(), cols)
    assert str(tmp_path / "bulk.csv") in str(info.value) and where in str(info.value)
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------- reader rejections


@pytest.fixture
def good(tmp_path: Path) -> Path:
    """A valid 12-row run, every tip present, to be broken by each test."""
    cols = columns(12)
    for name in ("x", "y", "xd", "yd"):
        cols[name] = np.linspace(0.01, 0.02, 12)
    write_run(tmp_path / "run", sidecar(), cols)
    read_run(tmp_path / "run.csv")  # valid before it is broken
    return tmp_path / "run.csv"


def edit_cell(path: Path, row: int, column: str, text: str) -> None:
    lines = path.read_text().splitlines()
    j = lines[0].split(",").index(column)
    fields = lines[row].split(",")
    fields[j] = text
    lines[row] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")


def edit_sidecar(path: Path, change) -> None:
    json_path = path.with_suffix(".json")
    data = json.loads(json_path.read_text())
    change(data)
    json_path.write_text(json.dumps(data))


def rejects(path: Path, *fragments: str, name: str | None = None, **kwargs) -> RunLogError:
    with pytest.raises(RunLogError) as info:
        read_run(path, **kwargs)
    message = str(info.value)
    assert (name or str(path)) in message, message
    for fragment in fragments:
        assert fragment in message, message
    return info.value


@pytest.mark.parametrize("row, column, text, reason", [
    (4, "dq1", "abc", "'abc' is not a number"),
    (2, "q1", "nan", "'nan' is not a number (a missing value is an empty field)"),
    (3, "f4", "inf", "'inf' is not a number"),
    (5, "f1", "1e999", "inf is not finite"),
    (6, "q2", " 0.5", "' 0.5' is not a number"),
    (1, "t", "", "empty field"),
    (7, "q1", "", "empty field"),
    (8, "dq2", "", "empty field"),
    (9, "f3", "", "empty field"),
    (3, "f2", "-0.25", "negative tension -0.25"),
    (4, "u4", "-1", "negative tension -1.0"),
    (5, "x", "", "x is empty but y is not"),
    (6, "yd", "", "yd is empty but xd is not"),
    (1, "t", "-0.5", "negative time -0.5"),
    (10, "friction1", "x", "'x' is not a number"),
])
def test_reader_rejects_bad_fields_naming_row_and_column(good: Path, row: int, column: str,
                                                         text: str, reason: str) -> None:
    edit_cell(good, row, column, text)
    error = rejects(good, f"row {row} (line {row + 1}), column {column}: {reason}")
    assert (error.row, error.column) == (row, column)


def test_reader_rejects_time_that_does_not_strictly_increase(good: Path) -> None:
    t = read_run(good).t
    edit_cell(good, 6, "t", repr(float(t[4])))
    rejects(good, f"row 6 (line 7), column t: t={float(t[4])!r} is not greater than the previous "
                  f"row's t={float(t[4])!r}")
    edit_cell(good, 6, "t", repr(float(t[3])))
    rejects(good, "row 6 (line 7), column t: t=", "is not greater")


def test_reader_rejects_wrong_field_counts_and_blank_lines(good: Path) -> None:
    lines = good.read_text().splitlines()
    good.write_text("\n".join(lines[:3] + [lines[3] + ",1.0"] + lines[4:]) + "\n")
    rejects(good, "row 3 (line 4): 20 fields, expected 19")
    good.write_text("\n".join(lines[:5] + [lines[5].rsplit(",", 1)[0]] + lines[6:]) + "\n")
    rejects(good, "row 5 (line 6): 18 fields, expected 19")
    good.write_text("\n".join(lines[:8] + [""] + lines[8:]) + "\n")
    rejects(good, "row 8 (line 9): a blank line")
    good.write_text("\n".join(lines) + "\n\n\n")  # blank lines at the very end are nothing
    assert len(read_run(good)) == 12


@pytest.mark.parametrize("header_change, fragment", [
    (lambda h: ["t", "q2", "q1"] + h[3:], "header: column 2 is 'q2', expected 'q1'"),
    (lambda h: ["time"] + h[1:], "header: column 1 is 'time', expected 't'"),
    (lambda h: h[:9] + ["X"] + h[10:], "header: column 10 is 'X', expected 'x'"),
    (lambda h: h[:13] + ["u2", "u1"] + h[15:], "header: column 14 is 'u2', expected 'u1'"),
    (lambda h: h[:17] + ["friction1", "friction1"], "duplicate column 'friction1'"),
])
def test_reader_rejects_wrong_columns_naming_the_first_wrong_one(good: Path, header_change,
                                                                 fragment: str) -> None:
    lines = good.read_text().splitlines()
    lines[0] = ",".join(header_change(lines[0].split(",")))
    good.write_text("\n".join(lines) + "\n")
    rejects(good, fragment)


def test_reader_rejects_a_file_that_stops_before_yd(good: Path) -> None:
    lines = good.read_text().splitlines()
    good.write_text("\n".join(",".join(line.split(",")[:12]) for line in lines) + "\n")
    rejects(good, "header: stops after 'xd'", "'yd' is missing")


def test_reader_rejects_partial_commands(good: Path) -> None:
    lines = good.read_text().splitlines()
    good.write_text("\n".join(",".join(line.split(",")[:15]) for line in lines) + "\n")
    rejects(good, "header: column 16 missing, expected 'u3'")


def test_reader_rejects_missing_header_and_empty_file(good: Path) -> None:
    lines = good.read_text().splitlines()
    good.write_text("\n".join(lines[1:]) + "\n")
    rejects(good, "header: header row missing (line 1 starts with the number")
    good.write_text("")
    rejects(good, "header: header row missing (the file is empty)")


def test_reader_rejects_too_short_runs(good: Path) -> None:
    rejects(good, "rows: only 12 data rows, fewer than min_rows=13", min_rows=13)
    assert len(read_run(good, min_rows=12)) == 12
    lines = good.read_text().splitlines()
    good.write_text("\n".join(lines[:10]) + "\n")
    rejects(good, "rows: only 9 data rows, fewer than min_rows=10")


def test_reader_rejects_missing_or_broken_sidecar(good: Path) -> None:
    json_path = good.with_suffix(".json")
    text = json_path.read_text()
    json_path.write_text(text[:-10])
    rejects(good, f"{json_path}: not valid JSON", name=str(json_path))
    json_path.write_text(text.replace("1000.0", "NaN"))
    rejects(good, f"{json_path}: not valid JSON", "NaN", name=str(json_path))
    json_path.write_text("[1, 2]")
    rejects(good, f"{json_path}: expected a JSON object, got list", name=str(json_path))
    json_path.unlink()
    rejects(good, f"{json_path}: missing sidecar", name=str(json_path))


def _delete(*keys: str):
    def change(data: dict) -> None:
        target = data
        for key in keys[:-1]:
            target = target[key]
        del target[keys[-1]]
    return change


def _set(value: object, *keys: str):
    def change(data: dict) -> None:
        target = data
        for key in keys[:-1]:
            target = target[key]
        target[keys[-1]] = value
    return change


@pytest.mark.parametrize("change, fragment", [
    (_delete("format"), "format: missing key"),
    (_set("tdcr-run/2", "format"), "format: 'tdcr-run/2' is not 'tdcr-run/1'"),
    (_delete("robot"), "robot: missing required key"),
    (_delete("gravity"), "gravity: missing required key"),
    (_delete("friction"), "friction: missing required key"),
    *[(_delete("robot", key), f"robot.{key}: missing required key")
      for key in ("L", "H", "R", "m1", "m2", "E", "I")],
    (_set("0.148 m", "robot", "L"), "robot.L: expected a number in SI units (length), got '0.148 m'"),
    (_set(True, "robot", "m1"), "robot.m1: expected a number"),
    (_set(0, "robot", "L"), "robot.L: must be positive, got 0.0"),
    (_set(-1.0, "robot", "E"), "robot.E: must be positive, got -1.0"),
    (_set(-0.01, "robot", "H"), "robot.H: must be non-negative, got -0.01"),
    (_set(148.0, "robot", "L"), "robot.L: 148.0 outside (0, 2]"),  # mm written as m
    (_set(1.0, "robot", "name"), "robot.name: unknown key"),
    (_set([0.0, -9.8], "gravity"), "gravity: expected a list of 3 numbers"),
    (_set("down", "gravity"), "gravity: expected a list of 3 numbers"),
    (_set([0.0, "g", 0.0], "gravity"), "gravity[1]: expected a number"),
    (_set("coulomb", "friction", "model"), "friction.model: 'coulomb' is not a known model"),
    (_set(3.0, "friction"), "friction: expected null or an object, got float"),
    *[(_delete("friction", key), f"friction.{key}: missing required key")
      for key in ("model", "mu", "sigma", "alpha")],
    (_set(0.0, "friction", "sigma"), "friction.sigma: must be positive"),
    (_set(None, "friction", "alpha"), "friction.alpha: expected a number"),
    (_set(3, "name"), "name: expected a string"),
])
def test_reader_rejects_bad_sidecar_naming_the_key(good: Path, change, fragment: str) -> None:
    edit_sidecar(good, change)
    rejects(good, fragment, name=str(good.with_suffix(".json")))


def test_reader_rejects_a_missing_csv_and_a_wrong_suffix(tmp_path: Path) -> None:
    rejects(tmp_path / "none.csv", f"{tmp_path / 'none.csv'}: no such file")
    (tmp_path / "run.txt").write_text("t\n")
    rejects(tmp_path / "run.txt", f"{tmp_path / 'run.txt'}: expected a NAME.csv file")


def test_error_is_a_value_error_with_file_row_and_column(good: Path) -> None:
    edit_cell(good, 3, "f2", "-1")
    error = rejects(good)
    assert isinstance(error, ValueError)
    assert (error.path, error.row, error.column) == (str(good), 3, "f2")
    assert str(error).startswith(f"{good}: row 3 (line 4), column f2: ")


def test_a_log_cut_short_or_never_closed_says_so_when_read(tmp_path):
    """A core killed during a run leaves a sidecar without 'rows'; a log that lost its end has
    fewer rows than its sidecar says: both are named by the reader (and by tdcr rerun)."""
    from app.cli import main

    n = 40
    columns = {"t": np.arange(n) / 60.0, **{name: np.zeros(n) for name in
                                              ("q1", "q2", "dq1", "dq2", "f1", "f2", "f3", "f4",
                                               "x", "y", "xd", "yd")}}
    robot = ROBOT
    write_run(tmp_path / "closed", {**robot.sidecar(), "rows": n}, columns)
    assert read_run(tmp_path / "closed.csv").cut_short is None
    write_run(tmp_path / "short", {**robot.sidecar(), "rows": n + 25}, columns)
    assert read_run(tmp_path / "short.csv").cut_short == (
        f"short.csv is cut short: {n} of the {n + 25} rows its sidecar says were written")
    write_run(tmp_path / "killed", {**robot.sidecar(), "started": "2026-12-18T05:00:00+00:00"},
              columns)
    note = read_run(tmp_path / "killed.csv").cut_short
    assert note.startswith("killed.csv was never closed (its sidecar has no 'rows'")
    assert f"{n} rows, the last at t = {(n - 1) / 60:.2f} s" in note
    write_run(tmp_path / "foreign", robot.sidecar(), columns)  # another tool's log: no claim
    assert read_run(tmp_path / "foreign.csv").cut_short is None
    assert main(["rerun", str(tmp_path / "killed.csv"), "--out", str(tmp_path / "k.rrd")]) == 0


def test_the_writers_one_row_rules_accept_exactly_the_rows_the_block_check_accepts():
    """``write_row`` checks a row with ``_RowRules`` (plain Python: the block check costs ~250 us
    a row at 1 kHz) and asks the block check only for a refusal's words: the two must agree on
    every row, whichever rule it breaks."""
    from app.records.runlog import LIVE_COLUMNS, _first_problem, _RowRules

    columns = BASE_COLUMNS + LIVE_COLUMNS
    rules, rng = _RowRules(columns), np.random.default_rng(7)
    accepted = refused = 0
    for _ in range(4000):
        row = rng.uniform(0.0, 2.0, len(columns))
        for j in rng.choice(len(columns), size=rng.integers(0, 3), replace=False):
            row[j] = rng.choice([np.nan, np.inf, -np.inf, -1.0, 0.0, -0.0])
        t_before = rng.choice([None, 0.5, 1.0, row[0], np.nextafter(row[0], -1.0)])
        expected = _first_problem(row[None, :], columns, t_before) is None
        assert rules.accepts(row.tolist(), t_before) == expected, (row, t_before)
        accepted, refused = accepted + expected, refused + (not expected)
    assert accepted > 500 and refused > 500  # both sides of every rule were tried


class _StuckDisk:
    """The writer's file, whose next write waits until ``release`` is set (a disk under another
    job's writeback); ``started`` says a write is waiting."""

    def __init__(self, raw) -> None:
        import threading

        self.raw, self.started, self.release = raw, threading.Event(), threading.Event()

    def write(self, data):
        self.started.set()
        assert self.release.wait(timeout=60.0), "the test never released the write"
        return self.raw.write(data)

    def __getattr__(self, name):  # closed, fileno, close: the file's own
        return getattr(self.raw, name)


def test_a_row_is_taken_while_a_flush_waits_for_the_disk(tmp_path: Path) -> None:
    """The control loop writes a row a cycle; a flush on the flusher thread that waits for the
    disk must not hold it up (it did: both took one lock, the write inside it), and the rows
    still reach the file whole and in order."""
    import threading

    writer = RunLogWriter(tmp_path / "stuck", sidecar(), flush_interval=0.05)
    _write_rows(writer, 5)
    disk = writer._sink.handle = _StuckDisk(writer._sink.handle)
    flusher = threading.Thread(target=writer.flush)
    flusher.start()
    assert disk.started.wait(timeout=60.0)  # the flush waits for the disk, its lock held
    rows = threading.Thread(target=_write_rows, args=(writer, 20, 0.05))
    rows.start()  # overdue too: each row would flush now, were no write under way
    rows.join(timeout=60.0)
    assert not rows.is_alive() and not disk.release.is_set()  # taken while the write waited
    disk.release.set()
    flusher.join(timeout=60.0)
    writer.close()
    run = read_run(tmp_path / "stuck.csv")
    expected = [k * 0.01 for k in range(5)] + [0.05 + k * 0.01 for k in range(20)]
    np.testing.assert_array_equal(run.t, expected)  # (as _write_rows makes them)


class _FullDisk:
    """The writer's file on a disk with ``room`` bytes left: a write past it writes what fits,
    then the next one fails (ENOSPC), as a raw write to a full disk does."""

    def __init__(self, raw, room: int) -> None:
        self.raw, self.room = raw, room

    def write(self, data):
        if self.room <= 0:
            raise OSError(28, "No space left on device")
        written = self.raw.write(bytes(data[:self.room]))
        self.room -= written
        return written

    def __getattr__(self, name):  # closed, fileno, seek, tell, close: the file's own
        return getattr(self.raw, name)


def test_a_full_disk_ends_the_log_at_its_last_whole_row_and_the_sidecar_says_why(tmp_path):
    writer = RunLogWriter(tmp_path / "full", sidecar(), flush_interval=1.0)
    _write_rows(writer, 10)
    writer.flush()
    writer._sink.handle = _FullDisk(writer._sink.handle, room=50)  # half a row's room left
    _write_rows(writer, 10, t0=0.1)
    writer.flush()  # (never raises: the writer's thread must not die of it)
    with pytest.raises(OSError, match="the disk refused a write, the log ends at its last whole"):
        _write_rows(writer, 1, t0=0.2)
    writer.close(ended="recording failed", rows=writer.rows_written)
    run = read_run(tmp_path / "full.csv", min_rows=2)  # no partial row: it reads
    np.testing.assert_array_equal(run.t, np.arange(10) * 0.01)
    assert run.sidecar["rows"] == 10 and run.sidecar["ended"] == "recording failed"
    assert run.cut_short == ("full.csv is cut short: the disk refused a write after row 10 "
                             "(OSError: No space left on device); the rows after it are not "
                             "recorded")


def test_a_log_that_cannot_be_created_in_the_background_says_so_and_leaves_no_file(tmp_path):
    folder = tmp_path / "gone"  # (no such folder)
    writer = RunLogWriter(folder / "run", sidecar(), background=True)  # returns at once
    with pytest.raises(OSError, match="the log could not be created"):
        wait_for(lambda: _write_rows(writer, 1, t0=time.monotonic()) and False, timeout=60.0,
                 what="the writer's thread to fail the open")
    writer.close()
    assert not folder.exists()


def test_a_background_log_is_created_by_its_writer_and_keeps_every_row(tmp_path):
    writer = RunLogWriter(tmp_path / "later", sidecar(), background=True)
    _write_rows(writer, 30)  # (taken before, or while, the files are created)
    writer.close(rows=writer.rows_written)
    run = read_run(tmp_path / "later.csv", min_rows=2)
    assert len(run) == 30 and run.sidecar["rows"] == 30 and run.cut_short is None


def test_closing_without_waiting_returns_before_the_disk_is_done(tmp_path):
    writer = RunLogWriter(tmp_path / "slow", sidecar(), flush_interval=1.0)
    _write_rows(writer, 5)
    disk = writer._sink.handle = _StuckDisk(writer._sink.handle)
    writer.close(wait=False, ended="emergency stop")  # a control loop's: it never waits
    assert disk.started.wait(timeout=60.0)  # the writer's thread is writing the last rows
    assert not writer.done and writer.closed
    with pytest.raises(ValueError, match="writer is closed"):
        _write_rows(writer, 1, t0=1.0)
    disk.release.set()
    assert writer.wait_closed(timeout=60.0) and writer.close_error is None
    run = read_run(tmp_path / "slow.csv", min_rows=2)
    assert len(run) == 5 and run.sidecar["ended"] == "emergency stop"
