"""The compiled passes of the phase-gray decoder (pipeline.patterns.phase_decode) against plain
numpy references of what each computes, and the decoder's independence of image order and
thread count."""

from __future__ import annotations

import math

import numpy as np
import pytest

import pipeline.patterns.phase_decode as pd
from pipeline import patterns as registry
from pipeline.decode.params import DecodeParams
from pipeline.parallel import split_range
from tests.test_patterns import shoot, warp


def _view(seed: int = 0):
    """Images of the synthetic surface with a dark patch (no contrast), a saturated patch and
    a patch whose finest Gray bit is inverted (its half period moves by P/2: code and phase
    disagree wherever the phase is not near a quarter period)."""
    codec = registry.build("phase-gray", {"steps": 8, "period": 8}, 800, 600)
    images = shoot(codec, seed=seed).copy()
    images[:, 10:20, 30:50] = images[1, 10:20, 30:50]  # every image as black: no contrast
    images[2, 40:45, 60:70] = 255  # one fringe sample clipped
    images[-1, 80:90, 150:160] = 255 - images[-1, 80:90, 150:160]
    return codec, images


def _reference_unwrap(codec, images, params: DecodeParams):
    """numpy: the fused kernel's outputs (u, phase, ratio, modulation, status), step by step."""
    white, black = images[0], images[1]
    n, P = codec.steps, float(codec.period)
    contrast = white.astype(np.float32) - black.astype(np.float32)
    valid = contrast >= np.float32(params.phase_min_contrast)
    sin_k, cos_k = pd.fringe_weights(n)
    S = np.zeros(white.shape, np.float32)
    C = np.zeros(white.shape, np.float32)
    for k in range(n):  # float32 sums, in fringe order
        S += sin_k[k] * images[2 + k].astype(np.float32)
        C += cos_k[k] * images[2 + k].astype(np.float32)
    peak = images[2 : 2 + n].max(axis=0)
    mid = white.astype(np.int32) + black.astype(np.int32)
    code = np.zeros(white.shape, np.int64)
    for img in images[2 + n :]:
        code = (code << 1) | (2 * img.astype(np.int32) > mid)
    binary = code.copy()
    shift = 1
    while shift < 16:
        binary ^= binary >> shift
        shift <<= 1
    s, c = S.astype(np.float64), C.astype(np.float64)
    f = np.arctan2(s, c)
    f = np.where(f < 0, f + 2 * math.pi, f)
    m_abs = np.float64(np.float32(2.0 / n)) * np.sqrt(s * s + c * c)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = m_abs / contrast
    coarse = binary * (P * 0.5) + P * 0.25
    frac = f / (2 * math.pi)
    col = P * (np.floor((coarse - P * frac) / P + 0.5) + frac)
    status = np.zeros(white.shape, np.uint8)
    status[np.abs(coarse - col) > np.float32(params.phase_max_code_error * P)] = 3
    status[(status == 0) & ((col < -0.5) | (col > codec.projector_width - 0.5))] = 4
    status[peak >= params.saturation_level] = 1
    status[~valid] = 255
    return (
        np.where(valid, col, np.nan).astype(np.float32),
        np.where(valid, f, 0).astype(np.float32),
        np.where(valid, ratio, 0).astype(np.float32),
        np.where(valid, m_abs, 0).astype(np.float32),
        status,
    )


def _run_unwrap(codec, images, params: DecodeParams, threads: int):
    h, w = images[0].shape
    out = [np.full((h, w), -7, np.float32) for _ in range(4)] + [np.full((h, w), 77, np.uint8)]
    sin_k, cos_k = pd.fringe_weights(codec.steps)
    fringes = pd._image_list(list(images[2 : 2 + codec.steps]))
    bits = pd._image_list(list(images[2 + codec.steps :]))
    for a, b in split_range(h, threads):
        pd._unwrap(
            images[0],
            images[1],
            fringes,
            bits,
            sin_k,
            cos_k,
            np.float32(2.0 / codec.steps),
            float(codec.period),
            np.float32(params.phase_min_contrast),
            np.float32(params.saturation_level),
            np.float32(params.phase_max_code_error * codec.period),
            np.float32(codec.projector_width - 0.5),
            a,
            b,
            *out,
        )
    return out


def test_fused_unwrap_is_the_numpy_reference():
    codec, images = _view()
    params = DecodeParams()
    want = _reference_unwrap(codec, images, params)
    got = _run_unwrap(codec, images, params, threads=3)
    names = ("u", "phase", "ratio", "modulation")
    for name, g, r in zip(names, got[:4], want[:4]):
        np.testing.assert_allclose(g, r, rtol=1e-6, atol=1e-6, equal_nan=True, err_msg=name)
    assert np.array_equal(got[4], want[4])
    status = got[4]
    assert (status[10:20, 30:50] == 255).all()  # the dark patch
    assert (status[40:45, 60:70] == 1).all()  # clipped
    assert (status[80:90, 150:160] == 3).mean() > 0.3, (status[80:90, 150:160] == 3).mean()  # inverted bit
    assert (status == 0).mean() > 0.9
    # The same in one band as in three.
    one = _run_unwrap(codec, images, params, threads=1)
    for g, o in zip(got, one):
        assert np.array_equal(g, o, equal_nan=True)


def test_table_correction_is_the_window_mean_of_the_table():
    rng = np.random.default_rng(3)
    h, w = pd.CORRECT_CHUNK_ROWS * 3 + 7, 53  # several chunks, a short last one
    phase = rng.uniform(0, 2 * np.pi, (h, w)).astype(np.float32)
    status = np.where(rng.random((h, w)) < 0.15, 6, 0).astype(np.uint8)
    used = rng.choice(np.array([0, 5, 7, 9], np.uint8), (h, w))
    kept = status == 0
    # used = 9 only where the whole window is kept (as the fits leave it).
    whole = np.zeros((h, w), bool)
    whole[1:-1, 1:-1] = np.all(
        [kept[1 + dy : h - 1 + dy, 1 + dx : w - 1 + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=0
    )
    used[(used == 9) & ~whole] = 7
    used[~kept] = 0
    table = rng.normal(0, 0.01, pd.PHASE_BINS).astype(np.float32)
    fitted0 = rng.normal(100, 1, (h, w)).astype(np.float32)
    # Reference: the table linearly interpolated between bin centres (periodic), 0 where not
    # kept, averaged over each pixel's window of kept samples.
    n = table.size
    t = phase.astype(np.float64) * (n / (2 * np.pi)) - 0.5
    i0 = np.floor(t).astype(int)
    value = np.where(kept, table[i0 % n] * (1 - (t - i0)) + table[(i0 + 1) % n] * (t - i0), 0.0)
    pad_v = np.pad(value, 1)
    pad_k = np.pad(kept, 1).astype(float)
    sums = sum(pad_v[1 + dy : h + 1 + dy, 1 + dx : w + 1 + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1))
    counts = sum(pad_k[1 + dy : h + 1 + dy, 1 + dx : w + 1 + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1))
    want = np.where(used > 0, fitted0 - sums / np.maximum(counts, 1), fitted0).astype(np.float32)
    for parts in (1, 2, 5):
        fitted = fitted0.copy()
        for a, b in split_range(h, parts):
            pd._correct(fitted, phase, status, used, table, a, b)
        np.testing.assert_allclose(fitted, want, rtol=0, atol=2e-5)
        assert np.array_equal(fitted[used == 0], fitted0[used == 0])


def test_outputs_in_bands_are_the_kept_pixels_in_row_order():
    rng = np.random.default_rng(5)
    h, w = 37, 41
    status0 = rng.choice(np.array([0, 0, 0, 2, 3, 255], np.uint8), (h, w))
    used = rng.integers(0, 10, (h, w)).astype(np.uint8)
    fitted = rng.normal(300, 5, (h, w)).astype(np.float32)
    ratio = rng.uniform(-0.2, 1.3, (h, w)).astype(np.float32)
    white = rng.integers(0, 256, (h, w)).astype(np.uint8)
    inconsistent = pd.REJECT_REASONS.index("inconsistent") + 1
    status_want = status0.copy()
    status_want[(status0 == 0) & (used < pd.MIN_WINDOW_SAMPLES)] = inconsistent
    ys, xs = np.nonzero(status_want == 0)
    for threads in (1, 3):
        status = status0.copy()
        out = pd._outputs(status, fitted, used, ratio, white, split_range(h, threads), threads)
        x, y, col, quality, grey, counts = out
        assert np.array_equal(status, status_want)
        assert np.array_equal(x, xs) and np.array_equal(y, ys)
        assert np.array_equal(col, fitted[ys, xs].astype(np.float64))
        assert np.array_equal(quality, np.clip(ratio[ys, xs], 0, 1)) and np.array_equal(grey, white[ys, xs])
        assert np.array_equal(counts, np.bincount(status_want.ravel(), minlength=256))


def test_decoder_result_does_not_depend_on_image_order_or_threads():
    codec, images = _view(seed=1)
    params = DecodeParams()
    ref = pd.decode_phase(codec, images, params, threads=1)
    order = np.random.default_rng(0).permutation(len(images))
    decoder = pd.PhaseDecoder(codec, images.shape[1:], params, threads=2)
    for index in order:
        decoder.add(int(index), images[index])
    got = decoder.finish()
    for name in ("x", "y", "column", "quality", "white"):
        assert np.array_equal(getattr(got, name), getattr(ref, name)), name
    assert got.rejected == ref.rejected and got.valid_pixels == ref.valid_pixels
    err = got.column - warp(got.x, got.y)
    assert np.sqrt(np.mean(err[np.abs(got.x - 119.5) > 3] ** 2)) < 0.05


def test_decoder_refuses_a_repeated_or_missing_image():
    codec, images = _view()
    decoder = pd.PhaseDecoder(codec, images.shape[1:], DecodeParams())
    decoder.add(0, images[0])
    with pytest.raises(ValueError, match="given twice"):
        decoder.add(0, images[0])
    with pytest.raises(ValueError, match="uint16"):
        decoder.add(1, images[1].astype(np.uint16))
    with pytest.raises(ValueError, match="were not given"):
        decoder.finish()
