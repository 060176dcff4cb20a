"""The warp bias of the adaptive line-centre estimator and its correction (pipeline.decode.warp)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.decode.subpixel import (
    RADIUS,
    box_derivative_offsets_and_spans,
    line_sigma,
    spans_for_sigma,
)
from pipeline.decode.warp import (
    GAIN_BLUR_PX,
    GAIN_PX_PER_COLUMN,
    correct_warp_bias,
    gain_table,
    warp_curvature,
)


def test_gain_grows_with_the_span_on_wide_lines_and_stays_small_for_br4():
    gain, sigma = gain_table()
    wide = int(np.argmin(np.abs(GAIN_PX_PER_COLUMN - 6.0)))
    blur = int(np.argmin(np.abs(GAIN_BLUR_PX - 2.0)))
    g = gain[:, wide, blur]
    assert np.all(np.diff(g[:5]) > 0)  # a longer box reads farther into the stretched flank
    assert g[4] > 3 * g[0]
    narrow = int(np.argmin(np.abs(GAIN_PX_PER_COLUMN - 1.8)))
    assert 0.2 < gain[0, narrow, blur] < 1.5
    # At fixed x', a blurrier line is a wider one.
    assert np.all(np.diff(sigma[narrow]) > 0)


def _rows_of(mapping, columns, rows):
    x = np.concatenate([mapping(columns) for _ in rows])
    y = np.repeat(np.asarray(rows, float), len(columns))
    column = np.tile(columns, len(rows)).astype(np.int32)
    return x, y, column


def test_curvature_of_a_quadratic_mapping_is_recovered_and_a_jump_is_left_alone():
    columns = np.arange(100, 160)
    a, b = 3.0, 0.02  # x = 500 + a t + b t², t = c - 100

    def mapping(c):
        t = c - 100.0
        return 500.0 + a * t + b * t * t + np.where(c >= 140, 25.0, 0.0)  # an occluding edge at 140

    x, y, column = _rows_of(mapping, columns, [10, 11])
    q, slope = warp_curvature(x, y, column)
    t = column - 100.0
    true_slope = a + 2 * b * t
    # Windows of ±4 columns or fewer (3 px a column and more), whole on both sides.
    smooth = (np.abs(column - 140) > 6) & (column >= 104) & (column <= 155)
    assert np.isfinite(q[smooth]).all()
    np.testing.assert_allclose(slope[smooth], true_slope[smooth], rtol=1e-9)
    np.testing.assert_allclose(q[smooth], 2 * b / true_slope[smooth] ** 2, rtol=1e-9)
    # A window across the jump is not smooth: no curvature there.
    across = (column >= 138) & (column <= 141)
    assert np.isnan(q[across]).all()


def _render_line(centre_x, slope, second, blur_px, radius, supersample=15):
    """One projector column's line on a camera row: a unit box in the column, blurred by a
    Gaussian (blur_px camera px, applied in the column), seen through x(t) = centre_x + slope t
    + second t² / 2 and integrated over each camera pixel. Returns the integer peak and the
    normalised window (2 radius + 1,)."""
    lo, hi = int(math.floor(centre_x)) - radius - 12, int(math.floor(centre_x)) + radius + 13
    pix = np.arange(lo, hi)
    sub = pix[:, None] + (np.arange(supersample) + 0.5)[None, :] / supersample - 0.5
    u = sub - centre_x
    t = (-slope + np.sqrt(np.maximum(slope * slope + 2 * second * u, 0.0))) / second
    sd = blur_px / slope * math.sqrt(2.0)
    erf = np.vectorize(math.erf)
    f = (0.5 * (erf((t + 0.5) / sd) - erf((t - 0.5) / sd))).mean(axis=1)
    peak = int(np.argmax(f[radius : len(f) - radius])) + radius
    return pix[peak], f[peak - radius : peak + radius + 1]


@pytest.mark.parametrize("slope0, curvature, blur", [(4.5, -0.012, 1.3), (2.2, -0.02, 0.9)])
def test_correction_removes_most_of_the_bias_of_warped_lines(slope0, curvature, blur):
    """Lines rendered independently of the gain table (finer pixel integration, a blur and
    pixels per column between its nodes); the decoder's own span choice; the bias after the
    correction is a small part of the bias before."""
    radius = RADIUS["adaptive"]
    columns = np.arange(0, 25)
    second = curvature * slope0 * slope0  # x'' so that q = x'' / x'² near the middle
    rows = [0, 1]
    true_x, peaks, windows = [], [], []
    for _ in rows:
        for c in columns:
            t = c - 12.0
            centre = 1000.0 + slope0 * t + 0.5 * second * t * t + 0.37 * c / 25  # assorted phases
            local_slope = slope0 + second * t
            peak, window = _render_line(centre, local_slope, second, blur, radius)
            true_x.append(centre)
            peaks.append(peak)
            windows.append(window)
    window = np.asarray(windows, np.float32)
    sigma = line_sigma(window).astype(np.float64)  # each line its own tile
    delta, used = box_derivative_offsets_and_spans(window, spans_for_sigma(sigma))
    x = np.asarray(peaks, float) + delta
    y = np.repeat(np.asarray(rows, float), len(columns))
    column = np.tile(columns, len(rows)).astype(np.int32)
    fixed, corrected = correct_warp_bias(x, y, column, used, sigma, height=len(rows))
    inner = np.tile((columns >= 2) & (columns <= 22), len(rows))
    before = np.mean((x - true_x)[inner])
    after = np.mean((fixed - true_x)[inner])
    assert corrected >= inner.sum()
    assert abs(before) > 0.01  # the warp does bias this estimator
    assert abs(after) < 0.3 * abs(before)
