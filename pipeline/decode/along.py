"""A line's centre estimated jointly along its course, over neighbouring rows.

A projected column is a curve in the camera image, not a set of independent rows: its
centre on row y and on rows y ± 1, y ± 2 lie on one smooth curve, while the noise of each
row's estimate (shot noise, quantisation, the sub-pixel phase) is independent from row to
row. :func:`smooth_along_lines` fits, for every observation, a straight line
``x = a + b·(row − y)`` by least squares to the centres of the same column on the rows
within ``radius`` (only runs of rows that continue the line: each step at most
``max_step_px`` across), drops the rows that lie off it by more than ``k_sigma`` times the
view's own scatter (measured first, from every observation's distance to its neighbours'
mean), refits, and replaces the centre by the fit at row y. An observation whose own centre
lies that far off the line of its neighbours is an outlier: it is dropped when
``drop_outliers`` (its neighbours still give the line there).

The scatter ``sigma`` is measured per view (1.4826 · the median absolute residual), so
the threshold follows each rig's noise; where the line has fewer than ``min_rows`` rows
the centre is kept as it was measured.
"""

from __future__ import annotations

import numpy as np

from pipeline.jit import kernel
from pipeline.parallel import run_parallel, split_range

#: Rows each side of an observation whose centres enter its fit.
DEFAULT_RADIUS = 5


def row_starts(y: np.ndarray, height: int) -> np.ndarray:
    """(height + 1,) int64: observations of row r are ``start[r] : start[r + 1]`` (y sorted)."""
    return np.searchsorted(y, np.arange(height + 1, dtype=np.float64) - 0.5).astype(np.int64)


def line_links(
    x: np.ndarray, y: np.ndarray, column: np.ndarray, height: int, max_step_px: float = 1.5
) -> tuple[np.ndarray, np.ndarray]:
    """Each observation's neighbours along its line: the same column on the next and previous row.

    x, y, column : (n,) sorted by (y, column) as ``Observations`` are; a step of more than
    ``max_step_px`` across ends the line (a depth step). Returns up, down: (n,) int64
    indices, -1 where the line does not continue.
    """
    n = len(x)
    up = np.full(n, -1, np.int64)
    down = np.full(n, -1, np.int64)
    if n:
        col = np.ascontiguousarray(column, dtype=np.int32)
        _links(np.ascontiguousarray(x, np.float64), col, row_starts(y, height), float(max_step_px), up, down)
    return up, down


def smooth_along_lines(
    x: np.ndarray,
    y: np.ndarray,
    column: np.ndarray,
    height: int,
    radius: int = DEFAULT_RADIUS,
    max_step_px: float = 1.5,
    k_sigma: float = 4.0,
    min_rows: int = 3,
    outliers: str = "keep",
    curved: bool = True,
    threads: int = 1,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Centres fitted along each line's course (module docstring).

    x : (n,) float64 camera column; y : (n,) float64 integer rows; column : (n,) int32
    projector column; sorted by (y, column) as ``Observations`` are. height : image rows.
    curved : fit a parabola (a line's curvature across rows then biases nothing; a straight
        line over ±R rows is off by the curvature times the mean squared row offset) where
        at least 4 rows are there, a straight line elsewhere.
    outliers : what becomes of a centre farther than ``k_sigma`` spreads from its
        neighbours' line: ``keep`` it as measured, ``replace`` it by that line, ``drop`` it.
    threads : the fits run on this many contiguous pieces at once (does not change the result).
    Returns the new x (n,) float64, keep (n,) bool (False: a dropped outlier)
    and the scatter sigma (px) of one row's centre about its neighbours' line.
    """
    n = len(x)
    if n == 0:
        return x.copy(), np.ones(0, bool), float("nan")
    up, down = line_links(x, y, column, height, max_step_px)
    # The view's scatter: each centre against the line through its neighbours (itself
    # left out), on every 4th observation (plenty for a median, a quarter of the work).
    resid = np.full((n + 3) // 4, np.nan)
    _leave_one_out(x, up, down, int(radius), 4, resid)
    finite = resid[np.isfinite(resid)]
    if finite.size < 100:
        return x.copy(), np.ones(n, bool), float("nan")
    # The residual of a centre against the mean of 2R others has variance
    # sigma^2 (1 + 1/(2R)) on straight lines: scaled back to one row's sigma.
    spread = 1.4826 * float(np.median(np.abs(finite)))
    sigma = spread / np.sqrt(1.0 + 1.0 / (2 * radius))
    out = x.copy()
    keep = np.ones(n, bool)
    mode = {"keep": 0, "replace": 1, "drop": 2}[outliers]

    def fit(piece: tuple[int, int]) -> None:  # writes out and keep of its own range only
        _fit(
            x,
            up,
            down,
            int(radius),
            float(k_sigma * spread),
            float(k_sigma * sigma),
            int(min_rows),
            mode,
            bool(curved),
            out,
            keep,
            piece[0],
            piece[1],
        )

    run_parallel(fit, split_range(n, threads), threads, "p3d-along")
    return out, keep, sigma


@kernel
def _links(x, col, start, max_step, up, down):  # pragma: no cover - compiled
    """Link each observation to the same column on the next row (merge of two sorted rows)."""
    height = start.shape[0] - 1
    for r in range(height - 1):
        i, i_end = start[r], start[r + 1]
        j, j_end = start[r + 1], start[r + 2]
        while i < i_end and j < j_end:
            if col[i] < col[j]:
                i += 1
            elif col[i] > col[j]:
                j += 1
            else:
                if abs(x[j] - x[i]) <= max_step:
                    up[i] = j
                    down[j] = i
                i += 1
                j += 1


@kernel(inline="always")
def _gather(x, up, down, i, radius, dd, xx):  # pragma: no cover - compiled
    """Neighbours of observation i along its line: offsets dd and centres xx; returns count."""
    m = 0
    j = i
    for step in range(1, radius + 1):
        j = down[j]
        if j < 0:
            break
        dd[m] = -step
        xx[m] = x[j]
        m += 1
    j = i
    for step in range(1, radius + 1):
        j = up[j]
        if j < 0:
            break
        dd[m] = step
        xx[m] = x[j]
        m += 1
    return m


@kernel(inline="always")
def _parabola_at_zero(dd, xx, use, m):  # pragma: no cover - compiled
    """Least-squares parabola through (dd, xx)[use] (at least 4 points on both sides): its
    value at 0 and the count; a straight line where the parabola is not determined."""
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    s3 = 0.0
    s4 = 0.0
    t0 = 0.0
    t1 = 0.0
    t2 = 0.0
    k = 0
    for j in range(m):
        if use[j]:
            d = dd[j]
            d2 = d * d
            s0 += 1.0
            s1 += d
            s2 += d2
            s3 += d2 * d
            s4 += d2 * d2
            t0 += xx[j]
            t1 += d * xx[j]
            t2 += d2 * xx[j]
            k += 1
    # Cramer's rule for [[s0 s1 s2] [s1 s2 s3] [s2 s3 s4]] (a b c) = (t0 t1 t2), a only.
    det = s0 * (s2 * s4 - s3 * s3) - s1 * (s1 * s4 - s3 * s2) + s2 * (s1 * s3 - s2 * s2)
    if k < 4 or abs(det) <= 1e-9 * max(s4 * s4 * s0, 1.0):
        return _line_at_zero(dd, xx, use, m)
    a = (t0 * (s2 * s4 - s3 * s3) - s1 * (t1 * s4 - s3 * t2) + s2 * (t1 * s3 - s2 * t2)) / det
    return a, k


@kernel(inline="always")
def _line_at_zero(dd, xx, use, m):  # pragma: no cover - compiled
    """Least-squares straight line through (dd, xx)[use]: its value at 0 and the count."""
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    t0 = 0.0
    t1 = 0.0
    k = 0
    for j in range(m):
        if use[j]:
            d = dd[j]
            s0 += 1.0
            s1 += d
            s2 += d * d
            t0 += xx[j]
            t1 += d * xx[j]
            k += 1
    if k == 0:
        return np.nan, 0
    det = s0 * s2 - s1 * s1
    if k < 2 or det <= 1e-12:
        return t0 / s0, k  # one row, or all on one side at one offset: the mean
    a = (s2 * t0 - s1 * t1) / det
    return a, k


@kernel
def _leave_one_out(x, up, down, radius, every, resid):  # pragma: no cover - compiled
    dd = np.empty(2 * radius + 1)
    xx = np.empty(2 * radius + 1)
    use = np.ones(2 * radius + 1, np.bool_)
    for k in range(resid.shape[0]):
        i = k * every
        # Only where both sides are there: one-sided lines extrapolate, with more scatter.
        if down[i] < 0 or up[i] < 0:
            continue
        m = _gather(x, up, down, i, radius, dd, xx)
        a, _ = _line_at_zero(dd, xx, use, m)
        resid[k] = x[i] - a


@kernel
def _fit(
    x, up, down, radius, out_thr, row_thr, min_rows, drop, curved, out, keep, start, stop
):  # pragma: no cover - compiled
    size = 2 * radius + 1
    dd = np.empty(size)
    xx = np.empty(size)
    use = np.ones(size, np.bool_)
    # A full window (all R rows on both sides) is symmetric: the neighbours' line at 0 is their
    # mean, its slope sum(d x) / sum(d²), and the least-squares parabola through all 2R + 1 at 0
    # is a fixed filter (Savitzky-Golay): c_d = 3 (3R² + 3R - 1 - 5 d²) / ((2R + 1)(4R² + 4R - 3)).
    sg = np.empty(radius + 1)
    for d in range(radius + 1):
        sg[d] = (
            3.0
            * (3 * radius * radius + 3 * radius - 1 - 5 * d * d)
            / ((2 * radius + 1) * (4 * radius * radius + 4 * radius - 3))
        )
    s2_full = 0.0
    for d in range(1, radius + 1):
        s2_full += 2.0 * d * d
    for i in range(start, stop):
        if down[i] < 0 and up[i] < 0:
            continue
        m = _gather(x, up, down, i, radius, dd, xx)
        if m + 1 < min_rows:
            continue
        if m == 2 * radius and radius >= 2:
            mean = 0.0
            t1 = 0.0
            for j in range(m):
                mean += xx[j]
                t1 += dd[j] * xx[j]
            mean /= m
            b = t1 / s2_full
            worst_r = 0.0
            for j in range(m):
                r = abs(xx[j] - (mean + b * dd[j]))
                if r > worst_r:
                    worst_r = r
            if worst_r <= row_thr:  # no neighbour off: the fixed filters
                if abs(x[i] - mean) > out_thr:
                    if drop == 2:
                        keep[i] = False
                    elif drop == 1:
                        out[i] = mean
                    continue
                if curved:
                    v = sg[0] * x[i]
                    for j in range(m):
                        v += sg[int(abs(dd[j]))] * xx[j]
                    out[i] = v
                else:
                    out[i] = (mean * m + x[i]) / (m + 1)
                continue
        for j in range(m):
            use[j] = True
        # The neighbours' own line, then its outliers out (one pass), then judge the centre.
        a, k = _line_at_zero(dd, xx, use, m)
        if k >= 3:
            # Residuals of the neighbours against their line: drop the worst if it is off.
            worst = -1
            worst_r = 0.0
            # Their slope, for the residuals.
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            t0 = 0.0
            t1 = 0.0
            for j in range(m):
                s0 += 1.0
                s1 += dd[j]
                s2 += dd[j] * dd[j]
                t0 += xx[j]
                t1 += dd[j] * xx[j]
            det = s0 * s2 - s1 * s1
            b = (s0 * t1 - s1 * t0) / det if det > 1e-12 else 0.0
            for j in range(m):
                r = abs(xx[j] - (a + b * dd[j]))
                if r > worst_r:
                    worst_r = r
                    worst = j
            if worst >= 0 and worst_r > row_thr:
                use[worst] = False
                a, k = _line_at_zero(dd, xx, use, m)
        if abs(x[i] - a) > out_thr:
            if drop == 2:
                keep[i] = False
            elif drop == 1:
                out[i] = a  # the line of its neighbours there
            continue
        # The centre joins its neighbours: the fit of all of them at row 0.
        dd[m] = 0.0
        xx[m] = x[i]
        use[m] = True
        if curved:
            a, k = _parabola_at_zero(dd, xx, use, m + 1)
        else:
            a, k = _line_at_zero(dd, xx, use, m + 1)
        out[i] = a
