"""What the capture flow needs from a camera, a projector and a turntable, and how they fail.

Each device is a small :class:`typing.Protocol`; a backend is any class with these methods
(``capture.devices.camera_opencv``, ``projector_sdl``, ``turntable_serial``, the virtual rig in
``sim_backends``, the fakes in the tests). Every failure a backend can report is a
:class:`DeviceError` whose message says what happened in words an operator can act on; the
flow adds which view it was and how to go on.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from pipeline.errors import P3dError


class DeviceError(P3dError):
    """A device failed or misbehaved; the message says what happened and what to check."""

    exit_code = 4


class CameraError(DeviceError):
    """The camera could not be opened, set up or read."""


class CameraTimeout(CameraError):
    """No fresh frame arrived in time."""


class CameraDisconnected(CameraError):
    """The camera went away (unplugged, driver reset)."""


class ProjectorError(DeviceError):
    """The projector's window or framebuffer could not be opened or written."""


class TurntableError(DeviceError):
    """The turntable or its angle sensor failed, or sent garbage."""


class TurntableTimeout(TurntableError):
    """The turntable said nothing valid in time (silence on the line)."""


class TurntableDisconnected(TurntableError):
    """The serial port went away and could not be reopened."""


@runtime_checkable
class Camera(Protocol):
    """A camera that hands out frames taken after the request (never a stale buffered one)."""

    def open(self) -> None:
        """Connect and apply the settings (size, manual exposure, gain); raises CameraError."""

    def close(self) -> None:
        """Release the device; safe to call twice."""

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels of the frames :meth:`grab` returns."""

    def grab(self) -> np.ndarray:
        """A frame exposed after this call began: (H, W) or (H, W, 3), uint8 or uint16.

        Raises CameraTimeout when none arrives within the backend's timeout and
        CameraDisconnected when the device is gone.
        """


@runtime_checkable
class Projector(Protocol):
    """A projector that shows one full-frame grey image at a time."""

    def open(self) -> None:
        """Open the full-screen output; raises ProjectorError."""

    def close(self) -> None:
        """Close it; safe to call twice."""

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in projector pixels."""

    def show(self, image: np.ndarray) -> None:
        """Show ``image``, (height, width) uint8, until the next call; returns once it is sent
        to the device (the flow then waits ``settle_s`` for the light to be there)."""


@runtime_checkable
class Turntable(Protocol):
    """A turntable: an angle sensor (turned by hand) or a motorised table."""

    #: Whether :meth:`rotate_by` works (a motorised table) or the operator turns it.
    motorised: bool

    def open(self) -> None:
        """Connect; raises TurntableError."""

    def close(self) -> None:
        """Disconnect; safe to call twice."""

    def angle(self) -> float:
        """The table's current absolute angle in degrees, as the device reports it.

        Raises TurntableTimeout when the device is silent and TurntableError on garbage.
        """

    def rotate_by(self, degrees: float) -> float:
        """Turn by ``degrees`` (counter-clockwise positive), wait until it stands still and
        return the new angle; a sensor-only table raises TurntableError."""
