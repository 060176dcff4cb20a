"""The projector images of the pattern set ``gray10-lineshift8`` (docs/session-format.md).

Kept here, free of the virtual rig's ray-casting imports, so a device without Embree can
project them; ``tests/test_devices.py`` checks them against ``capture.sim.render.pattern_columns``.
"""

from __future__ import annotations

import numpy as np

PATTERN_SET = "gray10-lineshift8"
N_PATTERNS = 20
GRAY_BITS = 10
LINE_PERIOD = 8
WHITE, BLACK = 0, 1


def lit_columns(pattern: int, width: int) -> np.ndarray:
    """(width,) bool: the projector columns pattern ``pattern`` (0 … 19) lights."""
    c = np.arange(width)
    if pattern == WHITE:
        return np.ones(width, bool)
    if pattern == BLACK:
        return np.zeros(width, bool)
    if 2 <= pattern < 2 + GRAY_BITS:
        bit = GRAY_BITS - 1 - (pattern - 2)
        return ((c ^ (c >> 1)) >> bit) & 1 == 1
    if 2 + GRAY_BITS <= pattern < N_PATTERNS:
        return c % LINE_PERIOD == pattern - 2 - GRAY_BITS
    raise ValueError(f"pattern set {PATTERN_SET} has patterns 0…{N_PATTERNS - 1}, not {pattern}")


def pattern_image(pattern: int, width: int, height: int) -> np.ndarray:
    """(height, width) uint8 image of one pattern: 255 where lit, 0 elsewhere."""
    row = np.where(lit_columns(pattern, width), np.uint8(255), np.uint8(0))
    return np.ascontiguousarray(np.broadcast_to(row, (height, width)))


def pattern_images(width: int, height: int) -> list[np.ndarray]:
    """All 20 images in file order (00 white … 19 line shift 7), each (height, width) uint8."""
    return [pattern_image(k, width, height) for k in range(N_PATTERNS)]


# -- gray-colrow-inv (calibration, 42 images) ----------------------------------------------
CALIBRATION_PATTERN_SET = "gray-colrow-inv"
N_CALIBRATION_PATTERNS = 42


def _gray_bit_planes(n: int) -> list[np.ndarray]:
    """(n,) bool per bit of the Gray code of 0 … n-1, most significant of GRAY_BITS first."""
    code = np.arange(n)
    gray = code ^ (code >> 1)
    return [((gray >> bit) & 1).astype(bool) for bit in range(GRAY_BITS - 1, -1, -1)]


def calibration_pattern_images(width: int, height: int) -> list[np.ndarray]:
    """The 42 images of ``gray-colrow-inv`` in file order, each (height, width) uint8: white,
    black, the 10 column Gray bits, the same inverted, the 10 row bits, the same inverted."""
    def full(lit: np.ndarray, along_rows: bool) -> np.ndarray:
        values = np.where(lit, np.uint8(255), np.uint8(0))
        shape = (height, width)
        return np.ascontiguousarray(np.broadcast_to(values[:, None] if along_rows else values, shape))

    cols = [full(b, False) for b in _gray_bit_planes(width)]
    rows = [full(b, True) for b in _gray_bit_planes(height)]
    white, black = np.full((height, width), 255, np.uint8), np.zeros((height, width), np.uint8)
    return [white, black, *cols, *[255 - c for c in cols], *rows, *[255 - r for r in rows]]


#: Pattern set → (images for a projector of (width, height), the session kind it belongs to).
PROJECTED = {PATTERN_SET: (pattern_images, "scan"),
             CALIBRATION_PATTERN_SET: (calibration_pattern_images, "calibration")}
