"""The view-adaptive parts of the decoder: line widths, the box-derivative estimator, the
fit along a line's course, the measured noise, against known truth on synthetic data."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.decode import DecodeParams, decode_view
from pipeline.decode.along import smooth_along_lines
from pipeline.decode.noise import measure_noise
from pipeline.decode.subpixel import box_derivative_offsets, line_sigma, subpixel_offsets, tile_spans
from tests.test_decode import line_profile, render_view, x_errors


def _windows(sigma: float, n: int, noise: float, seed: int, radius: int = 7):
    """(true offsets, windows (n, 2R+1)) of lines of amplitude 150 blurred by ``sigma`` px."""
    rng = np.random.default_rng(seed)
    centre = rng.uniform(-0.5, 0.5, n)
    j = np.arange(-radius, radius + 1)
    f = 150.0 * line_profile(j[None, :], centre[:, None], sigma=sigma)
    if noise:
        f = np.round(f + noise * rng.standard_normal(f.shape))
    return centre, f.astype(np.float32)


@pytest.mark.parametrize("sigma", [1.0, 2.0, 3.0])
def test_line_sigma_follows_the_blur(sigma):
    _, window = _windows(sigma, 2000, 0.0, 1)
    # A 2.5 px box blurred by sigma: a Gaussian of about sqrt(sigma² + 2.5²/12).
    expected = np.sqrt(sigma**2 + 2.5**2 / 12)
    got = np.nanmedian(line_sigma(window))
    assert got == pytest.approx(expected, rel=0.2)


def test_tile_spans_average_over_tiles_and_clip():
    sigma = np.array([1.0, 3.0, np.nan, 8.0, 8.0], np.float32)
    x = np.array([0, 5, 10, 100, 101])
    row = np.array([0, 1, 2, 0, 0])
    spans = tile_spans(sigma, x, row, tile=32, per_sigma=1.0, max_span=6)
    assert list(spans) == [2, 2, 2, 6, 6]  # tile 0 mean 2 (the NaN counts nothing)


@pytest.mark.parametrize("sigma", [2.0, 3.0])
def test_longer_box_derivative_beats_br4_on_wide_noisy_lines(sigma):
    centre, window = _windows(sigma, 4000, 1.5, 2)
    c = window.shape[1] // 2
    br4 = subpixel_offsets(window[:, c - 2 : c + 3], "br4")
    wide = box_derivative_offsets(window, np.full(len(window), int(round(sigma)), np.int32))
    rms_br4 = np.sqrt(np.mean((br4 - centre) ** 2))
    rms_wide = np.sqrt(np.mean((wide - centre) ** 2))
    assert rms_wide < 0.75 * rms_br4
    # Clean lines: the longer filter stays odd about the centre (no bias).
    centre0, clean = _windows(sigma, 2000, 0.0, 3)
    err = box_derivative_offsets(clean, np.full(len(clean), int(round(sigma)), np.int32)) - centre0
    assert np.sqrt(np.mean(err**2)) < 0.02


def test_box_derivative_shrinks_where_samples_are_missing():
    centre, window = _windows(2.0, 500, 0.0, 4)
    cut = window.copy()
    cut[:, :4] = np.nan  # the left samples are off the valid region
    got = box_derivative_offsets(cut, np.full(len(cut), 4, np.int32))
    assert np.all(np.isfinite(got))
    # Half-span 1 or 2 fits in what is left: as br4 / blais_rioux4 would give.
    assert np.sqrt(np.mean((got - centre) ** 2)) < 0.05


def _lines(n_rows: int = 200, n_cols: int = 40, noise: float = 0.1, seed: int = 5):
    """Observations of ``n_cols`` curved lines over ``n_rows`` rows, sorted by (row, column)."""
    rng = np.random.default_rng(seed)
    rows, cols = np.meshgrid(np.arange(n_rows), np.arange(n_cols), indexing="ij")
    true = 20.0 * cols + 5.0 * np.sin(rows / 40.0) + 0.3 * rows
    x = true + noise * rng.standard_normal(true.shape)
    return x.ravel(), rows.ravel().astype(np.float64), cols.ravel().astype(np.int32), true.ravel()


def test_fit_along_lines_averages_the_row_noise():
    x, y, column, true = _lines()
    before = np.sqrt(np.mean((x - true) ** 2))
    straight, keep, sigma = smooth_along_lines(x, y, column, 200, radius=3, curved=False)
    assert keep.all()
    assert sigma == pytest.approx(0.1, rel=0.2)  # the scatter measured from the data
    # 7 rows, a straight line: 1/sqrt(7) of the noise in the middle, less gain at the ends.
    assert np.sqrt(np.mean((straight - true) ** 2)) < 0.5 * before
    # 11 rows, a parabola (the default): about 0.46 of it.
    curved, _, _ = smooth_along_lines(x, y, column, 200, radius=5)
    assert np.sqrt(np.mean((curved - true) ** 2)) < 0.6 * before


def test_a_parabola_follows_a_curved_line_without_bias():
    rows, cols = np.meshgrid(np.arange(100), np.arange(5), indexing="ij")
    true = (40.0 * cols + 0.004 * (rows - 50.0) ** 2).ravel()  # x = 0.004 px · (row offset)²
    y, column = rows.ravel().astype(np.float64), cols.ravel().astype(np.int32)
    noise = 0.02 * np.random.default_rng(8).standard_normal(true.shape)
    curved, _, _ = smooth_along_lines(true + noise, y, column, 100, radius=5)
    straight, _, _ = smooth_along_lines(true + noise, y, column, 100, radius=5, curved=False)
    inner = (y >= 5) & (y < 95)
    # A straight line over ±5 rows sits 0.004 · mean(d²) = 0.004 · 10 = 0.04 px inside the curve.
    assert np.mean((straight - true)[inner]) == pytest.approx(0.04, abs=0.005)
    assert abs(np.mean((curved - true)[inner])) < 0.005


def test_fit_along_lines_leaves_outliers_and_breaks_alone():
    x, y, column, true = _lines(noise=0.05)
    x = x.copy()
    x[4000] += 1.0  # one wrong centre: kept as measured, and its neighbours ignore it
    fitted, keep, _ = smooth_along_lines(x, y, column, 200, radius=2)
    assert fitted[4000] == x[4000]
    near = [4000 - 40, 4000 + 40]  # the same line on the rows above and below
    assert np.all(np.abs(fitted[near] - true[near]) < 0.1)
    # A jump of more than max_step_px splits a line: no row is pulled across it.
    x2, y2, c2, t2 = _lines(noise=0.0)
    x2 = np.where(y2 >= 100, x2 + 3.0, x2)
    t2 = np.where(y2 >= 100, t2 + 3.0, t2)
    fitted2, _, _ = smooth_along_lines(x2, y2, c2, 200, radius=3)
    assert np.max(np.abs(fitted2 - t2)) < 0.01


def test_fit_along_lines_threads_change_nothing():
    x, y, column, true = _lines(noise=0.05)
    one, keep1, s1 = smooth_along_lines(x, y, column, 200, radius=5)
    two, keep2, s2 = smooth_along_lines(x, y, column, 200, radius=5, threads=3)
    assert np.array_equal(one, two) and np.array_equal(keep1, keep2) and s1 == s2


def test_noise_is_measured_from_the_view():
    rng = np.random.default_rng(6)
    h, w = 256, 256
    level = np.full((h, w), 150.0)
    gain = 0.03  # DN² per DN, a 10 000 e⁻ full well
    white = np.clip(np.round(level + np.sqrt(gain * level) * rng.standard_normal((h, w))), 0, 255).astype(np.uint8)
    black = np.clip(np.round(6.0 + 0.5 * rng.standard_normal((h, w))), 0, 255).astype(np.uint8)
    noise = measure_noise(white, black, np.ones((h, w), np.uint8))
    assert noise.gain == pytest.approx(gain, rel=0.25)
    assert 0.2 < noise.floor < 0.5  # read noise 0.25 + quantisation 0.08


@pytest.mark.parametrize("blur", [1.0, 2.5])
def test_default_decoder_on_sharp_and_blurred_views(blur):
    view = render_view(blur=blur, seed=7)
    obs = decode_view(view, DecodeParams())
    error = x_errors(obs)
    assert np.all(np.abs(error) < 1.0), "a column is wrong"
    old = decode_view(
        view, DecodeParams(subpixel="br4", along_line_rows=0, min_dominance=1.25, dominance_noise_sigmas=0)
    )
    # The defaults measure the lines better than the 2010 decoder, and find as many.
    assert np.sqrt(np.mean(error**2)) < 0.8 * np.sqrt(np.mean(x_errors(old) ** 2))
    assert len(obs) >= 0.98 * len(old)


def test_contrast_threshold_follows_the_noise():
    from pipeline.decode.noise import Noise, contrast_threshold

    black = np.full((64, 64), 6, np.uint8)
    valid = np.ones((64, 64), np.uint8)
    p = DecodeParams()
    quiet = contrast_threshold(Noise(0.03, 0.3), black, valid, p, np.uint8)
    loud = contrast_threshold(Noise(0.1, 1.0), black, valid, p, np.uint8)
    assert 2.0 <= quiet < loud <= 8.0  # never above min_contrast, never below 2 grey levels
    # 3 sigma of white - black at the threshold, sigma² = gain (2 b + c) + 2 floor.
    assert loud == pytest.approx(3 * np.sqrt(0.1 * (12 + loud) + 2.0), rel=1e-3)
    assert quiet == pytest.approx(3 * np.sqrt(0.03 * (12 + quiet) + 0.6), rel=1e-3)
    assert contrast_threshold(Noise(0.001, 0.01), black, valid, p, np.uint8) == 2.0  # the floor
    assert contrast_threshold(Noise(float("nan"), float("nan")), black, valid, p, np.uint8) == 8.0
    assert contrast_threshold(Noise(0.01, 0.1), black, valid, DecodeParams(min_contrast_sigmas=0), np.uint8) == 8.0
