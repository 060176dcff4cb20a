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
