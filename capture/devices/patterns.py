"""The projector images of the pattern sets (docs/session-format.md): ``gray10-lineshift8`` for
scans, ``gray-colrow-inv`` for calibration.

Kept here, free of the virtual rig's ray-casting imports, so a device without Embree can project
them; the virtual rig lights the same columns (``capture.sim.render.pattern_columns``). The tests
decode them back with the pipeline's decoders.
"""

from __future__ import annotations

import numpy as np

from pipeline.calibrate.colrow import PATTERN_SET as COLROW_PATTERN_SET
from pipeline.decode.graycode import binary_to_gray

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
        return _gray_bit_planes(width)[pattern - 2]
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


# -- gray-colrow-inv (calibration, 42 images; the decoder owns its name) ---------------------
CALIBRATION_PATTERN_SET = COLROW_PATTERN_SET


def _gray_bit_planes(n: int) -> list[np.ndarray]:
    """(n,) bool per bit of the Gray code of 0 … n-1, most significant of GRAY_BITS first."""
    gray = binary_to_gray(np.arange(n))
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
