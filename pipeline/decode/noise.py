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

    Returns gain and floor ≥ 0; with too few valid pixels, a quantisation-only model
    (gain 0, floor 1/12 of a grey level squared).
    """
    scale = 257.0 if white.dtype == np.uint16 else 1.0
    quant = scale * scale / 12.0
    var_b, _ = _robust_variance(black, valid)
    var_w, mean_w = _robust_variance(white, valid)
    if not np.isfinite(var_w) or not np.isfinite(var_b):
        return Noise(0.0, quant)
    floor = max(var_b, quant)
    gain = max(var_w - floor, 0.0) / max(mean_w, 1.0)
    return Noise(float(gain), float(floor))
