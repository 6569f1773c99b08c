"""The NDI Polaris tracker through scikit-surgerynditracker: the pose of one passive tool (its
.rom file) on the arm's tip, in the tracker's frame, converted from millimetres to metres.

NDI's advice (quoted in the library): identify a sample by the tracker's frame number, not by
the host clock; the driver does so to tell a new sample from a repeated one. The library's
tracking quality is NDI's RMS error of the marker fit (mm), passed on in metres; the driver
drops a pose that fits worse than ``tracker.marker_error_max``. The library's smoothing buffer
is set to one frame: an average over frames would delay the tip the outer loop feeds back.

The library does not pass on NDI's port status, whose bits say that the tool is out of, or
only partly in, the characterised volume (where the accuracy NDI specifies does not hold, while
the fit may still look good). It is read here through ndicapy, from the same capture, with the
library's own device handle and port handle (private attributes: scikit-surgerynditracker is
pinned below 2, and the dummy-tracker test checks they are there).
"""

from __future__ import annotations

import numpy as np

from .config import TrackerSettings
from .transports import ToolPose, TrackerTransport


class PolarisTracker(TrackerTransport):
    def __init__(self, settings: TrackerSettings, *, tracker_type: str = "polaris") -> None:
        from sksurgerynditracker.nditracker import NDITracker  # the rig extra

        configuration = {"tracker type": tracker_type, "romfiles": [settings.rom_file],
                         "smoothing buffer": 1}
        if settings.serial_port:
            configuration["serial port"] = settings.serial_port
        self.device = NDITracker(configuration)  # raises IOError/KeyError naming what is wrong
        self.tracker_type = tracker_type
        if tracker_type != "dummy":  # the library's device-free test mode has nothing to start
            self.device.start_tracking()

    def read(self) -> ToolPose:
        _, _, frames, tracking, quality = self.device.get_frame()
        outside = self._outside_volume()
        if len(tracking) != 1:
            raise ConnectionError(f"the tracker reports {len(tracking)} tools, 1 expected")
        pose = np.asarray(tracking[0], dtype=float)
        frame = int(frames[0]) if np.isfinite(frames[0]) else -1
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            return ToolPose(frame=frame, pose=None)  # the tool is not seen (NaN from the device)
        pose = pose.copy()
        pose[:3, 3] *= 1e-3  # mm -> m
        error = float(quality[0]) * 1e-3 if np.isfinite(quality[0]) else None
        return ToolPose(frame=frame, pose=pose, error=error, outside_volume=outside)

    def _outside_volume(self) -> bool:
        """Whether the last capture's port status flags the tool out of (or partly out of) the
        volume; False where there is no device (the library's dummy)."""
        import ndicapy  # scikit-surgerynditracker's own binding

        handle = getattr(self.device, "_device", None)
        if self.tracker_type == "dummy" or handle is None:
            return False
        port = self.device._tool_descriptors[0]["c_str port handle"]
        status = (ndicapy.ndiGetBXPortStatus if self.device._capture_string.startswith("BX")
                  else ndicapy.ndiGetTXPortStatus)(handle, port)
        return bool(int(status) & (ndicapy.NDI_OUT_OF_VOLUME | ndicapy.NDI_PARTIALLY_IN_VOLUME))

    def close(self) -> None:
        self.device.close()
