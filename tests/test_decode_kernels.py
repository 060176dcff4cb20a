"""The decode kernels against plain numpy references, on random 8- and 16-bit inputs.

Each compiled kernel is called through its public wrapper (``band_peaks``,
``assign_columns``, ``peak_columns``, ``observation_arrays``, ``zero_crossing``) and the
Gray-code functions directly, and compared exactly (bits, NaN included) with a reference
written here from the wrapper's documented contract, one pixel or peak at a time where
that is the clearest. The inputs are drawn from few levels so that ties (equal shift
images, a peak at the saturation level, a dominance product landing on .5, a zero
contrast) happen often, plus the extremes of each dtype.
"""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.decode.graycode import (
    N_BITS,
    binary_to_gray,
    column_map,
    decode_gray_columns,
    gray_threshold,
    gray_to_binary,
)
from pipeline.decode.peaks import TESTS, assign_columns, band_peaks, observation_arrays, peak_columns
from pipeline.decode.subpixel import zero_crossing

DTYPES = (np.uint8, np.uint16)
SEEDS = (0, 1, 2)


def _levels(dtype, rng: np.random.Generator, shape, kind: str) -> np.ndarray:
    """Random samples: ``ties`` from 0 … 12 (many equal values), ``wide`` over the whole
    range with the extremes and their neighbours mixed in."""
    full = np.iinfo(dtype).max
    if kind == "ties":
        return rng.integers(0, 13, size=shape).astype(dtype)
    out = rng.integers(0, full + 1, size=shape, dtype=np.int64)
    extremes = np.array([0, 1, full // 2, full - 1, full])
    pick = rng.random(shape) < 0.2
    out[pick] = rng.choice(extremes, size=int(pick.sum()))
    return out.astype(dtype)


# -- band_peaks --------------------------------------------------------------------------


def _peak_maps(dtype, seed: int, kind: str, h: int = 14, w: int = 41, radius: int = 2):
    """band_peaks's inputs, random but shaped like the decoder's."""
    rng = np.random.default_rng(seed)
    label = rng.integers(0, 9, size=(h, w)).astype(np.uint8)
    label[rng.random((h, w)) < 0.3] = 0
    peak_value = _levels(dtype, rng, (h, w), kind)
    # The brightest image: mostly the kept peak itself (a tie with it), sometimes brighter.
    bump = rng.choice([0, 0, 0, 1, 3], size=(h, w))
    first = np.clip(peak_value.astype(np.int64) + bump, 0, np.iinfo(dtype).max).astype(dtype)
    second = _levels(dtype, rng, (h, w), kind)
    tie = rng.random((h, w)) < 0.15  # the second as bright as the peak
    second[tie] = peak_value[tie]
    black = _levels(dtype, rng, (h, w), kind) // 3
    contrast = _levels(dtype, rng, (h, w), kind)
    contrast[rng.random((h, w)) < 0.1] = 0
    contrast[rng.random((h, w)) < 0.1] = 1  # quality capped
    window_valid = (rng.random((h, w)) < 0.8).astype(np.uint8)
    # The decoder's window never leaves the image row (the valid mask is eroded).
    window_valid[:, :radius] = 0
    window_valid[:, w - radius :] = 0
    lines = _levels(dtype, rng, (8, h, w), kind)
    return dict(
        label=label,
        peak_value=peak_value,
        first=first,
        second=second,
        black=black,
        contrast=contrast,
        window_valid=window_valid,
        lines=lines,
    )


def _band_peaks_reference(rows: slice, cols: slice, maps: dict, min_dominance: float, saturation: float, radius: int):
    """band_peaks's contract, pixel by pixel in row-major order."""
    label, peak_value = maps["label"], maps["peak_value"]
    full = int(np.iinfo(peak_value.dtype).max)
    w = label.shape[1]
    kept: dict[str, list] = {"x": [], "row": [], "label": [], "quality": [], "window": []}
    counts = dict.fromkeys(TESTS, 0)
    for r in range(rows.start, rows.stop):
        for c in range(cols.start, cols.stop):
            k = int(label[r, c])
            if k == 0:
                continue
            peak, b = int(peak_value[r, c]), int(maps["black"][r, c])
            f_peak = max(peak - b, 0)
            f_other = max(int(maps["second"][r, c]) - b, 0)
            if (
                peak < int(maps["first"][r, c])
                or f_peak <= f_other
                or f_peak < min(np.rint(f_other * min_dominance), full)
            ):
                counts["not_dominant"] += 1
                continue
            if maps["window_valid"][r, c] == 0:
                counts["near_invalid"] += 1
                continue
            if peak >= saturation:
                counts["saturated"] += 1
                continue
            cr = float(maps["contrast"][r, c])
            quality = min(np.rint((f_peak - f_other) * 255.0 / cr), full) if cr > 0 else 0
            j = np.arange(c - radius, c + radius + 1)
            diff = maps["lines"][k - 1, r, j].astype(np.int64) - maps["black"][r, j].astype(np.int64)
            with np.errstate(divide="ignore", invalid="ignore"):
                window = diff.astype(np.float32) / maps["contrast"][r, j].astype(np.float32)
            for name, value in zip(kept, (c, r, k, quality, window)):
                kept[name].append(value)
    n = len(kept["x"])
    out = {
        "x": np.array(kept["x"], np.int32),
        "row": np.array(kept["row"], np.int32),
        "label": np.array(kept["label"], np.uint8),
        "quality": np.array(kept["quality"], peak_value.dtype),
        "window": np.array(kept["window"], np.float32).reshape(n, 2 * radius + 1),
    }
    out["idx"] = out["row"].astype(np.int64) * w + out["x"]
    return out, counts


def _run_band_peaks(rows, cols, maps, min_dominance, saturation, radius):
    capacity = int(np.count_nonzero(maps["label"][rows, cols]))
    return band_peaks(
        rows, cols, **maps, min_dominance=min_dominance, saturation=saturation, radius=radius, capacity=capacity
    )


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kind", ["ties", "wide"])
@pytest.mark.parametrize("seed", SEEDS)
def test_band_peaks_matches_the_reference(dtype, kind, seed):
    maps = _peak_maps(dtype, seed, kind)
    h, w = maps["label"].shape
    # The saturation level on a sample present in the data (peaks at it are saturated),
    # then between two levels; dominance 1.5 lands odd f_other on .5 (rounded to even).
    saturation = float(np.median(maps["peak_value"])) + (0.5 if seed == 2 else 0.0)
    for rows, cols in ((slice(0, h), slice(0, w)), (slice(3, 11), slice(5, 30)), (slice(4, 4), slice(0, w))):
        for min_dominance in (1.0, 1.5, 2.0):
            got = _run_band_peaks(rows, cols, maps, min_dominance, saturation, radius=2)
            want, counts = _band_peaks_reference(rows, cols, maps, min_dominance, saturation, radius=2)
            for name, value in want.items():
                np.testing.assert_array_equal(getattr(got, name), value, err_msg=name)
                assert getattr(got, name).dtype == value.dtype, name
            assert got.rejected == counts
    # Every test and both quality branches were reached at least once (else the inputs
    # say nothing about them).
    got = _run_band_peaks(slice(0, h), slice(0, w), maps, 1.5, saturation, radius=2)
    assert all(got.rejected[name] > 0 for name in TESTS), got.rejected
    assert len(got.x) > 0


def test_band_peaks_quality_is_capped_at_the_dtype_and_zero_without_contrast():
    for dtype in DTYPES:
        full = np.iinfo(dtype).max
        h, w, radius = 3, 9, 1
        maps = dict(
            label=np.zeros((h, w), np.uint8),
            peak_value=np.zeros((h, w), dtype),
            first=np.zeros((h, w), dtype),
            second=np.zeros((h, w), dtype),
            black=np.zeros((h, w), dtype),
            contrast=np.ones((h, w), dtype),
            window_valid=np.ones((h, w), np.uint8),
            lines=np.zeros((8, h, w), dtype),
        )
        # (1, 2): peak full - 1 over contrast 1, capped; (1, 5): no contrast, quality 0.
        for c, contrast in ((2, 1), (5, 0)):
            maps["label"][1, c] = 3
            maps["peak_value"][1, c] = maps["first"][1, c] = full - 1
            maps["contrast"][1, c] = contrast
        got = _run_band_peaks(slice(0, h), slice(0, w), maps, 2.0, float(full), radius)
        assert got.x.tolist() == [2, 5] and got.row.tolist() == [1, 1] and got.label.tolist() == [3, 3]
        assert got.quality.tolist() == [full, 0]
        want, _ = _band_peaks_reference(slice(0, h), slice(0, w), maps, 2.0, float(full), radius)
        np.testing.assert_array_equal(got.window, want["window"])  # 0 / 0 is NaN, as in numpy
        assert np.isnan(got.window[1, 1])


def test_band_peaks_of_an_empty_rectangle_or_no_peaks():
    maps = _peak_maps(np.uint8, 0, "ties")
    maps["label"][:] = 0
    got = _run_band_peaks(slice(0, 14), slice(0, 41), maps, 1.5, 200.0, 2)
    assert len(got.x) == len(got.window) == 0 and got.window.shape == (0, 5)
    assert got.rejected == dict.fromkeys(TESTS, 0)


# -- columns -------------------------------------------------------------------------------


def _line_column_reference(shift: np.ndarray, gray: np.ndarray) -> np.ndarray:
    """The column ≡ shift (mod 8) with -4 <= column - gray <= 3."""
    shift, gray = shift.astype(np.int64), gray.astype(np.int64)
    return (gray + np.mod(shift - gray + 4, 8) - 4).astype(np.int32)


def test_assign_columns_matches_the_reference_over_every_residue():
    gray = np.arange(-20, 1044)  # negatives and beyond 10 bits too
    shift, gray = np.meshgrid(np.arange(8), gray)
    got = assign_columns(shift, gray)
    assert got.dtype == np.int32 and got.shape == shift.shape
    np.testing.assert_array_equal(got, _line_column_reference(shift, gray))
    assert np.all(np.mod(got - shift, 8) == 0)
    assert np.all((got - gray >= -4) & (got - gray <= 3))
    # Other integer dtypes and broadcasting: as int32.
    np.testing.assert_array_equal(
        assign_columns(np.uint8(5), np.arange(30, dtype=np.int16)),
        _line_column_reference(np.full(30, 5), np.arange(30)),
    )


@pytest.mark.parametrize("seed", SEEDS)
def test_peak_columns_matches_the_reference(seed):
    rng = np.random.default_rng(seed)
    h, w, width, n = 20, 30, 800, 3000
    lut = gray_to_binary(np.arange(1 << N_BITS, dtype=np.int32))
    code = rng.integers(0, 1 << N_BITS, size=(h, w)).astype(np.uint16)
    code[0, :4] = binary_to_gray(np.array([0, 1, width - 1, width]))  # the projector's edges
    idx = rng.integers(0, h * w, size=n).astype(np.int64)
    idx[:4] = np.arange(4)
    label = rng.integers(1, 9, size=n).astype(np.uint8)
    row = (idx // w).astype(np.int32)
    max_code_offset, max_offset = 2, 0.75
    delta = rng.choice(np.float32([0.0, 0.3, -0.75, 0.75, 0.7500001, -1.0, np.nan, np.inf]), size=n)
    column, key, reason = peak_columns(idx, label, row, delta, code, lut, width, max_code_offset, max_offset)
    gray = lut[code.ravel()[idx]]
    want = _line_column_reference(label.astype(np.int64) - 1, gray)
    np.testing.assert_array_equal(column, want)
    np.testing.assert_array_equal(key, (row.astype(np.int64) * width + want).astype(np.int32))
    expected = np.select(
        [np.abs(want - gray) > max_code_offset, (want < 0) | (want >= width), ~(np.abs(delta) <= max_offset)],
        [1, 2, 3],
        0,
    ).astype(np.uint8)
    np.testing.assert_array_equal(reason, expected)
    assert column.dtype == key.dtype == np.int32 and reason.dtype == np.uint8
    assert set(np.unique(reason)) == {0, 1, 2, 3}  # every reason reached


@pytest.mark.parametrize("dtype", DTYPES)
def test_observation_arrays_matches_the_reference(dtype):
    rng = np.random.default_rng(3)
    h, w, n = 10, 25, 400
    white = _levels(dtype, rng, (h, w), "wide")
    idx = rng.integers(0, h * w, size=n).astype(np.int64)
    x, row = (idx % w).astype(np.int32), (idx // w).astype(np.int32)
    column = rng.integers(0, 800, size=n).astype(np.int32)
    delta = rng.uniform(-0.5, 0.5, size=n).astype(np.float32)
    quality = _levels(dtype, rng, n, "wide")  # 16-bit quality beyond 255 is capped at 1
    keep = rng.permutation(n)[: n // 2]  # any subset, in any order
    got = observation_arrays(keep, x, row, column, delta, quality, idx, white)
    want = {
        "x": x[keep].astype(np.float64) + delta[keep].astype(np.float64),
        "y": row[keep].astype(np.float64),
        "column": column[keep],
        "quality": np.minimum(quality[keep].astype(np.float32) * np.float32(1 / 255), np.float32(1.0)),
        "white": white.ravel()[idx[keep]].astype(np.float32),
    }
    assert set(got) == set(want)
    for name, value in want.items():
        np.testing.assert_array_equal(got[name], value, err_msg=name)
        assert got[name].dtype == value.dtype, name
    assert got["quality"].max() == 1.0 and got["quality"].min() == 0.0


# -- the sub-pixel zero crossing -------------------------------------------------------------


def _zero_crossing_reference(g_left, g_mid, g_right, dtype):
    """zero_crossing's contract, one peak at a time: the division in the samples'
    precision (float64 for integers), ``- 1`` in float64."""
    kind = g_mid.dtype.type if np.issubdtype(g_mid.dtype, np.floating) else np.float64
    out = np.empty(len(g_mid), dtype)
    with np.errstate(divide="ignore", invalid="ignore"):
        for i in range(len(g_mid)):
            left, mid, right = kind(g_left[i]), kind(g_mid[i]), kind(g_right[i])
            if mid == 0:
                out[i] = 0.0
            elif mid < 0:  # between x and x + 1
                out[i] = mid / (mid - right)
            else:  # between x - 1 and x; a NaN sample ends here too
                out[i] = float(left / (left - mid)) - 1.0
    return out


@pytest.mark.parametrize("samples", ["int32", "float32", "float64"])
@pytest.mark.parametrize("out", [np.float32, np.float64])
def test_zero_crossing_matches_the_reference(samples, out):
    rng = np.random.default_rng(4)
    n = 4000
    values = np.array([-3, -2, -1, 0, 1, 2, 3, 255, -255, 65535, -65535])
    g = rng.choice(values, size=(3, n)).astype(samples)
    if samples != "int32":
        g = g + rng.choice([0.0, 0.25, -0.5], size=(3, n)).astype(samples)
        g[rng.random((3, n)) < 0.02] = np.nan
    got = zero_crossing(g[0], g[1], g[2], out)
    assert got.dtype == out
    np.testing.assert_array_equal(got, _zero_crossing_reference(g[0], g[1], g[2], out))
    finite = np.isfinite(got)
    assert finite.any() and (~finite).any()
    # Where the bracketing pair changes sign, the zero lies in it.
    left, mid, right = g.astype(np.float64)
    changes = ((mid < 0) & (right > 0)) | ((mid > 0) & (left < 0))
    assert changes.any() and np.all((got[changes] >= -1.0) & (got[changes] <= 1.0))


# -- Gray code ------------------------------------------------------------------------------


def _gray_to_binary_reference(code: int) -> int:
    value = 0
    while code:
        value ^= code
        code >>= 1
    return value


def test_gray_to_binary_on_every_16_bit_code():
    codes = np.arange(1 << 16, dtype=np.uint16)
    got = gray_to_binary(codes)
    assert got.dtype == np.uint16
    assert got.tolist() == [_gray_to_binary_reference(c) for c in range(1 << 16)]
    np.testing.assert_array_equal(binary_to_gray(got), codes)
    np.testing.assert_array_equal(gray_to_binary(codes.astype(np.int32)), got)  # signed, same values
    # Neighbouring values differ by one bit in Gray code.
    gray = binary_to_gray(np.arange(1 << 16, dtype=np.int64))
    assert all(bin(v).count("1") == 1 for v in (gray[1:] ^ gray[:-1]).tolist())


def test_gray_threshold_is_the_floor_of_the_mean_for_every_8_bit_pair():
    white, black = (a.astype(np.uint8) for a in np.meshgrid(np.arange(256), np.arange(256)))
    got = gray_threshold(white, black)
    assert got.dtype == np.uint8
    np.testing.assert_array_equal(got, (white.astype(np.int64) + black) // 2)


def test_gray_threshold_16_bit():
    rng = np.random.default_rng(5)
    white = rng.integers(0, 1 << 16, size=(256, 256), dtype=np.int64)
    black = rng.integers(0, 1 << 16, size=(256, 256), dtype=np.int64)
    edge = np.array([0, 1, 2, 32767, 32768, 65533, 65534, 65535])
    white[:8, :8], black[:8, :8] = np.meshgrid(edge, edge)  # every pair of the extremes
    white[8, :] = black[8, :] + 1  # odd sums
    white, black = np.clip(white, 0, 65535).astype(np.uint16), black.astype(np.uint16)
    got = gray_threshold(white, black)
    assert got.dtype == np.uint16
    np.testing.assert_array_equal(got, (white.astype(np.int64) + black) // 2)


def _decode_reference(white, black, bits):
    threshold = (white.astype(np.int64) + black) // 2
    lit = bits.astype(np.int64) > threshold  # a sample at the threshold is dark
    weights = 1 << np.arange(len(bits) - 1, -1, -1)
    code = np.tensordot(weights, lit.astype(np.int64), axes=1)
    column = np.vectorize(_gray_to_binary_reference)(code).astype(np.int16)
    margin = np.abs(bits.astype(np.int64) - threshold).min(axis=0).astype(white.dtype)
    return column, margin


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("kind", ["ties", "wide"])
def test_decode_gray_columns_and_column_map_match_the_reference(dtype, kind):
    rng = np.random.default_rng(6)
    h, w = 24, 31
    white, black = _levels(dtype, rng, (h, w), kind), _levels(dtype, rng, (h, w), kind)
    bits = _levels(dtype, rng, (N_BITS, h, w), kind)
    # Some bits exactly at the threshold (ties count dark) and one above it.
    threshold = ((white.astype(np.int64) + black) // 2).astype(dtype)
    at = rng.random((N_BITS, h, w)) < 0.2
    bits[at] = np.broadcast_to(threshold, bits.shape)[at]
    column, margin = decode_gray_columns(white, black, bits)
    want_column, want_margin = _decode_reference(white, black, bits)
    assert column.dtype == np.int16 and margin.dtype == dtype
    np.testing.assert_array_equal(column, want_column)
    np.testing.assert_array_equal(margin, want_margin)
    assert (margin == 0).any()
    assert decode_gray_columns(white, black, bits, with_margin=False)[1] is None
    np.testing.assert_array_equal(decode_gray_columns(white, black, bits, with_margin=False)[0], want_column)
    for min_contrast in (0, 1, 5, float(np.iinfo(dtype).max)):
        col, valid = column_map(white, black, bits, min_contrast)
        # white below black has no contrast (a saturating difference), never a negative one
        want_valid = np.maximum(white.astype(np.int64) - black, 0) >= min_contrast
        np.testing.assert_array_equal(valid, want_valid)
        np.testing.assert_array_equal(col, np.where(want_valid, want_column, -1))
