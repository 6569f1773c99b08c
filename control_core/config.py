"""Validated reading of the TOML parameter files under ``assets/``.

Every file is read against a schema: each key has a dimension (see :mod:`control_core.units`),
a range, and is either required or has a documented default. Unknown keys, missing keys, values
of the wrong unit or out of range all raise :class:`ConfigError`, whose message names the file and
the dotted key. Nothing is guessed.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from .units import UnitError, to_si

_REQUIRED = object()

ASSETS_ENV = "TDCR_ASSETS"


class ConfigError(ValueError):
    """A parameter file that breaks its schema. ``str()`` names the file and the key."""

    def __init__(self, source: str, key: str, reason: str) -> None:
        super().__init__(f"{source}: {key}: {reason}")
        self.source, self.key, self.reason = source, key, reason


@dataclass(frozen=True)
class Field:
    """One key of a section: its dimension, allowed range and default.

    ``kind`` is ``"quantity"`` (a number or ``"number unit"`` string), ``"vector"`` (a list of
    ``length`` quantities; a scalar is broadcast), ``"int"``, ``"str"`` or ``"bool"``.
    Bounds apply to every element; ``lo_open``/``hi_open`` make them strict.
    """

    dimension: str = "dimensionless"
    kind: str = "quantity"
    default: Any = _REQUIRED
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False
    length: int | None = None
    choices: tuple[str, ...] | None = None
    allow_inf: bool = False  # TOML's inf is accepted (e.g. "no bound")
    doc: str = ""

    @property
    def required(self) -> bool:
        return self.default is _REQUIRED


def positive(dimension: str, **kw: Any) -> Field:
    """A strictly positive quantity."""
    return Field(dimension, lo=0.0, lo_open=True, **kw)


def assets_dir() -> Path:
    """The assets folder: ``$TDCR_ASSETS`` if set, else ``assets/`` beside the packages."""
    env = os.environ.get(ASSETS_ENV)
    if env:
        return Path(env)
    return Path(__file__).resolve().parent.parent / "assets"


def resolve(name_or_path: str | os.PathLike[str], folder: str) -> Path:
    """A bundled set name (``"experiment"``) or a path to a TOML file."""
    text = os.fspath(name_or_path)
    path = Path(text)
    if path.suffix == ".toml" or path.exists():
        if path.is_dir():
            raise FileNotFoundError(f"parameter file {path} is a directory, not a TOML file")
        if not path.is_file():
            raise FileNotFoundError(f"parameter file {path} does not exist")
        return path
    bundled = assets_dir() / folder / f"{text}.toml"
    if not bundled.is_file():
        known = sorted(p.stem for p in (assets_dir() / folder).glob("*.toml"))
        kind = {"trajectories": "trajectory"}.get(folder, folder.rstrip("s"))
        raise FileNotFoundError(
            f"no {kind} set named {text!r} (bundled: {', '.join(known) or 'none'}); "
            "pass a path to a .toml file for your own")
    return bundled


def bundled_name(name_or_path: str | os.PathLike[str], folder: str) -> str | None:
    """The bundled set that ``name_or_path`` stands for (its name, or a path into
    ``assets/FOLDER``), or None: a file of one's own, or nothing that resolves."""
    try:
        path = resolve(name_or_path, folder)
    except FileNotFoundError:
        return None
    return path.stem if path.resolve().parent == (assets_dir() / folder).resolve() else None


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file; a syntax error becomes a :class:`ConfigError` naming the file."""
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(path), "<file>", f"not valid TOML ({exc})") from None


def read_section(data: Mapping[str, Any], schema: Mapping[str, Field], *, source: str,
                 section: str) -> dict[str, Any]:
    """Validate one table against its schema and return its values in SI units."""
    if not isinstance(data, Mapping):
        raise ConfigError(source, section, f"expected a table, got {type(data).__name__}")
    unknown = sorted(set(data) - set(schema))
    if unknown:
        raise ConfigError(source, f"{section}.{unknown[0]}",
                          f"unknown key (known keys: {', '.join(sorted(schema))})")
    values: dict[str, Any] = {}
    for key, field in schema.items():
        dotted = f"{section}.{key}" if section else key
        if key not in data:
            if field.required:
                raise ConfigError(source, dotted, "missing required key"
                                  + (f" ({field.doc})" if field.doc else ""))
            values[key] = field.default
            continue
        values[key] = _read_value(data[key], field, source=source, key=dotted)
    return values


def check_sections(data: Mapping[str, Any], allowed: Sequence[str], required: Sequence[str], *,
                   source: str, prefix: str = "") -> None:
    """Reject unknown, missing or non-table sections (``prefix`` for nested ones, e.g.
    ``"effects."``)."""
    if not isinstance(data, Mapping):
        raise ConfigError(source, prefix.rstrip(".") or "<file>",
                          f"expected a table, got {type(data).__name__}")
    for name, value in data.items():
        if name not in allowed:
            raise ConfigError(source, prefix + name,
                              f"unknown section (allowed: {', '.join(allowed)})")
        if not isinstance(value, Mapping):
            raise ConfigError(source, prefix + name,
                              f"expected a table, got {type(value).__name__}")
    for name in required:
        if name not in data:
            raise ConfigError(source, prefix + name, "missing required section")


def _read_value(raw: Any, field: Field, *, source: str, key: str) -> Any:
    try:
        if field.kind == "quantity":
            value = to_si(raw, field.dimension)
            if not (field.allow_inf and value == math.inf):
                _check_range(value, field)
            return value
        if field.kind == "vector":
            items = raw if isinstance(raw, list) else [raw] * (field.length or 1)
            if field.length is not None and len(items) != field.length:
                raise ValueError(f"expected {field.length} values, got {len(items)}")
            vector = tuple(to_si(item, field.dimension) for item in items)
            for value in vector:
                _check_range(value, field)
            return vector
        if field.kind == "int":
            if isinstance(raw, bool) or not isinstance(raw, int):
                raise ValueError(f"expected an integer, got {raw!r}")
            _check_range(raw, field)
            return raw
        if field.kind == "bool":
            if not isinstance(raw, bool):
                raise ValueError(f"expected true or false, got {raw!r}")
            return raw
        if field.kind == "str":
            if not isinstance(raw, str):
                raise ValueError(f"expected a string, got {raw!r}")
            if field.choices is not None and raw not in field.choices:
                raise ValueError(f"{raw!r} is not one of {', '.join(field.choices)}")
            return raw
        raise AssertionError(f"unknown field kind {field.kind}")
    except (UnitError, ValueError) as exc:
        raise ConfigError(source, key, str(exc)) from None


def _check_range(value: float, field: Field) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{value} is not finite")
    below = value <= field.lo if field.lo_open else value < field.lo
    above = value >= field.hi if field.hi_open else value > field.hi
    if below or above:
        left = "(" if field.lo_open else "["
        right = ")" if field.hi_open else "]"
        raise ValueError(f"{value:g} outside {left}{field.lo:g}, {field.hi:g}{right} "
                         f"(SI units: {field.dimension})")
