"""Gray-code column decoding.

The 10 Gray-code images give every camera pixel the projector column it sees, to
within about a column: a bit is 1 where the pixel is brighter than the mean of the
white and black images. Reflected binary (Gray) code changes one bit between
neighbouring columns, so a pixel on a stripe edge decodes to one of the two
columns beside the edge, never to a distant one.
"""

from __future__ import annotations

import cv2
import numpy as np

N_BITS = 10


def binary_to_gray(value: np.ndarray) -> np.ndarray:
    """Reflected binary code of non-negative integers: ``v ^ (v >> 1)``."""
    value = np.asarray(value)
    return value ^ (value >> 1)


def gray_to_binary(code: np.ndarray) -> np.ndarray:
    """Inverse of :func:`binary_to_gray` for codes of up to 16 bits.

    code : any shape, unsigned or non-negative signed integers.
    Returns the same shape and dtype.
    """
    value = np.array(code, copy=True)
    # Prefix XOR of all higher bits, in log2(16) doubling steps.
    for shift in (1, 2, 4, 8):
        value ^= value >> shift
    return value


def gray_threshold(white: np.ndarray, black: np.ndarray, dst: np.ndarray | None = None) -> np.ndarray:
    """Per-pixel threshold ``floor((white + black) / 2)`` in the images' dtype.

    For integer images ``I > floor((W + B) / 2)`` is exactly ``I > (W + B) / 2``.
    white, black : (H, W) uint8 or uint16; dst : optional output of the same kind.
    """
    # (W + B) / 2 - 1/4 is never a tie, so OpenCV's rounding gives the floor.
    return cv2.addWeighted(white, 0.5, black, 0.5, -0.25, dst=dst)


def decode_gray_columns(
    white: np.ndarray, black: np.ndarray, bits: np.ndarray, with_margin: bool = True
) -> tuple[np.ndarray, np.ndarray | None]:
    """Projector column of every pixel from the Gray-code images.

    white, black : (H, W) uint8/uint16, the all-white and all-black images.
    bits : (10, H, W) same dtype, Gray-code bit images, most significant bit first.
    with_margin : also return the reliability margin (costs two more operations a bit).
    Returns
        column : (H, W) int16, decoded column 0 … 1023 (no validity applied).
        bit_margin : (H, W) same dtype as the images, min over bits of
            ``|I - threshold|`` in grey levels (small means some bit was a near
            call), or None when ``with_margin`` is False.
    """
    threshold = gray_threshold(white, black)
    code = np.zeros(white.shape, np.uint16)
    margin = None
    n = len(bits)
    for i, image in enumerate(bits):
        lit = cv2.compare(image, threshold, cv2.CMP_GT)
        cv2.add(code, 1 << (n - 1 - i), dst=code, mask=lit)
        if with_margin:
            distance = cv2.absdiff(image, threshold)
            margin = distance if margin is None else cv2.min(margin, distance, dst=margin)
    return gray_to_binary(code).astype(np.int16), margin


def column_map(
    white: np.ndarray, black: np.ndarray, bits: np.ndarray, min_contrast: float
) -> tuple[np.ndarray, np.ndarray]:
    """Gray column map with invalid pixels marked.

    white, black : (H, W); bits : (10, H, W); min_contrast in the images' grey levels.
    Returns column (H, W) int16 with -1 where invalid, and valid (H, W) bool
    (white - black >= min_contrast).
    """
    column, _ = decode_gray_columns(white, black, bits, with_margin=False)
    valid = cv2.subtract(white, black) >= min_contrast
    column[~valid] = -1
    return column, valid


def false_colour(column: np.ndarray, projector_width: int = 800) -> np.ndarray:
    """A column map as a BGR picture for reports: hue by column, black where invalid.

    column : (h, w) int16, -1 where invalid (for example ``Observations.column_preview``).
    Returns (h, w, 3) uint8 BGR.
    """
    scaled = np.clip(column.astype(np.float32) * (255.0 / max(projector_width - 1, 1)), 0, 255).astype(np.uint8)
    picture = cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO)
    picture[column < 0] = 0
    return picture
