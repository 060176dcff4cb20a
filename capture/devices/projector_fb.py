"""The projector as a Linux framebuffer (``/dev/fbN``), written with numpy: no desktop needed.

The mode comes from sysfs: ``/sys/class/graphics/fbN/virtual_size`` ("1920,1080"),
``bits_per_pixel`` (16, 24 or 32) and ``stride`` (bytes per line). Patterns are grey, so
R = G = B and the channel order of the mode does not matter; 16 bits is RGB565, the
fourth byte at 32 bits (padding or alpha) is written 255. Rows are written with
``os.pwrite`` at ``(y + row) * stride + x * bytes_per_pixel``; nothing outside the
projector's rectangle is touched. The user needs write access (group ``video``); the
console cursor is best switched off (``setterm --cursor off > /dev/tty1``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from capture.devices.protocols import ProjectorError


def read_mode(sysfs: Path) -> tuple[int, int, int, int]:
    """(virtual width, virtual height, bits per pixel, stride in bytes) from a fbN sysfs folder."""
    try:
        vw, vh = (int(v) for v in (sysfs / "virtual_size").read_text().strip().split(","))
        bpp = int((sysfs / "bits_per_pixel").read_text().strip())
        stride_file = sysfs / "stride"
        stride = int(stride_file.read_text().strip()) if stride_file.is_file() else vw * bpp // 8
    except (OSError, ValueError) as exc:
        raise ProjectorError(f"could not read the framebuffer mode from {sysfs}: {exc}") from exc
    return vw, vh, bpp, stride


def grey_to_pixels(image: np.ndarray, bpp: int) -> np.ndarray:
    """(h, w) uint8 grey → (h, w * bpp / 8) uint8 bytes in the framebuffer's pixel format."""
    h, w = image.shape
    if bpp == 32:
        out = np.empty((h, w, 4), np.uint8)
        out[..., :3] = image[..., None]
        out[..., 3] = 255
    elif bpp == 24:
        out = np.repeat(image[..., None], 3, axis=2)
    elif bpp == 16:
        v = image.astype(np.uint16)
        out = (((v >> 3) << 11) | ((v >> 2) << 5) | (v >> 3)).astype("<u2").view(np.uint8).reshape(h, w, 2)
    else:
        raise ProjectorError(f"framebuffer depth {bpp} bits is not supported (16, 24 or 32)")
    return out.reshape(h, -1)


class FramebufferProjector:
    """The :class:`~capture.devices.protocols.Projector` protocol over ``/dev/fbN``.

    width, height : the projector's size; x, y : its top-left pixel in the framebuffer.
    sysfs_root : where ``fbN/`` mode folders live (tests point it at a fake one).
    """

    def __init__(
        self,
        width: int,
        height: int,
        device: str = "/dev/fb0",
        x: int = 0,
        y: int = 0,
        sysfs_root: str = "/sys/class/graphics",
    ):
        self.width, self.height, self.device, self.x, self.y = width, height, device, x, y
        self.sysfs_root = sysfs_root
        self._fd: int | None = None
        self.mode: tuple[int, int, int, int] | None = None

    @property
    def size(self) -> tuple[int, int]:
        return (self.width, self.height)

    def open(self) -> None:
        vw, vh, bpp, stride = read_mode(Path(self.sysfs_root) / Path(self.device).name)
        if self.x + self.width > vw or self.y + self.height > vh:
            raise ProjectorError(
                f"the projector's {self.width}x{self.height} at ({self.x}, {self.y}) does not fit "
                f"{self.device}'s {vw}x{vh} mode; set the mode (fbset) or the rig config"
            )
        if bpp not in (16, 24, 32):
            raise ProjectorError(f"{self.device} is {bpp} bits per pixel; 16, 24 or 32 are supported")
        try:
            self._fd = os.open(self.device, os.O_WRONLY)
        except OSError as exc:
            raise ProjectorError(
                f"could not open {self.device}: {exc.strerror} (is the user in group 'video'?)"
            ) from exc
        self.mode = (vw, vh, bpp, stride)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def show(self, image: np.ndarray) -> None:
        if self._fd is None or self.mode is None:
            raise ProjectorError("projector is not open")
        if image.shape != (self.height, self.width) or image.dtype != np.uint8:
            raise ValueError(
                f"projector images are ({self.height}, {self.width}) uint8, got {image.shape} {image.dtype}"
            )
        vw, _, bpp, stride = self.mode
        pixels = grey_to_pixels(image, bpp)
        bpx = bpp // 8
        try:
            if self.x == 0 and self.width == vw:  # whole lines: one write, the stride padding zeroed
                block = np.zeros((self.height, stride), np.uint8)
                block[:, : pixels.shape[1]] = pixels
                os.pwrite(self._fd, block.tobytes(), self.y * stride)
            else:
                base = self.x * bpx
                for row in range(self.height):
                    os.pwrite(self._fd, pixels[row].tobytes(), (self.y + row) * stride + base)
        except OSError as exc:
            raise ProjectorError(f"writing to {self.device} failed: {exc.strerror}") from exc
