"""The actuators over Beckhoff ADS (pyads): the embedded controller relays the tension setpoints
to the amplifiers over EtherCAT and exposes the encoders and load cells as PLC symbols.

One ``write`` is one ADS sum write (setpoints, enable, heartbeat), one ``read`` one sum read, so a
cycle costs two round trips. The symbols' names come from the rig file; their PLC types are:
setpoints, forces, velocities ``ARRAY [1..4] OF LREAL``, counts ``ARRAY [1..4] OF DINT``,
enable ``BOOL``, heartbeat and status ``UDINT``.
"""

from __future__ import annotations

import numpy as np

from .config import AdsSettings
from .transports import ActuatorCommand, ActuatorSample, ActuatorTransport

ADS_STATE_RUN = 5  # pyads.constants.ADSSTATE_RUN
SYMBOL_SIZES = {"setpoints": 4, "enable": 1, "heartbeat": 1, "counts": 4, "forces": 4,
                "status": 1, "velocities": 4}


class AdsActuators(ActuatorTransport):
    def __init__(self, settings: AdsSettings) -> None:
        import pyads  # the rig extra: only a real rig needs it

        self.settings = settings
        if settings.local_ams_net_id:
            pyads.open_port()
            pyads.set_local_address(settings.local_ams_net_id)
        self.connection = pyads.Connection(settings.ams_net_id, settings.ams_port,
                                           settings.ip_address)
        try:
            self.connection.open()  # on Linux this connects
            self.connection.set_timeout(max(1, round(settings.timeout * 1e3)))  # ms
            state, _ = self.connection.read_state()
        except pyads.ADSError as error:
            self.connection.close()
            raise ConnectionError(f"no ADS device at {self._where()}: {error} (is the host "
                                  "reachable, its PLC runtime started, and a route to this "
                                  "host set? docs/hardware.md)") from None
        if state != ADS_STATE_RUN:
            self.connection.close()
            raise ConnectionError(f"the PLC at {self._where()} is not running (ADS state "
                                  f"{state}, RUN is {ADS_STATE_RUN})")
        try:  # before anything is enabled: every symbol is there, with its size
            self._check_symbols(pyads.ADSError)
        except ConnectionError:
            self.connection.close()
            raise
        self._read_names = [settings.counts, settings.forces, settings.status]
        if settings.velocities:
            self._read_names.append(settings.velocities)

    def _check_symbols(self, ads_error: type) -> None:
        for key, length in SYMBOL_SIZES.items():
            name = getattr(self.settings, key)
            if not name:
                continue
            try:
                value = self.connection.read_by_name(name)
            except ads_error as error:
                raise ConnectionError(f"PLC symbol {name!r} (ads.symbols.{key}) on "
                                      f"{self._where()}: {error}") from None
            size = len(value) if isinstance(value, (list, tuple)) else 1
            if size != length:
                raise ConnectionError(f"PLC symbol {name!r} (ads.symbols.{key}) has {size} "
                                      f"value(s), {length} expected (docs/hardware.md)")

    def _where(self) -> str:
        s = self.settings
        return f"{s.ip_address} (AMS {s.ams_net_id}:{s.ams_port})"

    def write(self, command: ActuatorCommand) -> None:
        s = self.settings
        errors = self.connection.write_list_by_name({
            s.setpoints: [float(value) for value in command.setpoints],
            s.enable: bool(command.enable),
            s.heartbeat: int(command.heartbeat) & 0xFFFFFFFF,
        })
        _check_sum_errors(errors, "write")

    def read(self) -> ActuatorSample:
        s = self.settings
        values = self.connection.read_list_by_name(self._read_names)
        missing = [name for name in self._read_names if isinstance(values.get(name), str)]
        if missing:  # a sum read gives an error string in place of a value it could not read
            raise ConnectionError(f"ADS read of {missing[0]}: {values[missing[0]]}")
        velocities = values.get(s.velocities) if s.velocities else None
        return ActuatorSample(
            counts=np.asarray(values[s.counts], dtype=np.int64),
            forces=np.asarray(values[s.forces], dtype=float),
            status=int(values[s.status]),
            velocities=None if velocities is None else np.asarray(velocities, dtype=float))

    def close(self) -> None:
        self.connection.close()


def _check_sum_errors(errors: dict, what: str) -> None:
    """pyads returns a per-symbol status of a sum command: "no error" or the ADS error text."""
    for name, error in (errors or {}).items():
        if error != "no error":
            raise ConnectionError(f"ADS {what} of {name}: {error}")
