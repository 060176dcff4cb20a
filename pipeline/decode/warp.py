"""The bias a wide line-centre estimator picks up where the surface warps the line's profile.

A projector column's light is symmetric about its centre in the projector's coordinate,
but the camera sees it through the mapping ``x(c)`` from projector column to camera
position along the row, which is curved wherever the depth changes non-linearly (a sphere's
flanks, a cylinder, any slope change). The line's brightest point stays at the column's
true camera position, yet its flanks are stretched on one side and squeezed on the other;
an estimator that balances samples out to ``s`` pixels each side (the box derivative of
``pipeline.decode.subpixel``) finds a point shifted towards the stretched flank.

The shift is linear in the mapping's curvature measure ``q = x'' / x'²`` (px per column²
over (px per column)²): ``delta = G · q``. The gain ``G`` depends on the estimator's half-span
``s``, on how many camera pixels a column spans (``x'``: a wide line is a flat-topped box whose
two edges the warp moves together) and on the blur; first-order formulas for Gaussian
profiles were off by a factor of 2–3 on the virtual rig's wide and narrow lines, so ``G`` is
measured instead by running the estimator itself on synthetic lines — a projector column
(a box) blurred by a Gaussian, seen through a warped mapping and integrated over camera
pixels — over a grid of ``x'`` and blur (:func:`gain_table`), and looked up per observation
by its span, its ``x'`` and the line width measured in the view (:func:`estimator_gain`).
On a 25 mm sphere of the virtual rig the uncorrected shift was 0.07–0.16 camera px on the
flank facing away from the projector, 5 µm on the fitted radius.

``q`` comes from the view's own observations: the camera positions of the neighbouring
columns on the same row, fitted by a parabola in the column (:func:`warp_curvature`).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from pipeline.decode.along import DEFAULT_RADIUS as ALONG_ROWS
from pipeline.decode.along import line_links
from pipeline.decode.subpixel import MAX_SPAN, RADIUS, box_derivative_offsets, line_sigma
from pipeline.jit import kernel
from pipeline.parallel import run_parallel, split_range

#: Camera pixels each side that the parabola ``x(c)`` spans at one observation: the adaptive
#: estimator's window (``pipeline.decode.subpixel.RADIUS``), so the fit describes the mapping
#: where the estimator read it; in columns that is this over the local pixels per column,
#: within 2 … ``MAX_HALF_WIDTH_COLUMNS``. The fit's noise on ``q`` falls with the square of the
#: pixels per column, so the few columns on a wide line's flank are enough.
WINDOW_PX = 11.0
MAX_HALF_WIDTH_COLUMNS = 6
#: Least centres (itself included) in a fit; a fit at the end of a run of columns (a
#: silhouette) is one-sided.
MIN_POINTS = 3
#: The mapping must be smooth inside the window: every step between neighbouring columns
#: in the same direction and within this factor of every other (an occluding edge or a
#: wrong column breaks it, and then no correction is made).
MAX_STEP_RATIO = 2.5
#: The correction is first order in the warp: where the pixels per column change by more
#: than this share of themselves from one column to the next, none is made.
MAX_WARP_PER_COLUMN = 0.5
#: With the average along the line, the parabola is fitted on every this many rows only (the
#: average over ±ALONG_ROWS rows takes the rest from them).
ALONG_ROW_STEP = 2
#: The view's scatter of centres about their parabolas is the median over every this many fits.
SCATTER_EVERY = 4
#: Least pixels per column for a correction: below it neighbouring lines share pixels.
MIN_PX_PER_COLUMN = 0.5


#: The synthetic lines of :func:`gain_table`: pixels per column (log-spaced), blur sigma
#: (camera px, beyond the pixel itself; every real line has some: optics, the DMD's pixel
#: edges), sub-pixel phases of the centre, supersamples per pixel, and the curvature used
#: for the finite difference.
GAIN_PX_PER_COLUMN = np.geomspace(0.5, 12.0, 16)
GAIN_BLUR_PX = np.linspace(0.4, 4.0, 10)
GAIN_PHASES = 8
GAIN_SUPERSAMPLE = 7
GAIN_Q = 0.01


@functools.lru_cache(maxsize=1)
def gain_table() -> tuple[np.ndarray, np.ndarray]:
    """The box derivative's warp gain measured on synthetic lines.

    Returns gain (MAX_SPAN, P, B) float64 — ``delta / q`` for half-spans 1 … MAX_SPAN at
    ``GAIN_PX_PER_COLUMN`` (P) and ``GAIN_BLUR_PX`` (B) — and sigma (P, B) float64, the line
    sigma ``line_sigma`` measures on those lines (how a view's measured width finds its blur).
    About 10 ms, once per process.
    """
    radius = RADIUS["adaptive"]
    xp = GAIN_PX_PER_COLUMN[:, None, None, None, None]
    blur = GAIN_BLUR_PX[None, :, None, None, None]
    phase = (np.arange(GAIN_PHASES) / GAIN_PHASES - 0.5)[None, None, :, None, None]
    q = np.array([-GAIN_Q, GAIN_Q])[None, None, None, :, None]
    # Samples of a window ± (radius + 2) around 0, supersampled within each pixel.
    sub = (np.arange(GAIN_SUPERSAMPLE) + 0.5) / GAIN_SUPERSAMPLE - 0.5
    pos = (np.arange(-radius - 2, radius + 3)[:, None] + sub[None, :]).ravel()[None, None, None, None, :]
    u = pos - phase
    x2 = q * xp * xp  # x'' (px per column²)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-xp + np.sqrt(np.maximum(xp * xp + 2.0 * x2 * u, 0.0))) / x2  # column offset of each sample
    sd = np.maximum(blur / xp, 1e-3) * np.sqrt(2.0)  # the blur in projector columns
    value = 0.5 * (_erf((t + 0.5) / sd) - _erf((t - 0.5) / sd))
    n_pix = 2 * radius + 5
    f = value.reshape(*value.shape[:4], n_pix, GAIN_SUPERSAMPLE).mean(axis=-1)
    flat = f.reshape(-1, n_pix)
    peak = np.argmax(flat[:, 2:-2], axis=1) + 2
    rows = np.arange(len(flat))[:, None]
    cols = np.clip(peak[:, None] + np.arange(-radius, radius + 1)[None, :], 0, n_pix - 1)
    window = flat[rows, cols].astype(np.float32)
    centre = (peak - radius - 2).astype(np.float64)
    truth = np.broadcast_to(phase[..., 0], f.shape[:4]).reshape(-1)
    gain = np.empty((MAX_SPAN, *f.shape[:2]))
    for s in range(1, MAX_SPAN + 1):
        delta = box_derivative_offsets(window, np.full(len(window), s, np.int32))
        err = (centre + delta - truth).reshape(f.shape[:4])
        gain[s - 1] = np.nanmean((err[..., 1] - err[..., 0]) / (2 * GAIN_Q), axis=2)
    sigma = np.nanmean(line_sigma(window).reshape(f.shape[:4]), axis=(2, 3))
    return gain, sigma


def _erf(values: np.ndarray) -> np.ndarray:
    """Elementwise error function (scipy.special would cost a second's import on a cold start)."""
    out = np.empty(values.shape)
    _erf_kernel(np.ascontiguousarray(values, np.float64).reshape(-1), out.reshape(-1))
    return out


@kernel
def _erf_kernel(values, out):  # pragma: no cover - compiled
    for i in range(values.shape[0]):
        v = values[i]
        out[i] = math.erf(v) if np.isfinite(v) else np.nan


def estimator_gain(span: np.ndarray, sigma: np.ndarray, px_per_column: np.ndarray) -> np.ndarray:
    """``delta / q`` of the box derivative for each observation, from :func:`gain_table`.

    span : (n,) int half-span s (1 … MAX_SPAN) each observation's estimate used; sigma : (n,)
    line sigma of its tile (camera px); px_per_column : (n,) |x'| there (camera px per
    projector column). The gain is interpolated over the synthetic lines' measured sigma at
    that ``x'`` (clamped to the table); a flat-topped wide line's sigma is not monotonic in
    its blur, but its gain then hardly depends on the blur. Returns (n,) float64, NaN where px_per_column is NaN.
    """
    gain, table_sigma = gain_table()
    order = np.argsort(table_sigma, axis=1, kind="stable")
    sorted_sigma = np.take_along_axis(table_sigma, order, axis=1)
    sorted_gain = np.take_along_axis(gain, np.broadcast_to(order, gain.shape), axis=2)
    span = np.clip(np.asarray(span, np.int64), 1, MAX_SPAN)
    out = np.full(len(span), np.nan)
    _lookup(
        span,
        np.ascontiguousarray(sigma, np.float64),
        np.log(np.abs(np.asarray(px_per_column, np.float64))),
        np.log(GAIN_PX_PER_COLUMN),
        sorted_sigma,
        np.ascontiguousarray(sorted_gain),
        out,
    )
    return out


@kernel
def _lookup(span, sigma, log_px, grid, sorted_sigma, sorted_gain, out):  # pragma: no cover - compiled
    n_grid = grid.shape[0]
    for i in range(span.shape[0]):
        lx = log_px[i]
        if not (np.isfinite(lx) and np.isfinite(sigma[i])):
            continue
        if lx <= grid[0]:
            lo, frac = 0, 0.0
        elif lx >= grid[n_grid - 1]:
            lo, frac = n_grid - 2, 1.0
        else:
            lo = 0
            while grid[lo + 1] < lx:
                lo += 1
            frac = (lx - grid[lo]) / (grid[lo + 1] - grid[lo])
        acc = 0.0
        g = sigma[i]
        s = span[i] - 1
        m = sorted_sigma.shape[1]
        for side in range(2):
            p = lo + side
            w = frac if side == 1 else 1.0 - frac
            # Linear interpolation over the (sorted) synthetic sigmas, clamped at the ends.
            if g <= sorted_sigma[p, 0]:
                value = sorted_gain[s, p, 0]
            elif g >= sorted_sigma[p, m - 1]:
                value = sorted_gain[s, p, m - 1]
            else:
                k = 0
                while sorted_sigma[p, k + 1] < g:
                    k += 1
                t = (g - sorted_sigma[p, k]) / max(sorted_sigma[p, k + 1] - sorted_sigma[p, k], 1e-12)
                value = sorted_gain[s, p, k] * (1.0 - t) + sorted_gain[s, p, k + 1] * t
            acc += w * value
        out[i] = acc


def warp_curvature(
    x: np.ndarray,
    y: np.ndarray,
    column: np.ndarray,
    height: int | None = None,
    rows: int = ALONG_ROWS,
    threads: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """``q = x'' / x'²`` and ``x'`` of the column-to-camera mapping at every observation.

    x : (n,) float64 camera column; y : (n,) float64 row; column : (n,) int32 projector
    column; sorted by (y, column) as line ``Observations`` are. A parabola in the column
    is fitted to the centres of the same row within ``WINDOW_PX`` camera pixels (in columns).
    With ``height`` (image rows) ``q`` is then averaged along each line over ``rows`` rows
    each side (the warp is a property of the surface and changes slowly along the line;
    each row's noise is its own). ``q`` is shrunk towards 0 by its own uncertainty (``max(0, 1 − var(q) / q²)``, var(q)
    from the fit's design and the view's scatter of centres about their parabolas): on a
    noisy view a noisy curvature times a long estimator's gain would add more noise than
    the bias it removes. Returns q and x' (camera px per column), each (n,) float64, NaN
    where there are too few neighbours, where lines are not resolved, or where the mapping
    is not smooth there.
    """
    n = len(x)
    q = np.full(n, np.nan)
    slope = np.full(n, np.nan)
    if n == 0:
        return q, slope
    x = np.ascontiguousarray(x, np.float64)
    y = np.ascontiguousarray(y, np.float64)
    col = np.ascontiguousarray(column, np.int64)
    along = height is not None and rows > 0
    design = np.full(n, np.nan)  # (X^T X)^-1 of the parabola's x'' / 2 term
    scatter = np.full(n, np.nan)  # residual variance of every SCATTER_EVERY-th fit (its own dof)

    def fit(piece: tuple[int, int]) -> None:  # writes its own range of the outputs only
        _fit(
            x,
            y,
            col,
            WINDOW_PX,
            MAX_HALF_WIDTH_COLUMNS,
            MIN_POINTS,
            MAX_STEP_RATIO,
            MIN_PX_PER_COLUMN,
            ALONG_ROW_STEP if along else 1,
            q,
            slope,
            design,
            scatter,
            *piece,
        )

    run_parallel(fit, split_range(n, threads), threads, "p3d-warp")
    pooled = scatter[np.isfinite(scatter)]
    # The view's variance of one centre about the mapping (median: robust to the odd window
    # across an undetected edge; unknown with too few fits); var(c2) = sigma² · design,
    # q = 2 c2 / c1².
    sigma2 = float(np.median(pooled)) if pooled.size else np.nan
    with np.errstate(invalid="ignore", divide="ignore"):
        var_q = 4.0 * sigma2 * design / slope**4  # (the slope's own noise neglected)
    if along and height is not None:
        up, down = line_links(x, y, column, height)
        q, slope, var_q = _mean_along(q, slope, var_q, up, down, int(rows))
    with np.errstate(invalid="ignore", divide="ignore"):
        q *= np.where(np.isfinite(var_q), np.clip(1.0 - var_q / (q * q), 0.0, 1.0), 1.0)
    return q, slope


@kernel
def _mean_along(q, slope, var_q, up, down, rows):  # pragma: no cover - compiled
    """Mean of the finite q (and x') over each observation's line ± rows, and its variance;
    an observation without a fit of its own (a row skipped) takes its neighbours'."""
    out = np.full(q.shape[0], np.nan)
    out_slope = np.full(q.shape[0], np.nan)
    out_var = np.full(q.shape[0], np.nan)
    for i in range(q.shape[0]):
        total = 0.0
        total_slope = 0.0
        total_var = 0.0
        m = 0
        for direction in range(3):
            j = i
            for _ in range(rows if direction > 0 else 1):
                if direction == 1:
                    j = up[j]
                elif direction == 2:
                    j = down[j]
                if j < 0:
                    break
                if np.isfinite(q[j]):
                    total += q[j]
                    total_slope += slope[j]
                    total_var += var_q[j] if np.isfinite(var_q[j]) else 0.0
                    m += 1
        if m > 0:
            out[i] = total / m
            out_slope[i] = total_slope / m
            out_var[i] = total_var / (m * m)
    return out, out_slope, out_var


@kernel
def _fit(
    x, y, col, window_px, max_half, min_points, max_ratio, min_step, row_step, q, slope_out, design, scatter, lo, hi
):  # pragma: no cover - compiled
    n = x.shape[0]
    wa = lo  # the ±max_half window [wa, wb) of the previous observation, slid along the row
    wb = lo
    for i in range(lo, hi):
        # Same-row neighbours are contiguous (sorted by row, then column, columns distinct).
        if i == lo or y[i - 1] != y[i]:
            wa = i
            while wa > 0 and y[wa - 1] == y[i] and col[i] - col[wa - 1] <= max_half:
                wa -= 1
            wb = i + 1
        while col[i] - col[wa] > max_half:
            wa += 1
        if wb <= i:
            wb = i + 1
        while wb < n and y[wb] == y[i] and col[wb] - col[i] <= max_half:
            wb += 1
        if row_step > 1 and int(y[i]) % row_step != 0:
            continue  # averaged along the line afterwards: every row_step-th row is enough
        a = wa
        b = wb
        if b - a < min_points:
            continue
        slope = (x[b - 1] - x[a]) / (col[b - 1] - col[a])
        if abs(slope) < min_step:
            continue
        half = min(max(int(np.rint(window_px / abs(slope))), 2), max_half)
        while col[i] - col[a] > half:
            a += 1
        while col[b - 1] - col[i] > half:
            b -= 1
        if b - a < min_points or col[b - 1] - col[a] < 2:
            continue
        # One pass: the smoothness test on the steps and the sums of the parabola's fit.
        smooth = True
        lo_step = np.inf
        hi_step = 0.0
        sign = 1.0 if slope > 0 else -1.0
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        s3 = 0.0
        s4 = 0.0
        t0 = 0.0
        t1 = 0.0
        t2 = 0.0
        for j in range(a, b):
            if j + 1 < b:
                step = (x[j + 1] - x[j]) / (col[j + 1] - col[j]) * sign
                if step <= 0.0:
                    smooth = False
                    break
                lo_step = min(lo_step, step)
                hi_step = max(hi_step, step)
            d = float(col[j] - col[i])
            v = x[j] - x[i]
            d2 = d * d
            s0 += 1.0
            s1 += d
            s2 += d2
            s3 += d2 * d
            s4 += d2 * d2
            t0 += v
            t1 += d * v
            t2 += d2 * v
        if not smooth or hi_step > max_ratio * lo_step:
            continue
        det = s0 * (s2 * s4 - s3 * s3) - s1 * (s1 * s4 - s3 * s2) + s2 * (s1 * s3 - s2 * s2)
        if det <= 1e-9:
            continue
        c1 = (s0 * (t1 * s4 - s3 * t2) - t0 * (s1 * s4 - s3 * s2) + s2 * (s1 * t2 - t1 * s2)) / det
        c2 = (s0 * (s2 * t2 - t1 * s3) - s1 * (s1 * t2 - t1 * s2) + t0 * (s1 * s3 - s2 * s2)) / det
        # x' from the whole window, not the parabola's slope at i: at the end of a run of
        # columns (a silhouette) the latter is an extrapolation, and q divides by its square.
        mean_slope = (x[b - 1] - x[a]) / (col[b - 1] - col[a])
        # First order in the warp only: the pixels per column may change by at most
        # MAX_WARP_PER_COLUMN of themselves from one column to the next.
        if abs(mean_slope) >= min_step and abs(2.0 * c2) <= MAX_WARP_PER_COLUMN * abs(mean_slope):
            q[i] = 2.0 * c2 / (mean_slope * mean_slope)
            slope_out[i] = mean_slope
            design[i] = (s0 * s2 - s1 * s1) / det
            if b - a > 3 and i % SCATTER_EVERY == 0:  # the view's scatter needs a sample only
                c0 = (t0 * (s2 * s4 - s3 * s3) - s1 * (t1 * s4 - s3 * t2) + s2 * (t1 * s3 - s2 * t2)) / det
                r2 = 0.0
                for j in range(a, b):
                    d = float(col[j] - col[i])
                    e = x[j] - x[i] - (c0 + c1 * d + c2 * d * d)
                    r2 += e * e
                scatter[i] = r2 / (b - a - 3)


def correct_warp_bias(
    x: np.ndarray,
    y: np.ndarray,
    column: np.ndarray,
    span: np.ndarray,
    sigma: np.ndarray,
    height: int,
    threads: int = 1,
) -> tuple[np.ndarray, int]:
    """Line centres with the warp bias of their box-derivative estimate removed.

    x, y, column : (n,) as :func:`warp_curvature`; span : (n,) int half-span each estimate
    used; sigma : (n,) line sigma of its tile (camera px); height : image rows. Returns the new x (n,) float64
    and how many observations were corrected.
    """
    q, slope = warp_curvature(x, y, column, height=height, threads=threads)
    gain = estimator_gain(span, sigma, slope)
    ok = np.isfinite(q) & np.isfinite(gain)
    out = np.asarray(x, np.float64).copy()
    out[ok] -= gain[ok] * q[ok]
    return out, int(np.count_nonzero(ok))
