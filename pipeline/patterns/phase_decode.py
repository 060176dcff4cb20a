"""Decoding ``phase-gray``: every camera pixel's sub-pixel projector column.

Per pixel (``docs/pattern-sets.md`` has the method and its figures):

1. **Wrapped phase** from the N fringes: ``S = Σ I_k sin(2πk/N)``, ``C = Σ I_k cos(2πk/N)``,
   ``φ = atan2(S, C)``, modulation ``M = 2/N · |(S, C)|``. The projector's response (gamma)
   distorts the sinusoids; its harmonics h alias into the phase only where ``h ≡ ±1 (mod N)``,
   so N ≥ 6 keeps them out up to the 5th, and what is left (and the staircase of the
   projector's pixels, whose error has the period of a column) is a function of ``φ`` alone:
   learned from the view's own data (step 4) and subtracted.
2. **Unwrapping** by the Gray code, which goes one bit finer than the period: it gives the
   half period ``g`` the pixel lies in, so the coarse column ``g·P/2 + P/4`` is within P/4 of
   the truth, and the fringe order is ``m = round((g·P/2 + P/4 − P·φ/2π) / P)``. A Gray bit
   read wrong at a stripe edge moves the coarse column by P/2 at most, which still rounds
   to the right order. ``u = P · (m + φ/2π)``. Rejected: ``saturated`` (a fringe sample at
   the camera's clipping level), ``low_modulation`` (``M / (W − B)`` under a fraction of
   the view's median: blurred, mixed or stray-lit pixels), ``code_disagreement`` (the
   coarse column and ``u`` differ by more than ``max_code_error`` of a period: the code and
   the phase disagree, e.g. a Gray bit wrong away from its edge), ``column_range``.
3. **The 3 × 3 estimator**: the unwrapped column is a smooth function of the pixel on one
   surface, its noise independent from pixel to pixel. A plane ``u = a + b·dx + c·dy`` is
   fitted to the pixel and its 8 neighbours, robustly: started from medians, neighbours
   whose residual exceeds ``k σ`` (σ the pixel's own noise, ``κ / M`` with κ measured on
   the view) are dropped and the plane refitted. The pixel keeps ``a`` where at least 5
   samples, itself among them, agree (5 points of a 3 × 3 grid never lie on a line) and
   agreeing samples lie on both sides of it along both axes (no extrapolation); otherwise
   it is rejected as ``inconsistent`` (depth edges, occlusions, mixed pixels). Nothing
   wider than 3 × 3 is used.
4. **Phase-error table**: the mean residual of the whole agreeing windows' fits by wrapped
   phase (64 bins) is the systematic error of step 1; the fit being linear in its samples,
   each fit is corrected by the mean of the table over its window's samples.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from pipeline.decode.images import iter_view_images
from pipeline.decode.observations import Observations
from pipeline.decode.params import DecodeParams
from pipeline.jit import kernel
from pipeline.parallel import run_parallel, split_range

#: Reasons a valid pixel gives no observation, in the order they are tested.
REJECT_REASONS = ("saturated", "low_modulation", "code_disagreement", "column_range", "inconsistent")
_OK = 0
_INVALID = 255

#: Bins of the phase-error table over one period of the wrapped phase.
PHASE_BINS = 64

#: Whether the phase-error table of step 4 is learned and applied.
PHASE_TABLE = True

#: Samples (the pixel included) of the 3 × 3 window that must agree with the fitted plane.
MIN_WINDOW_SAMPLES = 5


class PhaseDecoder:
    """Decoder of one ``phase-gray`` view: ``add`` the images in any order, then ``finish``.

    codec : the ``PhaseGray`` pattern set; shape : (H, W) camera pixels; params : DecodeParams.
    The images are held until ``finish`` (one byte a pixel each, two for 16-bit), which reads
    each once, a row at a time, in row bands (:func:`_unwrap`); no full-image sums are
    written. Working memory besides the images: the per-pixel results (about 17 bytes a
    pixel).
    """

    def __init__(self, codec, shape: tuple[int, int], params: DecodeParams, threads: int = 2):
        self.codec, self.params, self.threads = codec, params, max(1, int(threads))
        self.shape = (int(shape[0]), int(shape[1]))
        self.images: list[np.ndarray | None] = [None] * codec.image_count

    def add(self, index: int, image: np.ndarray) -> None:
        """Image ``index`` (file order) of the view: (H, W) uint8 or uint16."""
        if image.shape != self.shape:
            raise ValueError(f"image {index} is {image.shape}, expected {self.shape}")
        if not 0 <= index < self.codec.image_count or self.images[index] is not None:
            raise ValueError(f"image {index} given twice or not of the pattern set")
        held = next((im for im in self.images if im is not None), None)
        if held is not None and image.dtype != held.dtype:
            raise ValueError(f"image {index} is {image.dtype}, the others {held.dtype}")
        self.images[index] = np.ascontiguousarray(image)

    def finish(self) -> Observations:
        missing = [i for i, im in enumerate(self.images) if im is None]
        if missing:
            raise ValueError(f"images {missing} of the view were not given")
        return decode_images(self.codec, [im for im in self.images if im is not None], self.params, self.threads)


def fringe_weights(steps: int) -> tuple[np.ndarray, np.ndarray]:
    """sin(2πk/N), cos(2πk/N) for k = 0 … N − 1: (N,) float32 each (fringe k's weights in S, C)."""
    k = np.arange(steps)
    return (
        np.array([math.sin(2 * math.pi * i / steps) for i in k], np.float32),
        np.array([math.cos(2 * math.pi * i / steps) for i in k], np.float32),
    )


def decode_images(codec, images: Sequence[np.ndarray], params: DecodeParams, threads: int = 2) -> Observations:
    """The observations of one view (see the module docstring).

    images : the view's image_count (H, W) images in file order (white, black, the N
    fringes, the Gray bits from the highest), uint8 or uint16, one dtype.
    """
    white, black = images[0], images[1]
    h, w = white.shape
    scale = params.scale(white.dtype)
    P = float(codec.period)
    u = np.empty((h, w), np.float32)
    modulation = np.empty((h, w), np.float32)
    phase = np.empty((h, w), np.float32)
    ratio = np.empty((h, w), np.float32)
    status = np.empty((h, w), np.uint8)
    bands = split_range(h, threads)

    fringes = _image_list(images[2 : 2 + codec.steps])
    bits = _image_list(images[2 + codec.steps :])
    sin_k, cos_k = fringe_weights(codec.steps)

    def first(band):
        _unwrap(
            white,
            black,
            fringes,
            bits,
            sin_k,
            cos_k,
            np.float32(2.0 / codec.steps),
            P,
            np.float32(params.phase_min_contrast * scale),
            np.float32(params.saturation_level * scale),
            np.float32(params.phase_max_code_error * P),
            np.float32(codec.projector_width - 0.5),
            band[0],
            band[1],
            u,
            phase,
            ratio,
            modulation,
            status,
        )

    run_parallel(first, bands, threads, "p3d-phase")
    return pixel_observations(u, phase, modulation, ratio, white, status, params, threads)


def pixel_observations(
    u, phase, modulation, ratio, white, status, params: DecodeParams, threads: int = 2
) -> Observations:
    """Steps 2–4 of the module docstring on a view's per-pixel columns: the modulation test, the
    robust 3 × 3 fits, the kept pixels. Shared by every phase-measuring set (``fringe_decode``).

    u, phase, modulation, ratio : (H, W) float32 (u finite wherever status is not invalid);
    white : (H, W), the grey value kept per point; status : (H, W) uint8, 255 invalid, 0 kept,
    else 1 + index into :data:`REJECT_REASONS` (updated in place). Returns ``Observations`` of
    kind ``pixel``.
    """
    h, w = u.shape
    bands = split_range(h, threads)
    sub = status[::4, ::4]
    rejected = {r: 0 for r in REJECT_REASONS}
    if (sub != _INVALID).any():
        # Modulation relative to the view's own: the median over a subsample of valid pixels.
        sample = ratio[::4, ::4][sub != _INVALID]
        floor = np.float32(params.phase_min_modulation * float(np.median(sample))) if sample.size else 0.0
        _modulation_test(ratio, floor, np.float32(params.phase_min_local_modulation), status)

    if params.phase_window == "1x1":
        fitted, used = u, np.full((h, w), 9, np.uint8)
    else:
        fitted, used = _fit_view(u, phase, modulation, status, params, bands, threads)

    xs, ys, col, quality, grey, counts = _outputs(status, fitted, used, ratio, white, bands, threads)
    for i, reason in enumerate(REJECT_REASONS, start=1):
        rejected[reason] = int(counts[i])
    preview_step = 8
    preview = np.where(
        status[::preview_step, ::preview_step] == _OK, np.rint(u[::preview_step, ::preview_step]), -1
    ).astype(np.int16)
    return Observations(
        x=xs,
        y=ys,
        column=col,
        quality=quality,
        white=grey,
        image_shape=(h, w),
        rejected=rejected,
        valid_pixels=int(counts.sum() - counts[_INVALID]),
        column_preview=preview,
        preview_step=preview_step,
        kind="pixel",
    )


def _outputs(status, fitted, used, ratio, white, bands, threads):
    """Kept pixels (status OK, fitted by at least :data:`MIN_WINDOW_SAMPLES` samples) in (row, x)
    order: x, y (float64), column (float64), quality (clipped ratio), white (float32); and
    counts (256,) int64 of the pixels by status (``inconsistent`` marked where the fit
    failed). Two passes over the row bands in parallel: count, then fill each band's share."""
    inconsistent = np.uint8(REJECT_REASONS.index("inconsistent") + 1)
    band_counts = np.zeros((len(bands), 256), np.int64)
    run_parallel(
        lambda i: _mark_and_count(
            status, used, np.uint8(MIN_WINDOW_SAMPLES), inconsistent, bands[i][0], bands[i][1], band_counts[i]
        ),
        range(len(bands)),
        threads,
        "p3d-phase",
    )
    kept = band_counts[:, _OK]
    n = int(kept.sum())
    starts = np.concatenate([[0], np.cumsum(kept)[:-1]])
    xs, ys, col = np.empty(n), np.empty(n), np.empty(n)
    quality, grey = np.empty(n, np.float32), np.empty(n, np.float32)
    run_parallel(
        lambda i: _fill(
            status, fitted, ratio, white, bands[i][0], bands[i][1], int(starts[i]), xs, ys, col, quality, grey
        ),
        range(len(bands)),
        threads,
        "p3d-phase",
    )
    return xs, ys, col, quality, grey, band_counts.sum(axis=0)


@kernel
def _mark_and_count(status, used, min_used, inconsistent, row_start, row_stop, counts) -> None:
    """Rows row_start … row_stop − 1: kept pixels fitted by fewer than ``min_used`` samples
    become ``inconsistent``; counts (256,) += the pixels by status."""
    w = status.shape[1]
    for y in range(row_start, row_stop):
        for x in range(w):
            if status[y, x] == 0 and used[y, x] < min_used:
                status[y, x] = inconsistent
            counts[status[y, x]] += 1


@kernel
def _fill(status, fitted, ratio, white, row_start, row_stop, start, xs, ys, col, quality, grey) -> None:
    """The kept pixels of rows row_start … row_stop − 1, written from index ``start`` on."""
    w = status.shape[1]
    i = start
    for y in range(row_start, row_stop):
        for x in range(w):
            if status[y, x] == 0:
                xs[i] = x
                ys[i] = y
                col[i] = fitted[y, x]
                q = ratio[y, x]
                quality[i] = 0.0 if q < 0.0 else (1.0 if q > 1.0 else q)
                grey[i] = white[y, x]
                i += 1


def _fit_view(u, phase, modulation, status, params: DecodeParams, bands, threads):
    """Steps 3 and 4 of the module docstring: the robust 3 × 3 fits with the noise scale and the
    phase-error table measured on the view.
    Returns fitted (H, W) float32 and used (H, W) uint8, the samples that agree with each
    pixel's plane (0 where it has none)."""
    h, w = u.shape
    # Noise scale κ (σ_u = κ / M): from pixels whose whole window is valid, the centre's
    # deviation from the window mean (a plane's value at the centre) times its modulation.
    kappa = _noise_scale(u[::2], modulation[::2], status[::2])
    if not np.isfinite(kappa) or kappa <= 0:
        kappa = 1e-3
    # Each sample's tolerance: k σ with σ = κ / M.
    tol = np.empty_like(modulation)
    k_sigma = np.float32(params.phase_outlier_sigma * kappa)
    run_parallel(lambda band: _tolerance(modulation, k_sigma, band[0], band[1], tol), bands, threads, "p3d-phase")
    fitted = np.empty_like(u)
    residual = np.empty_like(u)
    used = np.empty((h, w), np.uint8)

    def fit(band):
        a, b = band
        _fit3x3(u, tol, status, a, b, fitted, residual, used)

    run_parallel(fit, bands, threads, "p3d-phase")
    if PHASE_TABLE:
        # Phase-error table: mean residual (pixel − its fitted plane) by wrapped phase, over
        # the pixels whose whole window agreed.
        sums, counts = _table_sums(phase, residual, used, PHASE_BINS)
        if counts.sum() >= 20 * PHASE_BINS:
            table = np.where(counts > 0, sums / np.maximum(counts, 1), 0.0)
            # The fits average a pixel's error with its neighbours' (other phases): the table
            # holds the error less its mean over a window; its own mean is a shift of every
            # column, which the table cannot see, so it is removed.
            table = (table - table.mean()).astype(np.float32)
            # The fit is linear in the samples: the fit of the corrected samples is the fit
            # less the fit of the corrections, which over a window of small, smooth
            # corrections is their mean over the window's samples.

            def correct(band):
                _correct(fitted, phase, status, used, table, band[0], band[1])

            run_parallel(correct, bands, threads, "p3d-phase")
    return fitted, used


@kernel
def _tolerance(modulation, k_sigma, row_start, row_stop, tol) -> None:
    """Rows row_start … row_stop − 1: tol = k_sigma / max(modulation, 1e-3), float32 (each
    sample's largest accepted residual, k σ with σ = κ / M)."""
    w = modulation.shape[1]
    least = np.float32(1e-3)
    for y in range(row_start, row_stop):
        for x in range(w):
            m = modulation[y, x]
            tol[y, x] = k_sigma / (m if m > least else least)


@kernel
def _table_sums(phase, residual, used, bins):
    """Sums and counts of the residuals of whole agreeing windows by phase bin."""
    h, w = phase.shape
    sums = np.zeros(bins, np.float64)
    counts = np.zeros(bins, np.int64)
    scale = bins / (2.0 * np.pi)
    for y in range(h):
        for x in range(w):
            if used[y, x] >= 8:
                k = int(phase[y, x] * scale)
                if k >= bins:
                    k = bins - 1
                sums[k] += residual[y, x]
                counts[k] += 1
    return sums, counts


#: Rows of table values :func:`_correct` holds at a time (its window needs one more above
#: and below): small enough to stay in cache, large enough that the extra rows cost little.
CORRECT_CHUNK_ROWS = 32


@kernel
def _correct(fitted, phase, status, used, table, row_start, row_stop) -> None:
    """Rows row_start … row_stop − 1: fitted −= the mean over the pixel's 3 × 3 window (kept
    samples) of the table's value at each sample's phase (linear between bin centres,
    periodic). Each kept pixel's table value is computed once, for a chunk of rows at a time
    (:data:`CORRECT_CHUNK_ROWS` and one row either side, float64), then summed in window order:
    the same sums as evaluating the table nine times per pixel."""
    h, w = phase.shape
    n = table.size
    scale = n / (2.0 * np.pi)
    chunk = CORRECT_CHUNK_ROWS
    values = np.zeros((chunk + 2, w), np.float64)
    for y0 in range(row_start, row_stop, chunk):
        y1 = min(y0 + chunk, row_stop)
        top = max(y0 - 1, 0)
        bottom = min(y1 + 1, h)
        for yy in range(top, bottom):  # the table's value at every kept sample (0 elsewhere)
            row = values[yy - top]
            for xx in range(w):
                if status[yy, xx] != 0:
                    row[xx] = 0.0
                    continue
                t = phase[yy, xx] * scale - 0.5
                i0 = int(np.floor(t))
                f = t - i0
                row[xx] = table[i0 % n] * (1.0 - f) + table[(i0 + 1) % n] * f
        for y in range(y0, y1):
            for x in range(w):
                if used[y, x] == 0:
                    continue
                s = 0.0
                m = 0
                if used[y, x] == 9:  # a whole agreeing window (most): every sample is kept
                    for yy in range(y - 1, y + 2):
                        for xx in range(x - 1, x + 2):
                            s += values[yy - top, xx]
                    fitted[y, x] -= s / 9
                    continue
                for yy in range(max(y - 1, 0), min(y + 2, h)):
                    for xx in range(max(x - 1, 0), min(x + 2, w)):
                        if status[yy, xx] != 0:
                            continue
                        s += values[yy - top, xx]
                        m += 1
                if m:
                    fitted[y, x] -= s / m


def _noise_scale(u, modulation, status) -> float:
    """κ such that a pixel's column noise is κ / M: 1.4826 · median |centre − window mean| · M,
    scaled from that deviation's spread to the pixel's own (√(81/72))."""
    d = _centre_deviation(u, modulation, status)
    d = d[np.isfinite(d)]
    if d.size < 100:
        return float("nan")
    return float(1.4826 * np.median(d) * math.sqrt(81.0 / 72.0))


@kernel
def _centre_deviation(u, modulation, status):
    h, w = u.shape
    out = np.full(h * w, np.nan, np.float32)
    n = 0
    for y in range(1, h - 1):
        for x in range(1, w - 1):
            full = True
            s = 0.0
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    if status[y + dy, x + dx] != 0:
                        full = False
                    s += u[y + dy, x + dx]
            if full:
                out[n] = abs(u[y, x] - s / 9.0) * modulation[y, x]
                n += 1
    return out[:n]


def _image_list(images: Sequence[np.ndarray]):
    """The images as a numba typed list (one compiled kernel for any count)."""
    from numba.typed import List

    out = List()
    for image in images:
        out.append(image)
    return out


@kernel
def _unwrap(
    white,
    black,
    fringes,
    bits,
    sin_k,
    cos_k,
    amp,
    P,
    min_contrast,
    saturation,
    max_code_error,
    last_column,
    row_start,
    row_stop,
    u,
    phase,
    ratio,
    modulation,
    status,
) -> None:
    """Rows row_start … row_stop − 1, per pixel: validity, the fringe sums, the Gray word,
    wrapped phase, modulation (grey levels) and its ratio to the contrast, fringe order,
    column and the first rejections (status 255 invalid, 0 kept, else 1 + index into
    REJECT_REASONS). The row's sums and Gray words are formed for every pixel (vectorised
    loops), the rest for the pixels with contrast only.

    fringes : N (H, W) images; bits : the Gray-bit images from the highest bit down;
    sin_k, cos_k : (N,) float32 fringe weights. The sums ``S = Σ sin_k · I_k``,
    ``C = Σ cos_k · I_k`` are float32, accumulated in fringe order. The truncated Gray
    word's binary value is the half period ``c >> (b − 1)``."""
    h, w = white.shape
    n = len(fringes)
    nb = len(bits)
    two_pi = 2.0 * math.pi
    # One row at a time: the sums, the brightest sample and the Gray word of the whole row
    # in tight loops over x (vectorised by the compiler, the row in cache), then the
    # per-pixel part for the valid pixels only.
    S_row = np.empty(w, np.float32)
    C_row = np.empty(w, np.float32)
    peak_row = np.empty(w, white.dtype)
    mid_row = np.empty(w, np.int32)
    code_row = np.empty(w, np.int64)
    for y in range(row_start, row_stop):
        wr = white[y]
        br = black[y]
        first = fringes[0][y]
        for x in range(w):
            S_row[x] = 0.0
            C_row[x] = 0.0
            peak_row[x] = first[x]
            mid_row[x] = np.int32(wr[x]) + np.int32(br[x])
            code_row[x] = 0
        for k in range(n):
            img = fringes[k][y]
            sk = sin_k[k]
            ck = cos_k[k]
            for x in range(w):
                fv = np.float32(img[x])
                S_row[x] += sk * fv
                C_row[x] += ck * fv
                if img[x] > peak_row[x]:
                    peak_row[x] = img[x]
        for j in range(nb):  # Gray bit: image > (white + black) / 2, exactly, in integers
            img = bits[j][y]
            for x in range(w):
                code_row[x] = (code_row[x] << 1) | (1 if 2 * np.int32(img[x]) > mid_row[x] else 0)
        for x in range(w):
            contrast = np.float32(wr[x]) - np.float32(br[x])
            if not contrast >= min_contrast:
                status[y, x] = 255
                u[y, x] = np.nan
                phase[y, x] = 0.0
                ratio[y, x] = 0.0
                modulation[y, x] = 0.0
                continue
            S = S_row[x]
            C = C_row[x]
            peak = peak_row[x]
            g = code_row[x]
            s = np.float64(S)
            c = np.float64(C)
            f = math.atan2(s, c)
            if f < 0.0:
                f += two_pi
            phase[y, x] = f
            m_abs = amp * math.sqrt(s * s + c * c)
            ratio[y, x] = m_abs / contrast
            modulation[y, x] = m_abs
            shift = 1
            while shift < 16:  # Gray → binary: prefix XOR of the higher bits
                g ^= g >> shift
                shift <<= 1
            coarse = g * (P * 0.5) + P * 0.25
            frac = f / two_pi
            order = math.floor((coarse - P * frac) / P + 0.5)
            col = P * (order + frac)
            u[y, x] = col
            if peak >= saturation:
                status[y, x] = 1
            elif abs(coarse - col) > max_code_error:
                status[y, x] = 3
            elif col < -0.5 or col > last_column:
                status[y, x] = 4
            else:
                status[y, x] = 0


@kernel
def _modulation_test(ratio, floor, local, status) -> None:
    """low_modulation where the ratio is under ``floor`` or under ``local`` times the largest
    ratio of its valid 8 neighbours (phasors of two surfaces mixed in one pixel cancel in
    part: the ratio drops where the pixel sees a depth edge)."""
    h, w = ratio.shape
    for y in range(h):
        for x in range(w):
            if status[y, x] != 0:
                continue
            r = ratio[y, x]
            if r < floor:
                status[y, x] = 2
                continue
            if local <= 0.0:
                continue
            best = 0.0
            for dy in range(-1, 2):
                yy = y + dy
                if yy < 0 or yy >= h:
                    continue
                for dx in range(-1, 2):
                    xx = x + dx
                    if xx < 0 or xx >= w or status[yy, xx] == 255:
                        continue
                    if ratio[yy, xx] > best:
                        best = ratio[yy, xx]
            if r < local * best:
                status[y, x] = 2


@kernel
def _fit3x3(u, tol, status, row_start, row_stop, fitted, residual, used) -> None:
    """The robust plane fit of every kept pixel of rows row_start … row_stop − 1 over its 3 × 3
    window (module docstring, step 3). tol : (H, W) each sample's largest accepted residual;
    fitted : the plane at the centre (NaN where none); residual : the centre's residual from
    the plane; used : samples that agree with it (0 where the centre itself does not).

    Most windows are whole and agree with their least-squares plane (whose centre value is
    then the window's mean): they take the short path; the others the robust one."""
    h, w = u.shape
    vals = np.empty(9, np.float64)
    dxs = np.empty(9, np.float64)
    dys = np.empty(9, np.float64)
    tols = np.empty(9, np.float64)
    inl = np.empty(9, np.bool_)
    tmp = np.empty(9, np.float64)
    scratch = np.empty(9, np.float64)
    for y in range(row_start, row_stop):
        for x in range(w):
            fitted[y, x] = np.nan
            residual[y, x] = 0.0
            used[y, x] = 0
            if status[y, x] != 0:
                continue
            if y >= 1 and y < h - 1 and x >= 1 and x < w - 1:
                whole = True
                s = 0.0
                sx = 0.0
                sy = 0.0
                for dy in range(-1, 2):
                    for dx in range(-1, 2):
                        if status[y + dy, x + dx] != 0:
                            whole = False
                        v = u[y + dy, x + dx]
                        s += v
                        sx += dx * v
                        sy += dy * v
                if whole:
                    a = s / 9.0
                    b = sx / 6.0
                    c = sy / 6.0
                    agree = True
                    for dy in range(-1, 2):
                        for dx in range(-1, 2):
                            if abs(u[y + dy, x + dx] - (a + b * dx + c * dy)) > tol[y + dy, x + dx]:
                                agree = False
                    if agree:
                        fitted[y, x] = a
                        residual[y, x] = u[y, x] - a
                        used[y, x] = 9
                        continue
            n = 0
            for dy in range(-1, 2):
                yy = y + dy
                if yy < 0 or yy >= h:
                    continue
                for dx in range(-1, 2):
                    xx = x + dx
                    if xx < 0 or xx >= w or status[yy, xx] != 0:
                        continue
                    vals[n] = u[yy, xx]
                    dxs[n] = dx
                    dys[n] = dy
                    tols[n] = tol[yy, xx]
                    n += 1
            if n < 5:
                continue
            # Robust start: gradients from the medians of the central differences, then the
            # offset from the median of the values less the gradient terms.
            gx = _median_pairs(u, status, y, x, h, w, True, tmp, scratch)
            gy = _median_pairs(u, status, y, x, h, w, False, tmp, scratch)
            for i in range(n):
                tmp[i] = vals[i] - gx * dxs[i] - gy * dys[i]
            a = _median(tmp, n, scratch)
            b = gx
            c = gy
            for _ in range(3):
                m = 0
                for i in range(n):
                    inl[i] = abs(vals[i] - (a + b * dxs[i] + c * dys[i])) <= tols[i]
                    if inl[i]:
                        m += 1
                if m < 5:
                    break
                # Least squares plane through the inliers (normal equations, 3 × 3).
                s1 = sx = sy = sxx = syy = sxy = sv = svx = svy = 0.0
                for i in range(n):
                    if inl[i]:
                        s1 += 1.0
                        sx += dxs[i]
                        sy += dys[i]
                        sxx += dxs[i] * dxs[i]
                        syy += dys[i] * dys[i]
                        sxy += dxs[i] * dys[i]
                        sv += vals[i]
                        svx += vals[i] * dxs[i]
                        svy += vals[i] * dys[i]
                det = s1 * (sxx * syy - sxy * sxy) - sx * (sx * syy - sxy * sy) + sy * (sx * sxy - sxx * sy)
                if abs(det) < 1e-9:
                    m = 0
                    break
                a = (sv * (sxx * syy - sxy * sxy) - sx * (svx * syy - sxy * svy) + sy * (svx * sxy - sxx * svy)) / det
                b = (s1 * (svx * syy - sxy * svy) - sv * (sx * syy - sxy * sy) + sy * (sx * svy - svx * sy)) / det
                c = (s1 * (sxx * svy - svx * sxy) - sx * (sx * svy - svx * sy) + sv * (sx * sxy - sxx * sy)) / det
            if m < 5:
                continue
            # The centre must agree with its own plane.
            r = u[y, x] - a
            if abs(r) > tol[y, x]:
                continue
            # The plane must be held on both sides along both axes (an interpolation, not an
            # extrapolation): beside a depth edge the samples of one side alone fit any slope,
            # so a pixel whose light is mixed with the other surface's would pass.
            final = 0
            sides = 0
            for i in range(n):
                if abs(vals[i] - (a + b * dxs[i] + c * dys[i])) <= tols[i]:
                    final += 1
                    if dxs[i] < 0:
                        sides |= 1
                    elif dxs[i] > 0:
                        sides |= 2
                    if dys[i] < 0:
                        sides |= 4
                    elif dys[i] > 0:
                        sides |= 8
            if sides != 15:
                continue
            fitted[y, x] = a
            residual[y, x] = r
            used[y, x] = final


@kernel(inline="always")
def _median_pairs(u, status, y, x, h, w, horizontal, tmp, scratch):
    """Median of the central differences (u[+1] − u[−1]) / 2 across the pixel's window rows
    (horizontal) or columns; one-sided differences with the centre where a side is missing."""
    n = 0
    for o in range(-1, 2):
        if horizontal:
            yy, x0, x1 = y + o, x - 1, x + 1
            if yy < 0 or yy >= h:
                continue
            lo = x0 >= 0 and status[yy, x0] == 0
            hi = x1 < w and status[yy, x1] == 0
            mid = status[yy, x] == 0
            if lo and hi:
                tmp[n] = 0.5 * (u[yy, x1] - u[yy, x0])
                n += 1
            elif hi and mid:
                tmp[n] = u[yy, x1] - u[yy, x]
                n += 1
            elif lo and mid:
                tmp[n] = u[yy, x] - u[yy, x0]
                n += 1
        else:
            xx, y0, y1 = x + o, y - 1, y + 1
            if xx < 0 or xx >= w:
                continue
            lo = y0 >= 0 and status[y0, xx] == 0
            hi = y1 < h and status[y1, xx] == 0
            mid = status[y, xx] == 0
            if lo and hi:
                tmp[n] = 0.5 * (u[y1, xx] - u[y0, xx])
                n += 1
            elif hi and mid:
                tmp[n] = u[y1, xx] - u[y, xx]
                n += 1
            elif lo and mid:
                tmp[n] = u[y, xx] - u[y0, xx]
                n += 1
    if n == 0:
        return 0.0
    return _median(tmp, n, scratch)


@kernel(inline="always")
def _median(a, n, b):
    """Median of a[0:n] (insertion sort into the scratch ``b``: n ≤ 9)."""
    for i in range(n):
        v = a[i]
        j = i - 1
        while j >= 0 and b[j] > v:
            b[j + 1] = b[j]
            j -= 1
        b[j + 1] = v
    if n % 2 == 1:
        return b[n // 2]
    return 0.5 * (b[n // 2 - 1] + b[n // 2])


# -- entry points ---------------------------------------------------------------------------


def decode_phase(codec, images: np.ndarray, params: DecodeParams | None = None, threads: int = 2) -> Observations:
    """Observations of one view from its images in memory: (image_count, H, W) uint8/uint16."""
    images = np.asarray(images)
    if images.ndim != 3 or images.shape[0] != codec.image_count:
        raise ValueError(f"expected ({codec.image_count}, H, W) images, got shape {images.shape}")
    decoder = PhaseDecoder(codec, images.shape[1:], params or DecodeParams(), threads)
    for index, image in enumerate(images):
        decoder.add(index, image)
    return decoder.finish()


def decode_phase_files(
    codec, paths: Sequence, width: int, height: int, params: DecodeParams | None = None, threads: int = 2
) -> Observations:
    """Read and decode one view: the images are read in parallel and held, then decoded in one pass."""
    from pipeline.decode.lineshift import opencv_single_threaded

    if len(paths) != codec.image_count:
        raise ValueError(f"{codec.describe()}, got {len(paths)} paths")
    params = params or DecodeParams()
    decoder = PhaseDecoder(codec, (height, width), params, threads)
    with opencv_single_threaded():
        for index, image in iter_view_images(list(paths), width, height, params.channel, threads):
            decoder.add(index, image)
    return decoder.finish()
