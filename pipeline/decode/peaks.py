"""The tests of a view's line peaks and the estimator's input, in one compiled pass.

Once the eight line images are in, every pixel holds at most one peak: the brightest
of the shift images that had a strong local maximum there (``label`` = 1 + its shift).
:func:`band_peaks` walks a rectangle of those maps once and, per peak, applies the
tests that need no Gray code, in order (a peak counts under the first it fails):

1. ``not_dominant``: the kept peak must be the brightest shift image at the pixel and,
   black subtracted, brighter than the second brightest and at least ``min_dominance``
   times it (to the grey level);
2. ``near_invalid``: the estimator's window must lie on valid pixels of smooth contrast;
3. ``saturated``: the peak sample must stay below the saturation level.

For each peak that passes it writes the pixel, its quality (how far the line rises above
every other shift image, over the contrast, in 1/255 steps) and the estimator's window
of ``2R + 1`` samples, each ``(line − black) / (white − black)``: normalised so that
albedo, shading and vignetting do not tilt the profile, which pulled every centre toward
the brighter side by σ² · d ln(W − B)/dx (measured: a (−8, −1, −2) µm offset of whole
clouds on the virtual rig). Normalising only these samples, instead of whole line
images, saves two full-frame passes per line image.

Differences of samples are floored at 0, as OpenCV's saturating operations on the
8/16-bit images would give them; quality is rounded half to even and capped.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from pipeline.jit import kernel

#: Order of the counts in ``BandPeaks.rejected``.
TESTS = ("not_dominant", "near_invalid", "saturated")


@dataclass
class BandPeaks:
    """Peaks of one rectangle that passed :data:`TESTS`, in row-major order.

    x, row : (n,) int32 pixel column and row; idx : (n,) int64 flat pixel index;
    label : (n,) uint8, 1 + shift; quality : (n,) uint8 or uint16, in 1/255 steps
    (255 = the full contrast; may exceed 255 for 16-bit images); window : (n, 2R + 1)
    float32 normalised samples; rejected : counts per name of :data:`TESTS`.
    """

    x: np.ndarray
    row: np.ndarray
    idx: np.ndarray
    label: np.ndarray
    quality: np.ndarray
    window: np.ndarray
    rejected: dict[str, int]


class PeakMaps(NamedTuple):
    """The per-pixel maps :func:`_band_peaks` reads (one compiled argument, built by name).

    label : (H, W) uint8; peak_value, first, second, black, contrast : (H, W) image dtype;
    window_valid : (H, W) uint8; lines : (8, H * W) image dtype (the line images, flat);
    black_flat, contrast_flat : (H * W,) flat views of black and contrast;
    valid_flat : (H * W,) uint8, non-zero where the pixel has enough contrast;
    white_flat : (H * W,) image dtype, the white image; line_sum_flat : (H * W,) signed, the
    sum of the eight line images minus eight black (the contrast, measured without white:
    it divides the profile where white reaches the saturation level).
    """

    label: np.ndarray
    peak_value: np.ndarray
    first: np.ndarray
    second: np.ndarray
    black: np.ndarray
    contrast: np.ndarray
    window_valid: np.ndarray
    lines: np.ndarray
    black_flat: np.ndarray
    contrast_flat: np.ndarray
    valid_flat: np.ndarray
    white_flat: np.ndarray
    line_sum_flat: np.ndarray


class PeakTests(NamedTuple):
    """The limits of the tests: dominance factor, saturation and full scale (image units),
    the estimator's window radius (samples each side) and how many of them ``window_valid``
    vouches for (``required``); samples beyond that are NaN where their pixel is invalid,
    past the image's edge, or of a contrast under ``min_ratio`` times the peak's (and so
    is every sample farther out). A peak short of ``min_dominance`` is still dominant when it
    rises above the second brightest image by ``k_noise`` times the noise of that
    difference, ``sqrt(noise_gain · (peak + second) + noise_floor)`` (image units: shot
    noise grows with the signal; a wide line's neighbour column is nearly as bright, yet the
    line is decided where the difference is well above the noise). Every peak must rise above
    black by at least ``k_floor`` times its own noise, ``sqrt(noise_gain · (peak + black) +
    noise_floor)`` (0: no such test): in the dim, noisy parts of a view the factor alone passes
    noise maxima over a near-black second image, and the Gray code there passes a random column
    5 times in 8."""

    min_dominance: float
    saturation: float
    full: float
    radius: int
    required: int
    min_ratio: float
    noise_gain: float
    noise_floor: float
    k_noise: float
    k_floor: float


class PeakOutputs(NamedTuple):
    """Where :func:`_band_peaks` writes: x, row (n_max,) int32; quality (n_max,) image dtype;
    window (n_max, 2R + 1) float32; counts (len(TESTS),) int64."""

    x: np.ndarray
    row: np.ndarray
    quality: np.ndarray
    window: np.ndarray
    counts: np.ndarray


def band_peaks(
    rows: slice,
    cols: slice,
    *,
    label: np.ndarray,
    peak_value: np.ndarray,
    first: np.ndarray,
    second: np.ndarray,
    black: np.ndarray,
    contrast: np.ndarray,
    window_valid: np.ndarray,
    lines: np.ndarray,
    min_dominance: float,
    saturation: float,
    radius: int,
    capacity: int,
    valid: np.ndarray | None = None,
    required: int | None = None,
    min_ratio: float = 0.6,
    noise_gain: float = 0.0,
    noise_floor: float = 0.0,
    k_noise: float = 0.0,
    white: np.ndarray | None = None,
    line_sum: np.ndarray | None = None,
    k_floor: float = 0.0,
) -> BandPeaks:
    """Test the peaks in ``[rows, cols]`` and gather what the estimator needs.

    label : (H, W) uint8, 1 + shift of the kept peak, 0 where none.
    peak_value, first, second : (H, W) image dtype: the kept peak's sample, the brightest
        and the second brightest shift image per pixel.
    black, contrast : (H, W) image dtype, black and white minus black.
    window_valid : (H, W) uint8, non-zero where the estimator window may be read.
    lines : (8, H, W) image dtype, the line-shift images (read only around peaks).
    min_dominance : the dominance factor; saturation : the saturation level (image units).
    radius : estimator samples each side of the peak; capacity : at least the number of
        peaks in the rectangle (sizes the outputs).
    valid, required, min_ratio : (H, W) uint8 valid pixels, and the samples each side that
        ``window_valid`` vouches for (default all); outer samples are checked one by one
        (:class:`PeakTests`).
    noise_gain, noise_floor, k_noise : the noise model of the dominance test's second
        chance (:class:`PeakTests`); k_noise 0 turns it off. k_floor : the least rise of every
        peak above black, in sigmas of its own noise (0: none).
    white, line_sum : (H, W) the white image and the black-subtracted sum of the line images;
        samples whose white reaches ``saturation`` are divided by line_sum (default: contrast
        everywhere).
    """
    h, w = label.shape
    required = radius if required is None else int(required)
    if valid is None:
        valid = window_valid
    if white is None or line_sum is None:
        white = np.zeros_like(peak_value)  # never saturated
        line_sum = contrast
    n_max = max(int(capacity), 0)
    outputs = PeakOutputs(
        x=np.empty(n_max, np.int32),
        row=np.empty(n_max, np.int32),
        quality=np.empty(n_max, peak_value.dtype),
        window=np.empty((n_max, 2 * radius + 1), np.float32),
        counts=np.zeros(len(TESTS), np.int64),
    )
    maps = PeakMaps(
        label=label,
        peak_value=peak_value,
        first=first,
        second=second,
        black=black,
        contrast=contrast,
        window_valid=window_valid,
        lines=lines.reshape(lines.shape[0], h * w),
        black_flat=black.reshape(h * w),
        contrast_flat=contrast.reshape(h * w),
        valid_flat=valid.reshape(h * w),
        white_flat=white.reshape(h * w),
        line_sum_flat=line_sum.reshape(h * w),
    )
    tests = PeakTests(
        min_dominance=float(min_dominance),
        saturation=float(saturation),
        full=float(np.iinfo(peak_value.dtype).max),
        radius=int(radius),
        required=required,
        min_ratio=float(min_ratio),
        noise_gain=float(noise_gain),
        noise_floor=float(noise_floor),
        k_noise=float(k_noise),
        k_floor=float(k_floor),
    )
    n = _band_peaks(rows.start, rows.stop, cols.start, cols.stop, maps, tests, outputs)
    x, row = outputs.x[:n], outputs.row[:n]
    idx = row.astype(np.int64) * w + x
    return BandPeaks(
        x=x,
        row=row,
        idx=idx,
        label=label.ravel().take(idx),
        quality=outputs.quality[:n],
        window=outputs.window[:n],
        rejected={name: int(c) for name, c in zip(TESTS, outputs.counts)},
    )


@kernel(inline="always")
def _normalised(plane, black_flat, contrast_flat, white_flat, line_sum_flat, p, saturation):  # pragma: no cover
    """(line − black) / contrast at flat pixel p; where white clips, over the lines' sum."""
    f = np.float32(np.int64(plane[p]) - np.int64(black_flat[p]))
    if np.float64(white_flat[p]) >= saturation and line_sum_flat[p] > 0:
        return f / np.float32(line_sum_flat[p])
    return f / np.float32(contrast_flat[p])


@kernel
def _band_peaks(r0, r1, c0, c1, maps, tests, out):  # pragma: no cover
    label, peak_value, first, second = maps.label, maps.peak_value, maps.first, maps.second
    black, contrast, window_valid, lines = maps.black, maps.contrast, maps.window_valid, maps.lines
    black_flat, contrast_flat, valid_flat = maps.black_flat, maps.contrast_flat, maps.valid_flat
    min_dominance, saturation, full, radius = tests.min_dominance, tests.saturation, tests.full, tests.radius
    required, min_ratio = tests.required, tests.min_ratio
    white_flat, line_sum_flat = maps.white_flat, maps.line_sum_flat
    noise_gain, noise_floor, k_noise = tests.noise_gain, tests.noise_floor, tests.k_noise
    k_floor = tests.k_floor
    x, row, quality, window, counts = out.x, out.row, out.quality, out.window, out.counts
    w = label.shape[1]
    n = 0
    for r in range(r0, r1):
        for c in range(c0, c1):
            k = label[r, c]
            if k == 0:
                continue
            peak = np.int64(peak_value[r, c])
            b = np.int64(black[r, c])
            if peak < np.int64(first[r, c]):
                counts[0] += 1
                continue
            f_peak = max(peak - b, 0)
            f_other = max(np.int64(second[r, c]) - b, 0)
            # To the grey level, and strictly brighter: two shift images equally bright
            # here leave the line undecidable (and which of them was kept would depend
            # on the order the images arrived in).
            if f_peak <= f_other:
                counts[0] += 1
                continue
            sigma_f = np.sqrt(noise_gain * np.float64(peak + b) + noise_floor)
            if k_floor > 0 and f_peak < k_floor * sigma_f:
                counts[0] += 1
                continue
            if f_peak < min(np.rint(f_other * min_dominance), full):
                second_chance = k_noise > 0 and (f_peak - f_other) >= k_noise * np.sqrt(
                    noise_gain * np.float64(peak + np.int64(second[r, c])) + noise_floor
                )
                if not second_chance:
                    counts[0] += 1
                    continue
            if window_valid[r, c] == 0:
                counts[1] += 1
                continue
            if peak >= saturation:
                counts[2] += 1
                continue
            x[n] = c
            row[n] = r
            cr = np.float64(contrast[r, c])
            quality[n] = min(np.rint((f_peak - f_other) * 255.0 / cr), full) if cr > 0 else 0
            flat = r * w + c
            plane = lines[k - 1]
            for j in range(-required, required + 1):
                p = flat + j
                window[n, radius + j] = _normalised(
                    plane, black_flat, contrast_flat, white_flat, line_sum_flat, p, saturation
                )
            # Outer samples, outward from the vouched ones, while they stay usable.
            low = min_ratio * cr
            for side in (-1, 1):
                ok = True
                for j in range(required + 1, radius + 1):
                    cc = c + side * j
                    p = flat + side * j
                    if ok and (cc < 0 or cc >= w or valid_flat[p] == 0 or np.float64(contrast_flat[p]) < low):
                        ok = False
                    if ok:
                        window[n, radius + side * j] = _normalised(
                            plane, black_flat, contrast_flat, white_flat, line_sum_flat, p, saturation
                        )
                    else:
                        window[n, radius + side * j] = np.nan
            n += 1
    return n


def column_pitch_px(label: np.ndarray, row_step: int = 16, n_shifts: int = 8) -> float:
    """Camera pixels per projector column along the rows, from the kept line peaks.

    label : (H, W) uint8, 1 + shift of the kept peak (0 none). Consecutive peaks of one
    shift image on a row lie ``n_shifts`` columns apart: the median of those gaps over
    every ``row_step``-th row, over ``n_shifts``. NaN with too few peaks.
    """
    rows = label[::row_step]
    r, c = np.nonzero(rows)
    if r.size < 100:
        return float("nan")
    lab = rows[r, c]
    order = np.lexsort((c, lab, r))
    r, c, lab = r[order], c[order], lab[order]
    same = (r[1:] == r[:-1]) & (lab[1:] == lab[:-1])
    gaps = np.diff(c)[same]
    gaps = gaps[gaps > 0]
    return float(np.median(gaps)) / n_shifts if gaps.size >= 50 else float("nan")


def dominance_for_pitch(pitch_px: float, sharp: float, unresolved: float = 1.25) -> float:
    """The dominance factor a view's column pitch asks for.

    Where a projector column spans 2 camera pixels or more, a line and its neighbouring
    column's line are apart in the image, and being strictly brighter (``sharp``) decides
    which one a peak is. At 1 pixel or less they share pixels and only a clear margin
    (``unresolved``, the 2010 decoder's 1.25) keeps noise from picking the wrong line;
    linear in between. NaN (too few peaks to measure) gives ``unresolved``.
    """
    if not np.isfinite(pitch_px):
        return max(sharp, unresolved)
    t = float(np.clip(pitch_px - 1.0, 0.0, 1.0))
    return max(sharp, unresolved + t * (sharp - unresolved))


def assign_columns(shift: np.ndarray, gray: np.ndarray) -> np.ndarray:
    """Projector column of line peaks: ``shift + 8 m`` nearest to the Gray column.

    shift : (n,) int, line-shift index k 0 … 7 of each peak.
    gray : (n,) int, Gray-decoded column at each peak.
    Returns (n,) int32 columns c with c ≡ k (mod 8) and -4 <= c - gray <= 3.
    """
    shift, gray = np.broadcast_arrays(np.asarray(shift, np.int32), np.asarray(gray, np.int32))
    out = np.empty(shift.shape, np.int32)
    _line_columns(shift.ravel(), gray.ravel(), out.reshape(-1))
    return out


@kernel(inline="always")
def _line_column(shift, gray):  # pragma: no cover - compiled
    # c - gray = ((k - gray + 4) mod 8) - 4, in -4 … 3: an error of the Gray code up to
    # three columns either way still gives the right line.
    return gray + ((shift - gray + 4) & 7) - 4


@kernel
def _line_columns(shift, gray, out):  # pragma: no cover - compiled
    for i in range(out.shape[0]):
        out[i] = _line_column(shift[i], gray[i])


#: Reasons :func:`peak_columns` can give, in the order tested (0 = none: the peak is kept).
COLUMN_TESTS = ("code_offset", "column_range", "bad_profile")


def peak_columns(
    idx: np.ndarray,
    label: np.ndarray,
    row: np.ndarray,
    delta: np.ndarray,
    code: np.ndarray,
    gray_lut: np.ndarray,
    projector_width: int,
    max_code_offset: int,
    max_offset: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Projector columns of peaks from the Gray code, and the tests that need them.

    idx : (n,) int64 flat pixel index; label : (n,) 1 + shift; row : (n,) int32;
    delta : (n,) float32 sub-pixel offsets; code : (H, W) uint16 Gray code words;
    gray_lut : (1024,) int32 word → column. A line of shift k is column ``k + 8 m``
    nearest the Gray column (:func:`assign_columns`).
    Returns column (n,) int32, key (n,) int32 = row · projector_width + column, and
    reason (n,) uint8: 0 kept, else 1 + the index in :data:`COLUMN_TESTS` of the first
    test failed (Gray and line columns more than ``max_code_offset`` apart, a column
    outside the projector, an offset beyond ``max_offset`` or NaN).
    """
    n = len(idx)
    column, key, reason = np.empty(n, np.int32), np.empty(n, np.int32), np.empty(n, np.uint8)
    _peak_columns(
        idx,
        label,
        row,
        delta,
        code.reshape(-1),
        gray_lut,
        int(projector_width),
        int(max_code_offset),
        float(max_offset),
        column,
        key,
        reason,
    )
    return column, key, reason


@kernel
def _peak_columns(
    idx, label, row, delta, code, lut, width, max_code_offset, max_offset, column, key, reason
):  # pragma: no cover - compiled
    for i in range(idx.shape[0]):
        gray = np.int32(lut[code[idx[i]]])
        c = _line_column(np.int32(label[i]) - 1, gray)  # label is shift + 1
        column[i] = c
        key[i] = np.int32(row[i]) * width + c  # int32: rows * columns < 2**31
        if abs(c - gray) > max_code_offset:
            reason[i] = 1
        elif c < 0 or c >= width:
            reason[i] = 2
        elif not abs(delta[i]) <= max_offset:  # NaN fails too
            reason[i] = 3
        else:
            reason[i] = 0


def observation_arrays(
    keep: np.ndarray,
    x: np.ndarray,
    row: np.ndarray,
    column: np.ndarray,
    delta: np.ndarray,
    quality: np.ndarray,
    idx: np.ndarray,
    white: np.ndarray,
) -> dict[str, np.ndarray]:
    """The outputs of the peaks ``keep`` (indices, in output order).

    x, row : (n,) int32 peak pixel; column : (n,) int32; delta : (n,) float32;
    quality : (n,) image dtype in 1/255 steps; idx : (n,) int64 flat pixel index;
    white : (H, W) the white image. Returns x = pixel + delta (float64), y (float64),
    column (int32), quality (float32, 1 = the full contrast, capped at 1) and white
    (float32, the white image at the peak pixel), each (len(keep),).
    """
    m = len(keep)
    out: dict[str, np.ndarray] = {
        "x": np.empty(m),
        "y": np.empty(m),
        "column": np.empty(m, np.int32),
        "quality": np.empty(m, np.float32),
        "white": np.empty(m, np.float32),
    }
    _observation_arrays(
        keep,
        x,
        row,
        column,
        delta,
        quality,
        idx,
        white.reshape(-1),
        out["x"],
        out["y"],
        out["column"],
        out["quality"],
        out["white"],
    )
    return out


@kernel
def _observation_arrays(
    keep, x, row, column, delta, quality, idx, white, out_x, out_y, out_column, out_quality, out_white
):  # pragma: no cover - compiled
    scale = np.float32(1 / 255)
    for j in range(keep.shape[0]):
        i = keep[j]
        out_x[j] = np.float64(x[i]) + np.float64(delta[i])
        out_y[j] = row[i]
        out_column[j] = column[i]
        out_quality[j] = min(np.float32(quality[i]) * scale, np.float32(1.0))
        out_white[j] = white[idx[i]]
