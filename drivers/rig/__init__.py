"""The real rig: Beckhoff ADS actuators and an NDI Polaris tracker behind one driver.

``open_rig(rig)`` is the driver of a rig file, on the real transports (the ``rig`` extra:
pyads, scikit-surgerynditracker); ``RigDriver`` takes any transports (``mock`` for tests).
"""

from __future__ import annotations

from control_core import Robot
from control_core.config import ConfigError

from .config import RigSpec, load_rig
from .driver import PlcFault, RigDriver, RigError, SensorError, TendonError


def open_rig(rig: RigSpec, robot: Robot) -> RigDriver:
    """The rig's driver on ADS and the Polaris; nothing connects before its first reset, but
    what a connection would only find later (a missing package or .rom file) is found now."""
    import importlib.util
    import os

    for module in ("pyads", "sksurgerynditracker"):
        if importlib.util.find_spec(module) is None:
            raise ModuleNotFoundError(f"the rig driver needs {module}, which is not installed: "
                                      "pip install -e '.[rig]'")
    rom = rig.tracker.rom_file
    if rig.tracker.kind == "polaris" and not os.path.isfile(rom):
        raise ConfigError(rig.path, "tracker.rom_file", f"{rom}: no such file (the passive "
                          "tool's definition, from its maker or NDI's tool design software)")
    def actuators():
        from .ads import AdsActuators
        return AdsActuators(rig.ads)

    def tracker():
        if rig.tracker.kind == "none":
            return None
        from .polaris import PolarisTracker
        return PolarisTracker(rig.tracker)

    return RigDriver(rig, robot, actuators, tracker)


__all__ = ["PlcFault", "RigDriver", "RigError", "RigSpec", "SensorError", "TendonError",
           "load_rig", "open_rig"]
