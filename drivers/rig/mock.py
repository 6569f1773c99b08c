"""Transports backed by functions, so the rig driver runs without hardware (as httpx's
``MockTransport`` runs a client without a network).

``MockActuators(respond)`` keeps every command it was sent and answers a read with
``respond(last_command)`` (None before the first write); ``MockTracker(respond)`` answers with
``respond()``. A function that raises is a device that failed.
"""

from __future__ import annotations

from typing import Callable

from .transports import (ActuatorCommand, ActuatorSample, ActuatorTransport, ToolPose,
                         TrackerTransport)


class MockActuators(ActuatorTransport):
    def __init__(self, respond: Callable[[ActuatorCommand | None], ActuatorSample]) -> None:
        self.respond = respond
        self.commands: list[ActuatorCommand] = []
        self.closed = False

    def write(self, command: ActuatorCommand) -> None:
        if self.closed:
            raise ConnectionError("mock actuators: written after close")
        self.commands.append(command)

    def read(self) -> ActuatorSample:
        if self.closed:
            raise ConnectionError("mock actuators: read after close")
        return self.respond(self.commands[-1] if self.commands else None)

    def close(self) -> None:
        self.closed = True


class MockTracker(TrackerTransport):
    def __init__(self, respond: Callable[[], ToolPose]) -> None:
        self.respond = respond
        self.closed = False

    def read(self) -> ToolPose:
        return self.respond()

    def close(self) -> None:
        self.closed = True
