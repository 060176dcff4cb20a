"""A GenICam industrial camera (USB3 Vision, GigE Vision) through ``harvesters``.

Optional: ``pip install 'p3d[genicam]'`` and a GenTL producer (a ``.cti`` file from the camera's
vendor, or the free one of the GenICam committee). Frames are software-triggered: the
trigger is sent after the projector settled, so a frame can never be stale.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from capture.devices.protocols import CameraDisconnected, CameraError, CameraTimeout


class GenICamCamera:
    """The :class:`~capture.devices.protocols.Camera` protocol over a harvesters image acquirer.

    cti : path of the GenTL producer. serial_number : which camera (None: the first).
    exposure_us, gain_db : ExposureTime and Gain node values (auto modes are switched off).
    pixel_format : e.g. "Mono8" or "Mono12" (frames come back uint8 or uint16).
    """

    def __init__(
        self,
        cti: str,
        serial_number: str | None = None,
        width: int | None = None,
        height: int | None = None,
        exposure_us: float | None = None,
        gain_db: float | None = None,
        pixel_format: str = "Mono8",
        timeout_s: float = 2.0,
        harvester_factory=None,
    ):
        self.cti, self.serial_number = cti, serial_number
        self.width, self.height = width, height
        self.exposure_us, self.gain_db, self.pixel_format = exposure_us, gain_db, pixel_format
        self.timeout_s = timeout_s
        self._factory = harvester_factory
        self._h: Any = None
        self._ia: Any = None
        self._size: tuple[int, int] | None = None

    def open(self) -> None:
        factory = self._factory
        if factory is None:
            try:
                from harvesters.core import Harvester
            except ImportError as exc:
                raise CameraError("the genicam camera backend needs harvesters: pip install 'p3d[genicam]'") from exc
            factory = Harvester
        try:
            self._h = factory()
            self._h.add_file(self.cti)
            self._h.update()
            key = {"serial_number": self.serial_number} if self.serial_number else 0
            self._ia = self._h.create(key)
            nodes = self._ia.remote_device.node_map
            nodes.PixelFormat.value = self.pixel_format
            if self.width and self.height:
                nodes.Width.value, nodes.Height.value = self.width, self.height
            if self.exposure_us is not None:
                nodes.ExposureAuto.value = "Off"
                nodes.ExposureTime.value = float(self.exposure_us)
            if self.gain_db is not None:
                nodes.GainAuto.value = "Off"
                nodes.Gain.value = float(self.gain_db)
            nodes.TriggerMode.value = "On"
            nodes.TriggerSource.value = "Software"
            self._size = (int(nodes.Width.value), int(nodes.Height.value))
            self._ia.start()
        except CameraError:
            raise
        except Exception as exc:  # noqa: BLE001 - harvesters/GenTL raise many kinds
            self.close()
            raise CameraError(
                f"could not open GenICam camera {self.serial_number or '(first found)'} with producer {self.cti}: {exc}"
            ) from exc

    def close(self) -> None:
        for obj, method in ((self._ia, "destroy"), (self._h, "reset")):
            if obj is not None:
                try:
                    getattr(obj, method)()
                except Exception:  # noqa: BLE001
                    pass
        self._ia = self._h = None

    @property
    def size(self) -> tuple[int, int]:
        if self._size is None:
            raise CameraError("camera is not open")
        return self._size

    def grab(self) -> np.ndarray:
        if self._ia is None:
            raise CameraError("camera is not open")
        started = time.monotonic()
        try:
            self._ia.remote_device.node_map.TriggerSoftware.execute()
            with self._ia.fetch(timeout=self.timeout_s) as buffer:
                c = buffer.payload.components[0]
                return np.array(c.data, copy=True).reshape(c.height, c.width)
        except Exception as exc:  # noqa: BLE001
            name = type(exc).__name__
            if "Timeout" in name or time.monotonic() - started >= self.timeout_s:
                raise CameraTimeout(f"no frame from GenICam camera in {self.timeout_s:g} s") from exc
            raise CameraDisconnected(f"GenICam camera failed ({name}: {exc}); check its cable") from exc
