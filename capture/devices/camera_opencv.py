"""A UVC / V4L2 camera through OpenCV's VideoCapture, with manual exposure and fresh frames.

A UVC camera streams continuously into a queue of driver buffers; a frame read just after
the projector changed may have been exposed before it did. Two ways to get a fresh one:

- ``freshness: flush`` (default): read and drop ``flush_frames`` frames first — with the
  driver's queue at ``buffer_frames`` (CAP_PROP_BUFFERSIZE) that empties it, so the frame
  kept was exposed after the request;
- ``freshness: timestamp``: read until a frame's timestamp (CAP_PROP_POS_MSEC, the V4L2
  buffer time on CLOCK_MONOTONIC) is later than the request; needs a driver that sets it.

A read that fails is retried until ``timeout_s``; then CameraTimeout, or CameraDisconnected
when the device is gone.
"""

from __future__ import annotations

import os
import time
from typing import Any, Callable

import cv2
import numpy as np

from capture.devices.protocols import CameraDisconnected, CameraError, CameraTimeout

_APIS = {
    "any": cv2.CAP_ANY,
    "v4l2": cv2.CAP_V4L2,
    "gstreamer": cv2.CAP_GSTREAMER,
    "dshow": cv2.CAP_DSHOW,
    "msmf": cv2.CAP_MSMF,
    "avfoundation": cv2.CAP_AVFOUNDATION,
}


class OpenCVCamera:
    """The :class:`~capture.devices.protocols.Camera` protocol over ``cv2.VideoCapture``.

    device : an index (0 → /dev/video0) or a device path / pipeline string.
    width, height : the frame size to ask for (checked after opening: the camera must give it).
    exposure : CAP_PROP_EXPOSURE in the driver's units (V4L2: 100 µs steps); None leaves it.
    manual_exposure_value : what CAP_PROP_AUTO_EXPOSURE takes for "manual" (V4L2: 1).
    gain : CAP_PROP_GAIN, None leaves it. fourcc : e.g. "MJPG" (None leaves it).
    channels : "gray" converts to one channel, "color" keeps the camera's BGR frames.
    capture_factory : builds the capture object (tests pass a fake); default cv2.VideoCapture.
    """

    def __init__(
        self,
        device: int | str = 0,
        width: int | None = None,
        height: int | None = None,
        api: str = "v4l2",
        fourcc: str | None = None,
        exposure: float | None = None,
        manual_exposure_value: float = 1.0,
        gain: float | None = None,
        buffer_frames: int = 1,
        flush_frames: int = 4,
        freshness: str = "flush",
        timeout_s: float = 2.0,
        channels: str = "gray",
        capture_factory: Callable[..., Any] | None = None,
    ):
        if freshness not in ("flush", "timestamp"):
            raise ValueError(f"freshness must be 'flush' or 'timestamp', not {freshness!r}")
        self.device, self.api = device, api
        self.width, self.height = width, height
        self.fourcc, self.exposure, self.manual_exposure_value, self.gain = (
            fourcc,
            exposure,
            manual_exposure_value,
            gain,
        )
        self.buffer_frames, self.flush_frames, self.freshness = buffer_frames, flush_frames, freshness
        self.timeout_s, self.channels = timeout_s, channels
        self._factory = capture_factory or cv2.VideoCapture
        self._cap: cv2.VideoCapture | None = None
        self._size: tuple[int, int] | None = None
        self._node: str | None = None

    def _name(self) -> str:
        return f"/dev/video{self.device}" if isinstance(self.device, int) else str(self.device)

    def open(self) -> None:
        cap = self._factory(self.device, _APIS.get(self.api, cv2.CAP_ANY))
        if cap is None or not cap.isOpened():
            raise CameraError(
                f"could not open camera {self._name()} (api {self.api}); is it plugged in and "
                "not used by another program?"
            )
        if self.fourcc:
            cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*self.fourcc))
        if self.width and self.height:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, self.buffer_frames)
        cap.set(cv2.CAP_PROP_READ_TIMEOUT_MSEC, self.timeout_s * 1000.0)
        if self.exposure is not None:
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, self.manual_exposure_value)
            cap.set(cv2.CAP_PROP_EXPOSURE, self.exposure)
        if self.gain is not None:
            cap.set(cv2.CAP_PROP_GAIN, self.gain)
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if self.width and self.height and (w, h) != (self.width, self.height):
            cap.release()
            raise CameraError(
                f"camera {self._name()} gives {w}x{h} frames, the rig config asks for "
                f"{self.width}x{self.height}; pick a size the camera supports (v4l2-ctl --list-formats-ext)"
            )
        self._cap, self._size = cap, (w, h)
        # A device node that exists now and vanishes later means the camera was unplugged.
        node = self._name()
        self._node = node if node.startswith("/dev/") and os.path.exists(node) else None

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    @property
    def size(self) -> tuple[int, int]:
        if self._size is None:
            raise CameraError("camera is not open")
        return self._size

    def _gone(self) -> bool:
        if self._cap is None or not self._cap.isOpened():
            return True
        return self._node is not None and not os.path.exists(self._node)

    def grab(self) -> np.ndarray:
        if self._cap is None:
            raise CameraError("camera is not open")
        requested = time.monotonic()
        deadline = requested + self.timeout_s
        dropped = 0
        while True:
            if self.freshness == "flush" and dropped < self.flush_frames:
                ok = self._cap.grab()  # grab() without retrieve(): no decoding of frames thrown away
                frame = None
            else:
                ok, frame = self._cap.read()
            if ok:
                if frame is None:
                    dropped += 1
                    continue
                if self.freshness == "timestamp" and self._cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0 < requested:
                    continue
                return self._convert(frame)
            if self._gone():
                raise CameraDisconnected(f"camera {self._name()} disconnected; check its cable")
            if time.monotonic() >= deadline:
                raise CameraTimeout(f"no frame from camera {self._name()} in {self.timeout_s:g} s")
            time.sleep(0.005)

    def _convert(self, frame: np.ndarray) -> np.ndarray:
        if self.channels == "gray" and frame.ndim == 3:
            return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        return frame
