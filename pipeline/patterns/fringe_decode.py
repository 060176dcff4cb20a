"""Decoding ``fringe-cue`` and ``fringe-single``: every camera pixel's sub-pixel projector column.

Per pixel, from N fringe images ``I_k`` (and N cue images where there is a cue):

1. **Phase and modulation**: ``S = Σ I_k sin(2πk/N)``, ``C = Σ I_k cos(2πk/N)``,
   ``φ = atan2(S, C)`` in [0, 2π), ``M = 2/N · |(S, C)|`` (the fringe amplitude, grey levels),
   mean ``A = Σ I_k / N``. For N = 3 this is SLStudio's ``atan2(√3 (I2 − I3), 2 I1 − I2 − I3)``.
   There is no white or black image: a pixel is decoded where the fringe's peak-to-peak
   ``2M`` reaches ``phase_min_contrast``; its visibility ``M / A`` stands for the
   modulation ratio of ``phase-gray`` (``low_modulation``: under ``phase_min_modulation`` of the
   view's median), its grey value is the fringe's top ``A + M``.
2. **Unwrapping with the cue** (F periods): ``m = round((F·φ_cue − φ) / 2π)``,
   ``u = p · (m + φ / 2π)`` with ``p = width / F``. ``code_disagreement``: the cue's column
   ``p·F·φ_cue / 2π`` and ``u`` more than ``phase_max_code_error`` of a period apart (the cue's
   noise, times F, reached the rounding's margin). Without a cue (F = 1) ``u = width · φ / 2π``.
   ``saturated`` (a sample at ``saturation_level``) and ``column_range`` as for ``phase-gray``.
3. **The 3 × 3 estimator and the phase-error table** of ``phase-gray``
   (:mod:`pipeline.patterns.phase_decode`, reused as it is): a robust plane through each pixel
   and its 8 neighbours, noise measured on the view, the systematic error by wrapped phase
   learned from the view and subtracted; ``inconsistent`` where fewer than 5 samples agree.

:func:`column_map` gives the unwrapped map itself (no fit) for calibration.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.decode.observations import Observations
from pipeline.decode.params import DecodeParams


def phase_sums(images: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Wrapped phase, amplitude, mean and peak of N fringe images.

    images : (N, H, W) uint8/uint16. Returns φ (H, W) float32 in [0, 2π), M (H, W) float32
    (amplitude, grey levels), A (H, W) float32 (mean), peak (H, W) (brightest sample).
    """
    n = images.shape[0]
    s = np.zeros(images.shape[1:], np.float32)
    c = np.zeros(images.shape[1:], np.float32)
    total = np.zeros(images.shape[1:], np.float32)
    for k in range(n):
        f = images[k].astype(np.float32)
        s += np.float32(math.sin(2 * math.pi * k / n)) * f
        c += np.float32(math.cos(2 * math.pi * k / n)) * f
        total += f
    phi = np.mod(np.arctan2(s, c), np.float32(2 * math.pi)).astype(np.float32)
    return phi, (np.float32(2.0 / n) * np.hypot(s, c)).astype(np.float32), total / np.float32(n), images.max(axis=0)


def column_map(fringes: np.ndarray, cue: np.ndarray | None, periods: int, width: float, params: DecodeParams):
    """Per-pixel unwrapped column and its status (steps 1 and 2 of the module docstring).

    fringes, cue : (N, H, W) images (cue None for one period); periods : F; width : the
    projector's columns (or rows, for a row code). Returns u (H, W) float32 (NaN where invalid),
    phase φ, modulation M, ratio M / A, top A + M (all (H, W) float32) and status (H, W) uint8
    (255 invalid, 0 kept, else 1 + index into ``phase_decode.REJECT_REASONS``).
    """
    scale = params.scale(fringes.dtype)
    phi, amp, mean, peak = phase_sums(fringes)
    two_pi = np.float32(2 * math.pi)
    period = np.float32(width / periods)
    if cue is not None and periods > 1:
        phi_cue, _, _, peak_cue = phase_sums(cue)
        peak = np.maximum(peak, peak_cue)
        ahead = np.float32(periods) * phi_cue - phi
        order = np.rint(ahead / two_pi)
        miss = np.abs(ahead - two_pi * order) / two_pi  # cue against fringe, in fine periods
        u = period * (order + phi / two_pi)
    else:
        miss = np.zeros_like(phi)
        u = period * (phi / two_pi)
    u = u.astype(np.float32)
    ratio = (amp / np.maximum(mean, np.float32(1e-3))).astype(np.float32)
    status = np.zeros(phi.shape, np.uint8)
    status[peak >= params.saturation_level * scale] = 1
    status[(status == 0) & (miss > params.phase_max_code_error)] = 3
    status[(status == 0) & ((u < -0.5) | (u > width - 0.5))] = 4
    invalid = ~(2 * amp >= params.phase_min_contrast * scale)
    status[invalid] = 255
    u[invalid] = np.nan
    return u, phi, amp, ratio, (mean + amp).astype(np.float32), status


def decode_fringes(
    fringes: np.ndarray,
    cue: np.ndarray | None,
    periods: int,
    width: int,
    params: DecodeParams | None = None,
    threads: int = 2,
) -> Observations:
    """Pixel observations of one view (steps 1–3 of the module docstring).

    fringes, cue : (N, H, W) uint8/uint16 (cue None without one); periods : F; width : the
    projector's columns. Returns ``Observations`` of kind ``pixel``.
    """
    from pipeline.patterns.phase_decode import pixel_observations

    params = params or DecodeParams()
    u, phase, modulation, ratio, top, status = column_map(fringes, cue, periods, float(width), params)
    u = np.where(np.isfinite(u), u, np.float32(0)).astype(np.float32)
    # The quality is the visibility, clipped to [0, 1]; the grey value the fringes' peak A + M.
    return pixel_observations(u, phase, modulation, ratio, top, status, params, threads)
