"""Run logs in the interchange format ``tdcr-run/1`` (CONVENTIONS.md, "Run log").

A run is a pair of files beside each other: ``NAME.csv`` (a header row, then one row per control
cycle) and ``NAME.json`` (the sidecar: ``"format": "tdcr-run/1"`` and the run's *declared* model,
``robot`` / ``gravity`` / ``friction``, plus any further keys).

* :class:`RunLogWriter` records a run row by row (rig or simulator loop);
* :func:`write_run` writes a whole run from arrays in one go (the experiment runner's fast path);
* :func:`read_run` reads and validates a run into a :class:`RecordedRun`.

Writing and reading share one set of rules, so a writer refuses exactly the rows a reader would
reject. Rules beyond the letter of CONVENTIONS.md (decided here, and enforced both ways):

* a missing value is an *empty field*; the texts ``nan`` / ``inf`` are never valid fields;
* ``x, y`` are both empty or both present, and so are ``xd, yd``;
* ``u1..u4`` may each be empty, but a present command is, like ``f``, a tension: ``>= 0``;
* ``t`` is time since the run's start: ``>= 0`` and strictly increasing;
* after ``yd`` a file either stops or continues with all of ``u1..u4``; extra columns (numeric, an
  empty field meaning NaN) may follow only after ``u4``;
* numbers are written with ``repr`` (the shortest text that round-trips a float64 exactly):
  byte for byte its text, made faster from msgspec's (``_format_rows``, checked against
  ``repr`` once per process, which writes instead should the two ever differ).

Errors name the file, the row (1-based data row: the first row after the header is row 1, which is
line 2 of the file) or the key, and the reason, as ``"<file>: <where>: <reason>"``.
"""

from __future__ import annotations

import csv
import errno
import io
import json
import math
import os
import re
import threading
import time
import weakref
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike

from app.records.header import HeaderError, RunHeader, read_header
from control_core.config import Field
from control_core.robot import (CONSTANTS, FRICTION_SCHEMA, MODEL_EFFECTS_SCHEMA, ROBOT_SCHEMA,
                                DahlCapstan, ModelEffects, Robot)

__all__ = [
    "BASE_COLUMNS", "FORMAT", "INTERNAL_COLUMNS", "LIVE_COLUMNS", "MIN_COLUMNS", "RecordedRun", "RunLogError", "RunLogWriter",
    "read_run", "validate_sidecar", "write_run",
]

FORMAT = "tdcr-run/1"
BASE_COLUMNS: tuple[str, ...] = ("t", "q1", "q2", "dq1", "dq2", "f1", "f2", "f3", "f4",
                                 "x", "y", "xd", "yd", "u1", "u2", "u3", "u4")
# Extra columns of every run the project records, live or in an experiment (NaN, an empty field,
# where unknown: the truth on a real plant, the controller's terms when no controller ran):
# a simulator's ground truth, then the controller's internals (f_hat, the switching term W_hat
# or W sgn(s), s, and F_d before Eq. 12), each per pair.
INTERNAL_COLUMNS: tuple[str, ...] = ("true_x", "true_y", "true_friction1", "true_friction2",
                                     "f_hat1", "f_hat2", "W_hat1", "W_hat2", "s1", "s2",
                                     "F_d1", "F_d2")
# A live run's log adds the wall clock: ``t_wall`` (s), the process's monotonic clock at each
# cycle's start, from the run's first row. ``t`` is the plant's (or a rig's) own clock, which a
# stall of the core does not advance: t_wall - t grows by every stall.
LIVE_COLUMNS: tuple[str, ...] = INTERNAL_COLUMNS + ("t_wall",)
MIN_COLUMNS: tuple[str, ...] = BASE_COLUMNS[:BASE_COLUMNS.index("yd") + 1]
COMMAND_COLUMNS: tuple[str, ...] = BASE_COLUMNS[len(MIN_COLUMNS):]

# Columns that must hold a finite number in every row; all others may be empty (NaN).
REQUIRED_COLUMNS: tuple[str, ...] = BASE_COLUMNS[:9]
# Both-or-neither pairs: half a tip position is not a position.
PAIRED_COLUMNS: tuple[tuple[str, str], ...] = (("x", "y"), ("xd", "yd"))
# Tensions, measured or commanded, are never negative (CONVENTIONS.md, "Generalized force").
TENSION_COLUMNS: tuple[str, ...] = ("f1", "f2", "f3", "f4", "u1", "u2", "u3", "u4")

ROBOT_KEYS = CONSTANTS  # the sidecar's "robot" keys
FRICTION_KEYS: tuple[str, ...] = ("model", "mu", "sigma", "alpha")

FLUSH_INTERVAL = 1.0  # s, the longest a written row may stay in the writer's buffer
PENDING_LIMIT = 60_000  # rows waiting for the disk, at most (1 min at 1 kHz); beyond, it stops

# One decimal number per line, or an empty line: what a field may hold (no nan/inf, no "1_0").
_NUMBER = r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
_COLUMN_TEXT = re.compile(rf"(?:(?:{_NUMBER})?\n)*")
_FIELD_TEXT = re.compile(rf"(?:{_NUMBER})?")


class RunLogError(ValueError):
    """A run log (or a row or sidecar about to be written) that breaks ``tdcr-run/1``.

    ``str()`` is ``"<file>: <where>: <reason>"``; ``where`` names the row (``"row 5 (line 6),
    column q1"``) or the sidecar key (``"robot.L"``), or is empty for the file as a whole
    (then ``"<file>: <reason>"``). ``row`` is the 1-based data row or None,
    ``column`` / ``key`` the column name or sidecar key, or None.
    """

    def __init__(self, path: str | os.PathLike[str], where: str, reason: str, *,
                 row: int | None = None, column: str | None = None,
                 key: str | None = None) -> None:
        super().__init__(f"{os.fspath(path)}: {where + ': ' if where else ''}{reason}")
        self.path, self.where, self.reason = os.fspath(path), where, reason
        self.row, self.column, self.key = row, column, key


# ----------------------------------------------------------------------------------- sidecar


def validate_sidecar(sidecar: Mapping[str, Any], source: str | os.PathLike[str], *,
                     need_format: bool = True) -> None:
    """Check the keys CONVENTIONS.md fixes; raise :class:`RunLogError` naming the key.

    Ranges are those of ``control_core.robot``'s schemas, so any robot a parameter file can
    declare can be recorded and read back, and a value in the wrong unit (a length in mm) is caught.
    """
    if not isinstance(sidecar, Mapping):
        raise RunLogError(source, "<sidecar>",
                          f"expected a JSON object, got {type(sidecar).__name__}")
    if need_format or "format" in sidecar:
        if "format" not in sidecar:
            raise RunLogError(source, "format", f"missing key (expected {FORMAT!r})", key="format")
        if sidecar["format"] != FORMAT:
            raise RunLogError(source, "format",
                              f"{sidecar['format']!r} is not {FORMAT!r}", key="format")
    for key in ("robot", "gravity", "friction"):
        if key not in sidecar:
            raise RunLogError(source, key, "missing required key (the run's declared model)",
                              key=key)
    robot = sidecar["robot"]
    if not isinstance(robot, Mapping):
        raise RunLogError(source, "robot", f"expected an object, got {_kind(robot)}", key="robot")
    _check_keys(robot, ROBOT_KEYS, source, "robot")
    for key in ROBOT_KEYS:
        _check_number(robot[key], ROBOT_SCHEMA[key], source, f"robot.{key}")
    gravity = sidecar["gravity"]
    if not isinstance(gravity, (list, tuple)) or len(gravity) != 3:
        raise RunLogError(source, "gravity", f"expected a list of 3 numbers, got {gravity!r}",
                          key="gravity")
    for i, value in enumerate(gravity):
        _check_number(value, ROBOT_SCHEMA["gravity"], source, f"gravity[{i}]")
    friction = sidecar["friction"]
    if friction is not None:
        if not isinstance(friction, Mapping):
            raise RunLogError(source, "friction",
                              f"expected null or an object, got {_kind(friction)}", key="friction")
        _check_keys(friction, FRICTION_KEYS, source, "friction")
        if friction["model"] != "dahl_capstan":
            raise RunLogError(source, "friction.model",
                              f"{friction['model']!r} is not a known model (known: dahl_capstan)",
                              key="friction.model")
        for key in FRICTION_KEYS[1:]:
            _check_number(friction[key], FRICTION_SCHEMA[key], source, f"friction.{key}")
    if "name" in sidecar and not isinstance(sidecar["name"], str):
        raise RunLogError(source, "name", f"expected a string, got {_kind(sidecar['name'])}",
                          key="name")
    effects = sidecar.get("model_effects")
    if effects is not None:  # effects a corrected model declares (robot file [model_effects])
        if not isinstance(effects, Mapping):
            raise RunLogError(source, "model_effects", f"expected an object, got {_kind(effects)}",
                              key="model_effects")
        for key, value in effects.items():
            if key not in MODEL_EFFECTS_SCHEMA:
                raise RunLogError(source, f"model_effects.{key}", "unknown key (known keys: "
                                  f"{', '.join(MODEL_EFFECTS_SCHEMA)})", key=f"model_effects.{key}")
            _check_number(value, MODEL_EFFECTS_SCHEMA[key], source, f"model_effects.{key}")


def _kind(value: object) -> str:
    return "null" if value is None else type(value).__name__


def _check_keys(data: Mapping[str, Any], keys: Sequence[str], source: str | os.PathLike[str],
                section: str) -> None:
    for key in keys:
        if key not in data:
            raise RunLogError(source, f"{section}.{key}", "missing required key",
                              key=f"{section}.{key}")
    for key in data:
        if key not in keys:
            raise RunLogError(source, f"{section}.{key}",
                              f"unknown key (known keys: {', '.join(keys)})",
                              key=f"{section}.{key}")


def _check_number(value: object, spec: Field, source: str | os.PathLike[str], key: str) -> None:
    # bool is an int in Python but never a physical quantity
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise RunLogError(source, key, f"expected a number in SI units ({spec.dimension}), "
                          f"got {value!r}", key=key)
    number = float(value)
    if not math.isfinite(number):
        raise RunLogError(source, key, f"{value!r} is not finite", key=key)
    below = number <= spec.lo if spec.lo_open else number < spec.lo
    above = number >= spec.hi if spec.hi_open else number > spec.hi
    if below or above:
        left, right = ("(" if spec.lo_open else "["), (")" if spec.hi_open else "]")
        if below and spec.lo == 0.0:
            reason = f"must be {'positive' if spec.lo_open else 'non-negative'}, got {number!r}"
        else:
            reason = f"{number!r} outside {left}{spec.lo:g}, {spec.hi:g}{right}"
        raise RunLogError(source, key, f"{reason} (SI units: {spec.dimension})", key=key)


def _json_default(value: object) -> object:
    # numpy values in the caller's keys (gains, trajectories) become plain JSON
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def _sidecar_text(sidecar: Mapping[str, Any], json_path: Path) -> str:
    """Validate the caller's keys (a header among them: ``app.records.header``) and render
    the sidecar, ``format`` first."""
    validate_sidecar(sidecar, json_path, need_format=False)
    if "header" in sidecar:
        try:
            read_header(sidecar, json_path)
        except HeaderError as error:
            raise RunLogError(json_path, "header", str(error)[:500], key="header") from None
    document = {"format": FORMAT, **{k: v for k, v in sidecar.items() if k != "format"}}
    try:
        return json.dumps(document, indent=2, allow_nan=False, default=_json_default) + "\n"
    except (TypeError, ValueError) as exc:
        raise RunLogError(json_path, "<sidecar>", f"not representable as JSON ({exc})") from None


def _write_atomic(path: Path, text: str) -> None:
    # a crash mid-write leaves the old file or none, never half a sidecar
    tmp = path.parent / f".{path.name}.tmp"
    try:
        with open(tmp, "w", encoding="utf-8", newline="\n") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:  # a full disk, say: the old file stays, no stray temporary
        tmp.unlink(missing_ok=True)
        raise


def _paths(stem: str | os.PathLike[str]) -> tuple[Path, Path]:
    stem = Path(stem)
    if stem.suffix in (".csv", ".json"):
        raise ValueError(f"{stem}: pass the stem NAME, not a file name (NAME.csv and NAME.json "
                         "are written)")
    # not with_suffix: a stem like "run_0.5s" keeps its dot
    return stem.parent / f"{stem.name}.csv", stem.parent / f"{stem.name}.json"


def _check_extra_names(extra: Sequence[str], base: Sequence[str], source: Path) -> tuple[str, ...]:
    names = tuple(extra)
    seen = set(base)
    for name in names:
        if not isinstance(name, str) or not name or name != name.strip() \
                or any(c in name for c in ',"\r\n'):
            raise RunLogError(source, "columns", f"bad extra column name {name!r} (non-empty, no "
                              "commas, quotes, newlines or surrounding spaces)", column=str(name))
        if name in seen:
            raise RunLogError(source, "columns", f"duplicate column {name!r}", column=name)
        seen.add(name)
    return names


# ------------------------------------------------------------------------------------- rows


def _first_problem(values: np.ndarray, columns: Sequence[str],
                   t_before: float | None = None) -> tuple[int, str, str] | None:
    """The earliest rule a block of rows breaks: ``(row index, column, reason)`` or None.

    ``values`` is ``(n, len(columns))`` with NaN for an empty field. ``t_before`` is the time of
    the row just before the block (the writer checks one row against the last one).
    """
    n = values.shape[0]
    if n == 0:
        return None
    index = {name: j for j, name in enumerate(columns)}
    found: list[tuple[int, int, str, str]] = []  # (row, check order, column, reason)

    def first(mask: np.ndarray) -> int | None:
        hits = np.flatnonzero(mask)
        return int(hits[0]) if hits.size else None

    for order, name in enumerate(columns):
        column = values[:, order]
        if name in REQUIRED_COLUMNS:
            i = first(np.isnan(column))
            if i is not None:
                found.append((i, order, name,
                              "empty field (t, q, dq and f are needed in every row)"))
        i = first(np.isinf(column))
        if i is not None:
            found.append((i, order, name, f"{float(column[i])!r} is not finite"))
        if name in TENSION_COLUMNS:
            i = first(column < 0.0)
            if i is not None:
                found.append((i, order, name,
                              f"negative tension {float(column[i])!r} N (a tension is >= 0)"))
    for a, b in PAIRED_COLUMNS:
        if a in index and b in index:
            empty_a, empty_b = np.isnan(values[:, index[a]]), np.isnan(values[:, index[b]])
            i = first(empty_a != empty_b)
            if i is not None:
                gone, there = (a, b) if empty_a[i] else (b, a)
                found.append((i, index[gone], gone,
                              f"{gone} is empty but {there} is not "
                              f"({a}, {b} are both given or both empty)"))
    t = values[:, index["t"]]
    with np.errstate(invalid="ignore"):
        i = first(t < 0.0)
        if i is not None:
            found.append((i, 0, "t",
                          f"negative time {float(t[i])!r} s (t counts from the run's start)"))
        previous = np.concatenate(([-np.inf if t_before is None else t_before], t[:-1]))
        # an empty or infinite t is reported above; here only finite, out-of-order pairs
        i = first(~(t > previous) & np.isfinite(t) & ~np.isnan(previous))
        if i is not None:
            reason = (f"t={float(t[i])!r} is not greater than the previous row's "
                      f"t={float(previous[i])!r} (time must strictly increase)")
            found.append((i, 0, "t", reason))
    if not found:
        return None
    row, _, name, reason = min(found)
    return row, name, reason


class _RowRules:
    """``_first_problem``'s rules for a single row, as plain Python on its list of floats: a
    row it accepts is one ``_first_problem`` finds nothing in (``tests/test_runlog.py``)."""

    def __init__(self, columns: Sequence[str]) -> None:
        index = {name: j for j, name in enumerate(columns)}
        self.t = index["t"]
        self.required = [j for j, name in enumerate(columns) if name in REQUIRED_COLUMNS]
        self.tensions = [j for j, name in enumerate(columns) if name in TENSION_COLUMNS]
        self.pairs = [(index[a], index[b]) for a, b in PAIRED_COLUMNS
                      if a in index and b in index]

    def accepts(self, row: list[float], t_before: float | None) -> bool:
        if any(map(math.isinf, row)):
            return False
        for j in self.required:
            if row[j] != row[j]:  # NaN: an empty field
                return False
        for j in self.tensions:
            if row[j] < 0.0:
                return False
        for a, b in self.pairs:
            if (row[a] != row[a]) != (row[b] != row[b]):
                return False
        t = row[self.t]
        return t >= 0.0 and (t_before is None or t > t_before)


def _repr_rows(values: np.ndarray) -> str:
    """CSV text of a block of rows, NaN as an empty field, each number as its ``repr``: the
    definition :func:`_format_rows` must meet byte for byte (and its fallback)."""
    if values.shape[0] == 0:
        return ""
    line = ",".join(["%r"] * values.shape[1]) + "\n"
    # tolist() gives Python floats, whose repr is the shortest exact round-trip text
    text = "".join([line % tuple(row) for row in values.tolist()])
    # column 0 (t) is never NaN, so every NaN follows a comma; the lookahead lets runs of them match
    return re.sub(r",nan(?=[,\n])", ",", text)


# msgspec's JSON encoder writes a float64 with Ryu: the same shortest round-trip digits as
# repr (the closest to the value among the shortest), several times faster, in another layout
# that one compiled pass turns into repr's (app/records/repr_text.py); _fast_ok checks the
# result against repr once per process on hostile values.


def _fast_rows(values: np.ndarray) -> str:
    import msgspec

    from app.records.repr_text import rows_text

    return rows_text(msgspec.json.encode(values.tolist())).decode("ascii")


def _probe_values() -> np.ndarray:
    """Values whose text is easy to get wrong: every layout boundary of repr, its neighbours,
    subnormals, the extremes, negative zero, NaN; one row each, after a valid t."""
    edges = [0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 1.7976931348623157e308,
             -1.7976931348623157e308, 1e-5, 1e-4, 1.5e-5, 9.999999999999999e-05, 1e-6, 1e-7,
             1.2345e-7, 1e-10, 1e-100, 1e16, 1e15, 9999999999999998.0, 1.2345678901234568e16,
             1e22, 1e100, 10.00001, 100.0000123, 0.1, 0.30000000000000004, 1.0, 123.0,
             2.0 ** 53, 2.0 ** 53 + 2, 1 / 3, np.nan]
    probe = np.array(edges + [-v for v in edges[7:-1]] + [np.nextafter(v, np.inf)
                      for v in edges[7:-1]] + [np.nextafter(v, -np.inf) for v in edges[7:-1]])
    return np.column_stack([np.arange(probe.size, dtype=float), probe, probe[::-1]])


def _fast_ok() -> bool:
    try:
        probe = _probe_values()
        return _fast_rows(probe) == _repr_rows(probe)
    except Exception:  # msgspec missing or changed: repr, slower but the definition
        return False


_FAST_OK: bool | None = None  # decided on first use


def _format_rows(values: np.ndarray) -> str:
    """CSV text of a block of rows, NaN as an empty field, each number as its ``repr``
    (byte for byte :func:`_repr_rows`, faster). ``values`` holds no infinity (the checks
    before writing refuse it) and column 0 no NaN."""
    global _FAST_OK
    if values.shape[0] == 0:
        return ""
    if _FAST_OK is None:
        _FAST_OK = _fast_ok()
    return _fast_rows(values) if _FAST_OK else _repr_rows(values)


# ----------------------------------------------------------------------------------- writer


class _Sink:
    """Rows waiting to be written, the file they go to, and the log's ending; shared with the
    writer's thread, which alone touches the disk once the header is written.

    Two locks: ``lock`` guards the list of rows only (a row's append takes it for a moment),
    ``write_lock`` the file (held while rows are written). The file only ever ends at a row
    boundary: a write the disk refuses part-way (full, a file-size limit) is truncated back to
    the last whole row, and the log stops there (``error``): later rows are not written, and
    the writer's thread goes on to close the log and say in its sidecar why it was cut short."""

    def __init__(self, csv_path: Path, json_path: Path, sidecar: dict[str, Any], *,
                 fsync: bool) -> None:
        self.handle: io.FileIO | None = None  # (until ``open``)
        self.fsync = fsync
        self.csv_path, self.json_path, self.sidecar = csv_path, json_path, sidecar
        self.lock = threading.Lock()
        self.write_lock = threading.Lock()
        self.pending: list[str] = []
        self.size = 0  # bytes on disk, at a row boundary
        self.lines = 0  # lines on disk (the header's included)
        self.error: OSError | None = None  # the write the disk refused; nothing written after
        self.ending: dict[str, Any] | None = None  # close()'s keys, once it was called
        self.closing_error: OSError | None = None  # closing failed (the sidecar's rewrite)
        self.closed = threading.Event()  # the file and the sidecar are final

    def open(self, text: str, header: str, overwrite: bool) -> None:
        """Create the files: the sidecar ``text``, then the CSV's ``header``; where either
        cannot be written, neither file is left, and the error is raised."""
        if not overwrite:
            for path in (self.csv_path, self.json_path):
                if path.exists():
                    raise FileExistsError(f"{path}: exists (pass overwrite=True to replace it)")
        handle = open(self.csv_path, "wb" if overwrite else "xb", buffering=0)
        try:
            _write_atomic(self.json_path, text)
            with self.write_lock:
                self.handle = handle
                self._write([header])
            if self.error is not None:
                raise self.error
        except BaseException:  # no run log without its header and sidecar: neither is left
            handle.close()
            self.csv_path.unlink(missing_ok=True)
            self.json_path.unlink(missing_ok=True)
            raise

    def flush(self, *, wait: bool = True) -> bool:
        """Write the waiting rows; False (nothing done) where ``wait`` is False and a write is
        under way on another thread. A refused write is kept in ``error``, never raised."""
        if not self.write_lock.acquire(blocking=wait):
            return False
        try:
            with self.lock:
                rows, self.pending = self.pending, []
            if (rows and self.handle is not None and not self.handle.closed
                    and self.error is None):
                self._write(rows)
        finally:
            self.write_lock.release()
        return True

    def _write(self, rows: list[str]) -> None:
        view = memoryview("".join(rows).encode("utf-8"))  # whole lines only
        try:
            while view:  # a raw write may be partial
                view = view[self.handle.write(view):]
            if self.fsync:
                os.fsync(self.handle.fileno())
        except OSError as error:
            self.error = error
            try:  # back to the last whole row: the reader reads what was written
                os.ftruncate(self.handle.fileno(), self.size)
                self.handle.seek(self.size)
            except OSError:  # (the bytes past it are then a partial row the reader names)
                pass
            return
        self.size = self.handle.tell()
        self.lines += len(rows)

    def finish(self) -> None:
        """The last rows, the file closed, the sidecar rewritten with ``ending`` (and, for a log
        the disk cut short, how many rows it kept and why): on the writer's thread."""
        try:
            if self.handle is None:  # never opened (``error`` says why): nothing to finish
                return
            self.flush()
            with self.write_lock:
                self.handle.close()
            ending = dict(self.ending or {})
            if self.error is not None:
                ending["rows"] = max(self.lines - 1, 0)
                why = self.error.strerror or str(self.error)
                ending["cut_short"] = (f"the disk refused a write after row {ending['rows']} "
                                       f"({type(self.error).__name__}: {why}); the rows after "
                                       "it are not recorded")
            if ending:
                self.sidecar.update(ending)
                _rewrite_sidecar(self.json_path, _sidecar_text(self.sidecar, self.json_path))
        except OSError as error:
            self.closing_error = error
        finally:
            self.closed.set()


def _writer(sink_ref: "weakref.ref[_Sink]", stop: threading.Event, period: float,
            opening: tuple | None) -> None:
    # holds the sink only weakly, so a writer dropped without close() can still be collected
    if opening is not None:  # (``background``: the files are this thread's to create)
        sink = sink_ref()
        try:
            sink.open(*opening)
        except OSError as error:
            sink.error = error
        del sink
    while not stop.wait(period):
        sink = sink_ref()
        if sink is None:
            return
        sink.flush()
        del sink
    sink = sink_ref()
    if sink is not None:
        sink.finish()


def _rewrite_sidecar(path: Path, text: str) -> None:
    """The sidecar rewritten atomically; where the disk has no room for the new file, in
    place (the old one's blocks are kept; a crash mid-write could then leave it partial)."""
    try:
        _write_atomic(path, text)
    except OSError as error:
        if error.errno not in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT):
            raise
        with open(path, "r+", encoding="utf-8", newline="\n") as handle:
            handle.write(text)
            handle.truncate()
            handle.flush()
            os.fsync(handle.fileno())


class RunLogWriter:
    """Record a run row by row into ``stem.csv`` + ``stem.json`` (a context manager).

    The sidecar (``"format": "tdcr-run/1"`` plus the caller's keys, which must declare ``robot``,
    ``gravity`` and ``friction``) and the CSV header are on disk when the constructor returns;
    if either cannot be written, neither file is left. ``background=True`` (a control loop):
    the constructor only validates, and the writer's thread creates the files; should that
    fail, ``write_row`` raises its error.

    ``write_row`` never touches the disk: a thread of the writer's own hands every row to the
    operating system within ``flush_interval`` seconds of wall time (default 1 s), and at once
    on :meth:`flush` and :meth:`close`. So a control loop that records never waits for the
    disk, and if the process dies (exception, ``kill -9``) no data already recorded is lost
    except at most the last ``flush_interval`` of rows. The file ends at a row boundary, also
    when the disk fills: the log then stops at the last whole row, ``write_row`` raises, and the
    sidecar says the log was cut short and why (``RecordedRun.cut_short``). Surviving an OS
    crash or power loss needs ``fsync=True`` (an ``fsync`` per flush).

    An existing ``stem.csv`` / ``stem.json`` is never overwritten unless ``overwrite=True``: a rig
    recording cannot be made again.
    """

    def __init__(self, stem: str | os.PathLike[str], sidecar: Mapping[str, Any],
                 extra_columns: Sequence[str] = (), *, flush_interval: float = FLUSH_INTERVAL,
                 fsync: bool = False, overwrite: bool = False, background: bool = False) -> None:
        self.csv_path, self.json_path = _paths(stem)
        if not (0.0 < flush_interval <= FLUSH_INTERVAL):
            raise ValueError(f"flush_interval must be in (0, {FLUSH_INTERVAL}] s, "
                             f"got {flush_interval!r}")
        self.columns: tuple[str, ...] = BASE_COLUMNS + _check_extra_names(
            extra_columns, BASE_COLUMNS, self.csv_path)
        self.extra_columns = self.columns[len(BASE_COLUMNS):]
        text = _sidecar_text(sidecar, self.json_path)  # validate before anything touches the disk
        sink = _Sink(self.csv_path, self.json_path, dict(sidecar), fsync=fsync)
        opening = (text, ",".join(self.columns) + "\n", overwrite)
        if not background:
            sink.open(*opening)
        self.flush_interval = flush_interval
        self.rows_written = 0
        self._t_last: float | None = None
        self._rules = _RowRules(self.columns)
        self._sink = sink
        self._stop = threading.Event()
        # wake twice per interval so no row waits longer than the interval
        self._thread = threading.Thread(
            target=_writer, args=(weakref.ref(self._sink), self._stop, flush_interval / 2,
                                  opening if background else None),
            name=f"runlog-writer {self.csv_path.name}", daemon=True)
        self._thread.start()

    def write_row(self, t: float, q: ArrayLike, dq: ArrayLike, tensions: ArrayLike,
                  tip: ArrayLike | None, tip_desired: ArrayLike | None, command: ArrayLike | None,
                  extras: ArrayLike = ()) -> None:
        """Append one control cycle. ``tip`` / ``tip_desired`` / ``command`` may be None or hold
        NaN (written as empty fields); ``extras`` follow ``extra_columns``.

        Raises :class:`RunLogError` (a ValueError) naming the row and column for a row the reader
        would reject; the refused row is not written. Raises OSError once the disk refused a
        write (the log ends at the row before it) or ``PENDING_LIMIT`` rows wait for it.
        """
        sink = self._sink
        if sink.ending is not None:
            raise ValueError(f"{self.csv_path}: writer is closed")
        if sink.error is not None:
            what = ("the disk refused a write, the log ends at its last whole row"
                    if sink.handle is not None else "the log could not be created")
            raise OSError(sink.error.errno, f"{self.csv_path}: {what} "
                          f"({sink.error.strerror or sink.error})")
        row_number = self.rows_written + 1
        parts = [_vector(t, 1, "t", self.csv_path, row_number),
                 _vector(q, 2, "q", self.csv_path, row_number),
                 _vector(dq, 2, "dq", self.csv_path, row_number),
                 _vector(tensions, 4, "tensions", self.csv_path, row_number),
                 _vector(tip, 2, "tip", self.csv_path, row_number),
                 _vector(tip_desired, 2, "tip_desired", self.csv_path, row_number),
                 _vector(command, 4, "command", self.csv_path, row_number),
                 _vector(extras, len(self.extra_columns), "extras", self.csv_path, row_number)]
        values = np.concatenate(parts)[None, :]
        # the rules for one row, in Python (at 1 kHz the block check costs ~250 us a row); the
        # block check names what a refused row breaks
        problem = (None if self._rules.accepts(values[0].tolist(), self._t_last)
                   else _first_problem(values, self.columns, self._t_last))
        if problem is not None:
            _, name, reason = problem
            raise RunLogError(self.csv_path, f"row {row_number}, column {name}", reason,
                              row=row_number, column=name)
        line = _format_rows(values)
        with sink.lock:
            sink.pending.append(line)
            waiting = len(sink.pending)
        self._t_last = float(values[0, 0])
        self.rows_written = row_number
        if waiting > PENDING_LIMIT:
            raise OSError(errno.EIO, f"{self.csv_path}: the writer is {waiting} rows behind "
                          "(the disk does not keep up)")

    def flush(self) -> None:
        """Hand every row written so far to the operating system now (after the header: with
        ``background``, the files may not be there yet)."""
        self._sink.flush()

    def close(self, *, wait: bool = True, **ending: Any) -> None:
        """Stop taking rows, then flush, close and rewrite the sidecar with the keys given (why
        the run ended, say) on the writer's thread; idempotent. A key the sidecar has already
        (the declared model, say) is refused, before anything is closed. ``wait=False`` returns
        at once (a control loop: ``done`` says when it is over, ``close_error`` how it went);
        ``wait=True`` waits, and raises the OSError closing met."""
        sink = getattr(self, "_sink", None)
        if sink is None:
            return
        if sink.ending is None:
            taken = sorted(set(ending) & (set(sink.sidecar) | {"format"}))
            if taken:
                raise ValueError(f"{self.json_path}: the sidecar has {', '.join(taken)} "
                                 "already; closing adds keys, it does not change them")
            sink.ending = ending
            self._stop.set()
        if wait:
            sink.closed.wait()
            if sink.closing_error is not None:
                raise sink.closing_error

    def wait_closed(self, timeout: float | None = None) -> bool:
        """Wait for a ``close(wait=False)`` to be over; whether it is."""
        return self._sink.closed.wait(timeout)

    @property
    def done(self) -> bool:
        """The log is closed and its sidecar final."""
        return self._sink.closed.is_set()

    @property
    def close_error(self) -> OSError | None:
        """What closing met (None: the sidecar is written), once ``done``."""
        return self._sink.closing_error

    @property
    def cut_short(self) -> str | None:
        """Why the disk ended this log early, or None."""
        return self._sink.sidecar.get("cut_short") if self.done else (
            None if self._sink.error is None else str(self._sink.error))

    @property
    def closed(self) -> bool:
        return self._sink.ending is not None

    def __enter__(self) -> "RunLogWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        # a writer dropped without close() still keeps its rows, as a plain file object would
        try:
            self.close()
        except Exception:
            pass


def _vector(value: ArrayLike | None, size: int, name: str, source: Path, row: int) -> np.ndarray:
    if value is None:
        if name in ("tip", "tip_desired", "command"):
            return np.full(size, np.nan)
        raise RunLogError(source, f"row {row}, {name}", "must be given (not None)", row=row)
    try:
        array = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise RunLogError(source, f"row {row}, {name}", f"not numeric ({exc})", row=row) from None
    if array.size != size:
        raise RunLogError(source, f"row {row}, {name}", f"expected {size} values, got {array.size}",
                          row=row)
    return array


def write_run(stem: str | os.PathLike[str], sidecar: Mapping[str, Any],
              columns: Mapping[str, ArrayLike], *, overwrite: bool = True) -> tuple[Path, Path]:
    """Write a whole run from 1-D arrays, one per column; returns ``(csv_path, json_path)``.

    ``columns`` must hold ``t .. yd``; ``u1 .. u4`` all four or none (none: written empty);
    any other key is an extra column, written after ``u4`` in the mapping's order. NaN in
    ``x, y, xd, yd, u*`` and extras becomes an empty field. Same rules as :class:`RunLogWriter`;
    nothing is written if any row breaks them. The CSV appears atomically (temporary file, then
    rename). Unlike the writer, replaces an existing run unless ``overwrite=False`` (these arrays
    can be written again; a live recording cannot).
    """
    csv_path, json_path = _paths(stem)
    missing = [name for name in MIN_COLUMNS if name not in columns]
    if missing:
        raise RunLogError(csv_path, f"column {missing[0]}", "missing from columns (t .. yd are "
                          "required)", column=missing[0])
    given = [name for name in COMMAND_COLUMNS if name in columns]
    if given and len(given) != len(COMMAND_COLUMNS):
        absent = next(name for name in COMMAND_COLUMNS if name not in columns)
        raise RunLogError(csv_path, f"column {absent}", "missing: give all of u1..u4 or none",
                          column=absent)
    extras = _check_extra_names([k for k in columns if k not in BASE_COLUMNS], BASE_COLUMNS,
                                csv_path)
    arrays: list[np.ndarray] = []
    n = None
    for name in BASE_COLUMNS + extras:
        if name in COMMAND_COLUMNS and not given:
            arrays.append(np.full(0 if n is None else n, np.nan))
            continue
        try:
            array = np.asarray(columns[name], dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise RunLogError(csv_path, f"column {name}", f"not numeric ({exc})",
                              column=name) from None
        if array.ndim != 1:
            raise RunLogError(csv_path, f"column {name}", f"expected a 1-D array, got shape "
                              f"{array.shape}", column=name)
        if n is None:
            n = array.size
        elif array.size != n:
            raise RunLogError(csv_path, f"column {name}", f"has {array.size} rows, t has {n}",
                              column=name)
        arrays.append(array)
    values = np.column_stack(arrays) if n else np.empty((0, len(arrays)))
    names = BASE_COLUMNS + extras
    problem = _first_problem(values, names)
    if problem is not None:
        i, name, reason = problem
        raise RunLogError(csv_path, f"row {i + 1}, column {name}", reason, row=i + 1, column=name)
    text = _sidecar_text(sidecar, json_path)
    if not overwrite:
        for path in (csv_path, json_path):
            if path.exists():
                raise FileExistsError(f"{path}: exists (pass overwrite=True to replace it)")
    _write_atomic(json_path, text)
    _write_atomic(csv_path, ",".join(names) + "\n" + _format_rows(values))
    return csv_path, json_path


# ----------------------------------------------------------------------------------- reader


@dataclass(frozen=True, eq=False)  # eq on arrays is ambiguous; runs compare by identity
class RecordedRun:
    """A validated ``tdcr-run/1`` run. Arrays are read-only; NaN marks an empty field."""

    path: Path  # the CSV file
    t: np.ndarray  # (n,) s
    q: np.ndarray  # (n, 2) m
    dq: np.ndarray  # (n, 2) m/s
    tensions: np.ndarray  # (n, 4) N, measured
    tip: np.ndarray  # (n, 2) m, NaN where the tracker gave no sample
    tip_desired: np.ndarray  # (n, 2) m, NaN where none
    command: np.ndarray  # (n, 4) N, NaN where empty or the file has no u columns
    extras: dict[str, np.ndarray] = field(default_factory=dict)  # further columns, (n,) each
    sidecar: dict[str, Any] = field(default_factory=dict)
    columns: tuple[str, ...] = ()  # the header as read

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def cut_short(self) -> str | None:
        """Why this log may be missing rows at its end, or None: fewer rows than its sidecar's
        ``rows``, or a recorder's sidecar without ``rows`` (the log was never closed: the
        process was killed, or lost power, while the run was on)."""
        written = self.sidecar.get("rows")
        why = self.sidecar.get("cut_short")
        if isinstance(why, str):  # the recorder stopped it early, and said why
            return f"{self.path.name} is cut short: {why[:300]}"
        if isinstance(written, int) and not isinstance(written, bool):
            if len(self) < written:
                return (f"{self.path.name} is cut short: {len(self)} of the {written} rows its "
                        "sidecar says were written")
            return None
        if "started" in self.sidecar:  # a recorder's sidecar gets rows when the log closes
            return (f"{self.path.name} was never closed (its sidecar has no 'rows': the process "
                    f"ended during the run, e.g. killed): {len(self)} rows, the last at t = "
                    f"{self.t[-1]:.2f} s; the run's end is missing")
        return None

    @cached_property
    def robot(self) -> Robot:
        """The run's declared model as a :class:`Robot` (``Robot``'s default :class:`Limits`: a run
        log declares no limits)."""
        spec = self.sidecar["robot"]
        friction = self.sidecar["friction"]
        return Robot(
            name=self.sidecar.get("name", self.path.stem),
            **{key: float(spec[key]) for key in ROBOT_KEYS},
            gravity=np.array(self.sidecar["gravity"], dtype=np.float64),
            friction=None if friction is None else DahlCapstan(
                mu=float(friction["mu"]), sigma=float(friction["sigma"]),
                alpha=float(friction["alpha"]), model=friction["model"]),
            effects=ModelEffects(**self.sidecar.get("model_effects", {})),
            source=str(self.path.with_suffix(".json")))

    @cached_property
    def header(self) -> RunHeader:
        """How the run was set up (``app.records.header``); :class:`HeaderError` where the
        sidecar does not say (a log of somebody else's, or one written before the header
        lacking what its writer did not record)."""
        return read_header(self.sidecar, self.path.with_suffix(".json"))

    @property
    def rate(self) -> float:
        """Control rate in Hz: the median of 1/dt over the run."""
        return float(np.median(1.0 / np.diff(self.t)))


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not valid JSON (a number must be finite)")


def _read_sidecar(json_path: Path) -> dict[str, Any]:
    if not json_path.is_file():
        raise RunLogError(json_path, "", "missing sidecar (every NAME.csv needs NAME.json "
                          "beside it)")
    try:
        text = json_path.read_text(encoding="utf-8")
        data = json.loads(text, parse_constant=_reject_constant)
    except UnicodeDecodeError as exc:
        raise RunLogError(json_path, "", f"not UTF-8 text ({exc})") from None
    except ValueError as exc:
        raise RunLogError(json_path, "", f"not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise RunLogError(json_path, "", f"expected a JSON object, got {_kind(data)}")
    validate_sidecar(data, json_path)
    return data


def _check_header(header: list[str], csv_path: Path) -> tuple[str, ...]:
    for j, expected in enumerate(MIN_COLUMNS):
        if j >= len(header):
            raise RunLogError(csv_path, "header", f"stops after {header[-1]!r}: the columns "
                              f"{', '.join(MIN_COLUMNS)} are required, {expected!r} is missing",
                              column=expected)
        if header[j] != expected:
            raise RunLogError(csv_path, "header", f"column {j + 1} is {header[j]!r}, expected "
                              f"{expected!r}", column=expected)
    if len(header) > len(MIN_COLUMNS):
        for j, expected in enumerate(COMMAND_COLUMNS, start=len(MIN_COLUMNS)):
            got = header[j] if j < len(header) else None
            if got != expected:
                shown = "missing" if got is None else f"is {got!r}"
                raise RunLogError(csv_path, "header", f"column {j + 1} {shown}, expected "
                                  f"{expected!r} (after yd a file stops or continues with u1..u4)",
                                  column=expected)
    return tuple(header[:len(BASE_COLUMNS)]) + _check_extra_names(
        header[len(BASE_COLUMNS):], BASE_COLUMNS, csv_path)


def _where(row: int, column: str | None = None) -> str:
    # data row r is line r + 1 of the file (line 1 is the header)
    return f"row {row} (line {row + 1})" + ("" if column is None else f", column {column}")


def _parse_column(cells: list[str], name: str, csv_path: Path, first_row: int) -> np.ndarray:
    """Parse one column's fields: a decimal number or empty (NaN); anything else is an error."""
    joined = "\n".join(cells) + "\n" if cells else ""
    # one regex over the whole column; the count catches a quoted field hiding a newline
    if joined.count("\n") != len(cells) or _COLUMN_TEXT.fullmatch(joined) is None:
        for i, cell in enumerate(cells):  # slow path only to name the bad field
            if _FIELD_TEXT.fullmatch(cell) is None:
                hint = " (a missing value is an empty field)" if cell.strip().lower() in (
                    "nan", "inf", "-inf", "+inf", "infinity", "-infinity", "na", "none", "null") \
                    else ""
                raise RunLogError(csv_path, _where(first_row + i, name),
                                  f"{cell!r} is not a number{hint}", row=first_row + i, column=name)
    return np.fromiter(map(float, [cell or "nan" for cell in cells]), np.float64, len(cells))


def read_run(csv_path: str | os.PathLike[str], *, min_rows: int = 10) -> RecordedRun:
    """Read and validate ``NAME.csv`` and its sidecar ``NAME.json``.

    Raises :class:`RunLogError` naming the file, the row or key, and the reason for anything that
    breaks ``tdcr-run/1``; nothing is guessed or repaired. ``min_rows`` (>= 2, so a rate exists)
    is the shortest run accepted.
    """
    if min_rows < 2:
        raise ValueError(f"min_rows must be at least 2, got {min_rows}")
    csv_path = Path(csv_path)
    if csv_path.suffix != ".csv":
        raise RunLogError(csv_path, "", "expected a NAME.csv file")
    if not csv_path.is_file():
        raise RunLogError(csv_path, "", "no such file")
    sidecar = _read_sidecar(csv_path.with_suffix(".json"))
    try:
        # utf-8-sig: a byte-order mark (spreadsheet export) is an encoding detail, not data
        text = csv_path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise RunLogError(csv_path, "", f"not UTF-8 text ({exc})") from None
    try:
        lines = list(csv.reader(io.StringIO(text, newline=""), strict=True))
    except csv.Error as exc:
        raise RunLogError(csv_path, "", f"not valid CSV ({exc})") from None
    while lines and not lines[-1]:  # blank lines at the very end carry nothing
        lines.pop()
    if not lines:
        raise RunLogError(csv_path, "header", "header row missing (the file is empty)")
    header, rows = lines[0], lines[1:]
    if not header:
        raise RunLogError(csv_path, "header", "header row missing (line 1 is blank)")
    if header and _FIELD_TEXT.fullmatch(header[0].strip()) and header[0].strip():
        raise RunLogError(csv_path, "header", f"header row missing (line 1 starts with the number "
                          f"{header[0]!r})")
    columns = _check_header(header, csv_path)
    width = len(columns)
    for i, row in enumerate(rows):
        if len(row) != width:
            got = "a blank line" if not row else f"{len(row)} fields"
            raise RunLogError(csv_path, _where(i + 1), f"{got}, expected {width} (one per column "
                              "of the header)", row=i + 1)
    n = len(rows)
    values = np.empty((n, width))
    for j, name in enumerate(columns):
        values[:, j] = _parse_column([row[j] for row in rows], name, csv_path, 1)
    problem = _first_problem(values, columns)
    if problem is not None:
        i, name, reason = problem
        raise RunLogError(csv_path, _where(i + 1, name), reason, row=i + 1, column=name)
    if n < min_rows:
        raise RunLogError(csv_path, "rows", f"only {n} data rows, fewer than min_rows={min_rows}")
    values.setflags(write=False)

    def block(names: Sequence[str]) -> np.ndarray:
        if all(name in columns for name in names):
            out = values[:, [columns.index(name) for name in names]]
        else:  # a file that stops after yd: commands unknown
            out = np.full((n, len(names)), np.nan)
        out.setflags(write=False)
        return out

    extras = {}
    for name in columns[len(BASE_COLUMNS):]:
        extras[name] = values[:, columns.index(name)].copy()
        extras[name].setflags(write=False)
    t = values[:, 0].copy()
    t.setflags(write=False)
    return RecordedRun(path=csv_path, t=t, q=block(("q1", "q2")), dq=block(("dq1", "dq2")),
                       tensions=block(("f1", "f2", "f3", "f4")), tip=block(("x", "y")),
                       tip_desired=block(("xd", "yd")), command=block(COMMAND_COLUMNS),
                       extras=extras, sidecar=sidecar, columns=columns)
