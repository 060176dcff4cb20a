"""The projector images of the pattern sets, from the registry (``pipeline.patterns``).

``gray10-lineshift8`` and ``phase-gray`` for scans, ``gray-colrow-inv`` for calibration or
scans: every set declares its own images for any projector size; this module only gives
the capture tool and the devices the few names they use. Kept free of the virtual rig's
ray-casting imports, so a device without Embree can project them.
"""

from __future__ import annotations

import numpy as np

from pipeline import patterns as registry
from pipeline.patterns.gray10_lineshift8 import GRAY_BITS, LINE_PERIOD, lit_columns  # noqa: F401
from pipeline.patterns.gray10_lineshift8 import N_IMAGES as N_PATTERNS  # noqa: F401  (capture.sim.render imports it from here)

PATTERN_SET = registry.DEFAULT
CALIBRATION_PATTERN_SET = "gray-colrow-inv"
WHITE, BLACK = 0, 1  # every pattern set starts with white, black


def projected_images(pattern_set: str, width: int, height: int, pattern: dict | None = None) -> list[np.ndarray]:
    """The images of ``pattern_set`` (parameters ``pattern``) for a ``width`` × ``height``
    projector, in file order, (height, width) uint8 each."""
    return registry.build(pattern_set, pattern, width, height).images()


def pattern_image(pattern: int, width: int, height: int) -> np.ndarray:
    """(height, width) uint8 image of one ``gray10-lineshift8`` pattern: 255 where lit, 0 elsewhere."""
    row = np.where(lit_columns(pattern, width), np.uint8(255), np.uint8(0))
    return np.ascontiguousarray(np.broadcast_to(row, (height, width)))


def pattern_images(width: int, height: int) -> list[np.ndarray]:
    """All 20 images of ``gray10-lineshift8`` in file order (00 white … 19 line shift 7)."""
    return projected_images(PATTERN_SET, width, height)


def calibration_pattern_images(width: int, height: int) -> list[np.ndarray]:
    """The images of ``gray-colrow-inv`` in file order: white, black, the column Gray bits, the
    same inverted, the row bits, the same inverted (42 for 800 × 600)."""
    return projected_images(CALIBRATION_PATTERN_SET, width, height)


def kinds(pattern_set: str) -> tuple[str, ...]:
    """The session kinds (scan, calibration) ``pattern_set`` serves."""
    return registry.codec_class(pattern_set).kinds
