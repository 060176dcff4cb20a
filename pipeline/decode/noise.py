"""The camera noise of a view, measured from its own white and black images.

Thresholds that are fixed grey levels are right for one camera and exposure only. The
noise of an 8- or 16-bit image is modelled as ``variance = gain · signal + floor`` (shot
noise grows with the signal, read noise and quantisation do not), in the images' own units:

- ``gain`` from the white image: the along-row second difference
  ``W(x-1) - 2 W(x) + W(x+1)`` has variance 6 σ² on smooth surfaces; its robust spread
  (1.4826 · median absolute value, so edges and texture count little) over valid pixels on
  every 8th row, against their mean signal above black, gives the gain;
- ``floor`` from the black image the same way (read noise, quantisation, the dark level).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

#: Rows sampled: every this many (the estimate needs a few ten thousand pixels).
ROW_STEP = 8


class Noise(NamedTuple):
    """variance = gain · signal + floor, image units (signal above 0)."""

    gain: float
    floor: float


def _robust_variance(image: np.ndarray, mask: np.ndarray) -> tuple[float, float]:
    """(variance of one pixel from its second differences, mean value) over ``mask``."""
    rows = image[::ROW_STEP].astype(np.float32)
    m = mask[::ROW_STEP, 1:-1] != 0
    m &= (mask[::ROW_STEP, :-2] != 0) & (mask[::ROW_STEP, 2:] != 0)
    d2 = rows[:, :-2] - 2.0 * rows[:, 1:-1] + rows[:, 2:]
    values = d2[m]
    if values.size < 100:
        return float("nan"), float("nan")
    spread = 1.4826 * float(np.median(np.abs(values)))
    return spread * spread / 6.0, float(np.mean(rows[:, 1:-1][m]))


def measure_noise(white: np.ndarray, black: np.ndarray, valid: np.ndarray) -> Noise:
    """The view's noise model from white (H, W), black (H, W) and valid (H, W) uint8.

    Returns gain and floor ≥ 0; NaN for both where too few pixels are valid to measure.
    """
    scale = 257.0 if white.dtype == np.uint16 else 1.0
    quant = scale * scale / 12.0
    var_b, _ = _robust_variance(black, valid)
    var_w, mean_w = _robust_variance(white, valid)
    if not np.isfinite(var_w) or not np.isfinite(var_b):
        return Noise(float("nan"), float("nan"))
    floor = max(var_b, quant)
    gain = max(var_w - floor, 0.0) / max(mean_w, 1.0)
    return Noise(float(gain), float(floor))


def contrast_threshold(noise: Noise, black: np.ndarray, valid: np.ndarray, params, dtype) -> float:
    """The least white − black decoded (image units): ``min_contrast_sigmas`` times the noise
    of white − black at that level, within [``MIN_CONTRAST_FLOOR``, ``params.min_contrast``]
    (8-bit units scaled to the images').

    The noise of W − B at contrast c over black b is sqrt(gain · (2 b + c) + 2 floor);
    b is the black image's median over valid pixels. ``min_contrast_sigmas`` 0 keeps
    ``params.min_contrast``, as does a noise that could not be measured.
    """
    scale = params.scale(dtype)
    fixed = params.min_contrast * scale
    if params.min_contrast_sigmas <= 0 or not np.isfinite(noise.gain):
        return fixed
    sample = black[::ROW_STEP][valid[::ROW_STEP] != 0]
    b = float(np.median(sample)) if sample.size else 0.0
    c = fixed
    for _ in range(3):  # c appears on both sides: a few fixed-point steps converge
        c = params.min_contrast_sigmas * np.sqrt(noise.gain * (2 * b + c) + 2 * noise.floor)
    return float(np.clip(c, MIN_CONTRAST_FLOOR * scale, fixed))


#: The contrast threshold never falls below this many grey levels (8-bit units).
MIN_CONTRAST_FLOOR = 2.0
