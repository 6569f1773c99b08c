"""Rig files (``assets/rigs/*.toml``): how a real arm is wired to the driver.

A rig file names the PLC symbols the driver reads and writes over ADS, the scale of every raw
value (encoder counts, load-cell units), the tracker and its registration to the base frame, and
the safety limits the driver enforces itself. The robot (geometry, masses, E I) still comes from a
robot file. Every key is checked as the other parameter files are (``control_core.config``).
"""

from __future__ import annotations

import ipaddress
import math
import os
from dataclasses import dataclass, field

import numpy as np

from control_core.config import (ConfigError, Field, check_sections, positive, read_section,
                                 read_toml, resolve)


@dataclass(frozen=True)
class AdsSettings:
    """Where the embedded controller is and which of its symbols the driver uses."""

    ams_net_id: str  # the PLC's AMS net id, e.g. "5.80.201.232.1.1"
    ams_port: int  # 851: the first TwinCAT 3 PLC runtime
    ip_address: str  # the PLC's IP address
    local_ams_net_id: str  # this host's AMS net id ("" : pyads' default); the PLC needs a route to it
    timeout: float  # s: an ADS call that takes longer fails (the link is down)
    setpoints: str  # ARRAY [1..4] OF LREAL, N, written: the tension of each tendon
    enable: str  # BOOL, written: the amplifiers may produce force
    heartbeat: str  # UDINT, written: +1 every cycle; the PLC's watchdog disables on a stall
    counts: str  # ARRAY [1..4] OF DINT, read: encoder counts of the four tendon drives
    forces: str  # ARRAY [1..4] OF LREAL, read: load-cell values, in the cells' raw unit
    status: str  # UDINT, read: 0 when the PLC is fine, else its fault code
    velocities: str  # ARRAY [1..4] OF LREAL, read, counts/s ("" : differenced encoder counts)
    fault_codes: dict[int, str] = field(default_factory=dict)  # status code -> what it means


@dataclass(frozen=True)
class Scaling:
    """Raw values to SI. Tendon i's length change is ``metres_per_count[i] (counts - zero)``;
    the sign says which way the drive counts (shortening a tendon is a negative q)."""

    metres_per_count: tuple[float, float, float, float]
    newtons_per_unit: tuple[float, float, float, float]
    force_offset: tuple[float, float, float, float]  # raw units at zero tension (the tare)
    force_floor: float  # N: a reading below -force_floor is a broken cell, not noise
    taut_tension: float  # N: a drive whose tendon carries this much follows the tendon
    force_noise: float | None  # N RMS of a load cell at rest (its data sheet); None: unstated


@dataclass(frozen=True)
class TrackerSettings:
    kind: str  # "polaris" (scikit-surgerynditracker) or "none"
    serial_port: str  # "" : let the library probe the ports
    rom_file: str  # the tool's .rom, relative to the rig file
    registration: np.ndarray  # 4x4 rigid transform, tracker frame -> base frame, metres
    tool_tip: np.ndarray  # m, the tip point in the tool's frame (a pivot calibration)
    marker_error_max: float  # m: a pose whose marker fit errs more (RMS) is no sample
    noise: float | None  # m RMS per axis of the tracked tip (its data sheet); None: unstated


@dataclass(frozen=True)
class Safety:
    tension_max: float  # N: a larger command is refused, whatever the controller says
    tension_ceiling: float  # N: a larger reading is an overloaded tendon or a broken cell
    hold_tension: float  # N: the least tension of each tendon while reset() holds the arm
    settle_time: float  # s: how long reset() holds before it reads the zero
    settle_speed: float  # m/s: at the end of the hold every drive must move slower
    zero_tolerance: float  # m: the held arm must read |q_i| below this (the zero still holds)
    straight_tolerance: float  # m: ... and its tracked tip be this close to the axis
    tracker_timeout: float  # s: no tracker sample for longer is a fault (the marker is lost)
    follow_tolerance: float  # N: a tendon's tension may lie this far outside its recent commands
    follow_time: float  # s: how far back "recent" goes (the force loop's lag, the PLC's slew)


@dataclass(frozen=True)
class RigSpec:
    name: str
    source: str  # where its values come from (the file's own words)
    path: str  # the file
    rate: float  # Hz, the control loop's rate on this rig
    ads: AdsSettings
    scaling: Scaling
    tracker: TrackerSettings
    safety: Safety


RIG_SCHEMA = {
    "name": Field(kind="str"),
    "source": Field(kind="str", default=""),
    "rate": positive("frequency", hi=1000.0, doc="the control loop's rate on this rig"),
}
ADS_SCHEMA = {
    "ams_net_id": Field(kind="str"),
    "ams_port": Field(kind="int", lo=1, hi=65535, default=851),
    "ip_address": Field(kind="str"),
    "local_ams_net_id": Field(kind="str", default=""),
    "timeout": Field("time", lo=1e-3, hi=10.0, default=0.05),
}
SYMBOL_SCHEMA = {
    "setpoints": Field(kind="str"),
    "enable": Field(kind="str"),
    "heartbeat": Field(kind="str"),
    "counts": Field(kind="str"),
    "forces": Field(kind="str"),
    "status": Field(kind="str"),
    "velocities": Field(kind="str", default=""),
}
SCALING_SCHEMA = {
    "metres_per_count": Field("length", kind="vector", length=4, lo=-1e-3, hi=1e-3),
    "newtons_per_unit": Field("force", kind="vector", length=4, lo=-1e6, hi=1e6),
    "force_offset": Field(kind="vector", length=4, lo=-1e9, hi=1e9, default=(0.0,) * 4),
    "force_floor": Field("force", lo=0.0, hi=100.0, default=1.0),
    "taut_tension": Field("force", lo=0.0, hi=50.0, default=0.2),
    "force_noise": Field("force", lo=0.0, hi=10.0, default=None,
                         doc="a load cell's RMS noise (the model health's band)"),
}
TRACKER_SCHEMA = {
    "kind": Field(kind="str", choices=("polaris", "none")),
    "serial_port": Field(kind="str", default=""),
    "rom_file": Field(kind="str", default=""),
    "tool_tip": Field("length", kind="vector", length=3, lo=-1.0, hi=1.0, default=(0.0,) * 3),
    "marker_error_max": positive("length", hi=0.01, default=1e-3,
                                 doc="the tracker's RMS error of the tool's marker fit"),
    "noise": Field("length", lo=0.0, hi=0.01, default=None,
                   doc="the tracked tip's RMS noise per axis (the model health's band)"),
}
REGISTRATION_SCHEMA = {
    "rotation": Field(kind="vector", length=9, lo=-1.0, hi=1.0),
    "translation": Field("length", kind="vector", length=3, lo=-10.0, hi=10.0),
}
SAFETY_SCHEMA = {
    "tension_max": positive("force", hi=500.0),
    "tension_ceiling": Field("force", lo=0.0, lo_open=True, hi=1000.0, default=None,
                             doc="default: 1.5 tension_max"),
    "hold_tension": Field("force", lo=0.0, hi=50.0, default=0.5),
    "settle_time": Field("time", lo=0.1, hi=5.0, default=3.0,
                         doc="the hold must be long enough to see the arm at rest"),
    "settle_speed": positive("velocity", hi=0.1, default=1e-3),
    "zero_tolerance": positive("length", hi=0.01, default=0.5e-3),
    "straight_tolerance": positive("length", hi=0.05, default=3e-3),
    "tracker_timeout": positive("time", hi=10.0, default=0.5),
    "follow_tolerance": positive("force", hi=50.0, default=1.0),
    "follow_time": Field("time", lo=0.02, hi=5.0, default=0.25,
                         doc="the force loop's settling plus the PLC's slew of the largest step"),
}


def load_rig(name_or_path: str | os.PathLike[str]) -> RigSpec:
    """A rig by bundled name (``assets/rigs/NAME.toml``) or a TOML path."""
    path = resolve(name_or_path, "rigs")
    source = str(path)
    data = read_toml(path)
    check_sections(data, allowed=("rig", "ads", "scaling", "tracker", "safety"),
                   required=("rig", "ads", "scaling", "tracker", "safety"), source=source)
    main = read_section(data["rig"], RIG_SCHEMA, source=source, section="rig")
    ads_table = dict(data["ads"])
    symbols = ads_table.pop("symbols", None)
    fault_codes = _fault_codes(ads_table.pop("fault_codes", {}), source)
    if symbols is None:
        raise ConfigError(source, "ads.symbols", "missing required section")
    ads = read_section(ads_table, ADS_SCHEMA, source=source, section="ads")
    symbols = read_section(symbols, SYMBOL_SCHEMA, source=source, section="ads.symbols")
    for key, name in symbols.items():
        if key != "velocities" and not name.strip():
            raise ConfigError(source, f"ads.symbols.{key}", "empty symbol name")
    scaling = read_section(data["scaling"], SCALING_SCHEMA, source=source, section="scaling")
    for key in ("metres_per_count", "newtons_per_unit"):
        for i, value in enumerate(scaling[key]):
            if value == 0.0:
                raise ConfigError(source, f"scaling.{key}[{i}]", "a zero scale reads nothing")
    tracker_table = dict(data["tracker"])
    registration = tracker_table.pop("registration", None)
    tracker = read_section(tracker_table, TRACKER_SCHEMA, source=source, section="tracker")
    transform = _registration(registration, tracker["kind"], source)
    if tracker["kind"] == "polaris" and not tracker["rom_file"]:
        raise ConfigError(source, "tracker.rom_file", "a Polaris needs the tool's .rom file")
    rom = tracker["rom_file"]
    if rom and not os.path.isabs(rom):
        rom = os.path.join(os.path.dirname(source), rom)
    safety = read_section(data["safety"], SAFETY_SCHEMA, source=source, section="safety")
    if safety["hold_tension"] >= safety["tension_max"]:
        raise ConfigError(source, "safety.hold_tension", "must be below safety.tension_max")
    if safety["hold_tension"] < scaling["taut_tension"]:
        raise ConfigError(source, "safety.hold_tension", "must be at least "
                          "scaling.taut_tension: at the hold every drive must follow its tendon")
    if safety["follow_time"] < 2.0 / main["rate"]:
        raise ConfigError(source, "safety.follow_time", f"must be at least two cycles "
                          f"({2.0 / main['rate']:g} s at rig.rate): a command acts a cycle late")
    if safety["follow_tolerance"] >= safety["tension_max"]:
        raise ConfigError(source, "safety.follow_tolerance", "must be below safety.tension_max "
                          "(a wider band checks nothing)")
    if safety["tension_ceiling"] is None:
        safety["tension_ceiling"] = 1.5 * safety["tension_max"]
    elif safety["tension_ceiling"] < safety["tension_max"]:
        raise ConfigError(source, "safety.tension_ceiling", "must be at least safety.tension_max")
    _check_address(ads, source)
    return RigSpec(
        name=main["name"], source=main["source"] or source, path=source, rate=main["rate"],
        ads=AdsSettings(**ads, **symbols, fault_codes=fault_codes),
        scaling=Scaling(**scaling),
        tracker=TrackerSettings(kind=tracker["kind"], serial_port=tracker["serial_port"],
                                rom_file=rom, registration=transform,
                                tool_tip=np.array(tracker["tool_tip"]),
                                marker_error_max=tracker["marker_error_max"],
                                noise=tracker["noise"]),
        safety=Safety(**safety))


def _fault_codes(table, source: str) -> dict[int, str]:
    """``[ads.fault_codes]``: "CODE" = "what it means", so a PLC fault is reported in words."""
    if not isinstance(table, dict):
        raise ConfigError(source, "ads.fault_codes", "expected a table of \"code\" = \"text\"")
    codes = {}
    for key, text in table.items():
        if not key.isdigit() or not isinstance(text, str) or int(key) == 0:
            raise ConfigError(source, f"ads.fault_codes.{key}",
                              "expected a non-zero code and a text (\"1\" = \"watchdog\")")
        codes[int(key)] = text
    return codes


def _check_address(ads: dict, source: str) -> None:
    """An AMS net id is six numbers 0-255 joined by dots; the PLC's address an IP address."""
    for key in ("ams_net_id", "local_ams_net_id"):
        text = ads[key]
        if key == "local_ams_net_id" and not text:
            continue
        parts = text.split(".")
        if len(parts) != 6 or not all(p.isdigit() and int(p) <= 255 for p in parts):
            raise ConfigError(source, f"ads.{key}", f"{text!r} is not an AMS net id "
                              "(six numbers 0-255 joined by dots, e.g. 5.80.201.232.1.1)")
    try:
        ipaddress.ip_address(ads["ip_address"])
    except ValueError:
        raise ConfigError(source, "ads.ip_address",
                          f"{ads['ip_address']!r} is not an IP address") from None


def _registration(table, kind: str, source: str) -> np.ndarray:
    """The tracker-to-base transform; it must be rigid (a rotation and a translation)."""
    if table is None:
        if kind == "none":
            return np.eye(4)
        raise ConfigError(source, "tracker.registration", "missing required section")
    values = read_section(table, REGISTRATION_SCHEMA, source=source,
                          section="tracker.registration")
    rotation = np.array(values["rotation"]).reshape(3, 3)
    if (not np.allclose(rotation @ rotation.T, np.eye(3), atol=2e-4)
            or not math.isclose(np.linalg.det(rotation), 1.0, abs_tol=2e-4)):
        raise ConfigError(source, "tracker.registration.rotation",
                          "not a rotation (R R^T = I and det R = 1, to 2e-4; 9 values, row "
                          "by row, to 4 decimals or more)")
    u, _, vt = np.linalg.svd(rotation)  # printed to a few decimals: the nearest rotation
    rotation = u @ vt
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = rotation, values["translation"]
    return transform
