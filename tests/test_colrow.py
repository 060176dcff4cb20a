"""Decoding gray-colrow-inv against patterns rendered through a known smooth warp."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline.calibrate.colrow import N_BITS, decode_colrow, decode_colrow_files
from pipeline.errors import SessionError

H, W = 150, 200  # camera
PROJECTOR = (100, 70)  # the warp reaches u = 114, v = 82: codes beyond the projector must be rejected
SUPERSAMPLE = 5


def warp(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Known camera → projector map, about 2 camera px per projector px, gently curved.

    x, y : camera coordinates (px). Returns u, v projector coordinates (px, OpenCV centres).
    """
    u = 12.0 + 0.47 * x + 0.06 * y + 2.0e-4 * x * y - 1.5e-4 * x * x
    v = 9.0 - 0.05 * x + 0.52 * y + 1.2e-4 * y * y + 1.0e-4 * x * y
    return u, v


def gray_bits(code: np.ndarray) -> list[np.ndarray]:
    """The 10 Gray-code bit planes of integer codes, most significant first."""
    g = code ^ (code >> 1)
    return [((g >> (N_BITS - 1 - i)) & 1).astype(np.float64) for i in range(N_BITS)]


def render(albedo: np.ndarray, noise: float, seed: int = 0, blur: float = 0.8) -> list[np.ndarray]:
    """The 42 images of gray-colrow-inv seen through :func:`warp`, 8-bit.

    Each camera pixel averages SUPERSAMPLE² samples of the projected pattern (projector
    pixel ``c`` covers ``[c - 0.5, c + 0.5)``), then a Gaussian blur of ``blur`` px (the
    lens), then grey = 10 + 200 · albedo · lit + Gaussian noise of ``noise`` levels.
    """
    s = (np.arange(SUPERSAMPLE) + 0.5) / SUPERSAMPLE - 0.5
    ys = np.arange(H)[:, None, None, None] + s[None, None, :, None]
    xs = np.arange(W)[None, :, None, None] + s[None, None, None, :]
    u, v = warp(
        np.broadcast_to(xs, (H, W, SUPERSAMPLE, SUPERSAMPLE)), np.broadcast_to(ys, (H, W, SUPERSAMPLE, SUPERSAMPLE))
    )
    col = np.floor(u + 0.5).astype(np.int64)
    row = np.floor(v + 0.5).astype(np.int64)
    inside = (col >= 0) & (col < 1024) & (row >= 0) & (row < 1024)  # the 10-bit patterns' extent
    col, row = np.clip(col, 0, 1023), np.clip(row, 0, 1023)
    rng = np.random.default_rng(seed)

    def shoot(lit: np.ndarray) -> np.ndarray:
        lit = (lit * inside).mean(axis=(2, 3))
        lit = cv2.GaussianBlur(lit, (0, 0), blur)
        grey = 10.0 + 200.0 * albedo * lit + rng.normal(0.0, noise, (H, W))
        return np.clip(np.rint(grey), 0, 255).astype(np.uint8)

    ones = np.ones(col.shape)
    images = [shoot(ones), shoot(0 * ones)]
    for bits in (gray_bits(col), gray_bits(row)):
        images += [shoot(b) for b in bits] + [shoot(1.0 - b) for b in bits]
    return images


def truth() -> tuple[np.ndarray, np.ndarray]:
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    return warp(x, y)


def on_projector() -> np.ndarray:
    """(H, W) bool: pixels that see the projector at least 1.5 px inside its edge, less a 3-px image border."""
    ut, vt = truth()
    return _interior((ut < PROJECTOR[0] - 1.5) & (vt < PROJECTOR[1] - 1.5))


@pytest.fixture(scope="module")
def clean():
    return render(np.ones((H, W)), noise=0.5)


def _interior(mask: np.ndarray) -> np.ndarray:
    """Mask less a 3-px border of the image (edges need a neighbour on each side)."""
    m = mask.copy()
    m[:3], m[-3:], m[:, :3], m[:, -3:] = False, False, False, False
    return m


def test_integer_codes_are_the_projector_pixels(clean):
    d = decode_colrow(clean, PROJECTOR, subpixel=False)
    ut, vt = truth()
    m = d.mask
    assert m[on_projector()].mean() > 0.99
    # A pixel centre maps into projector pixel round(u); only pixels blurred across an edge may differ by 1.
    assert np.mean(d.u[m] == np.floor(ut[m] + 0.5)) > 0.6
    assert np.max(np.abs(d.u[m] - ut[m])) < 1.5 and np.max(np.abs(d.v[m] - vt[m])) < 1.5
    assert 0.25 < np.sqrt(np.mean((d.u[m] - ut[m]) ** 2)) < 0.4  # quantisation: 1/sqrt(12) px


def test_subpixel_edges_recover_the_warp(clean):
    d = decode_colrow(clean, PROJECTOR, subpixel=True)
    ut, vt = truth()
    m = _interior(d.mask)
    assert m[on_projector()].mean() > 0.97
    eu, ev = d.u[m] - ut[m], d.v[m] - vt[m]
    rms_u, rms_v = np.sqrt(np.mean(eu**2)), np.sqrt(np.mean(ev**2))
    assert rms_u < 0.03 and rms_v < 0.03, (rms_u, rms_v)
    assert abs(eu.mean()) < 0.01 and abs(ev.mean()) < 0.01  # no half-pixel convention slip
    assert np.percentile(np.abs(np.r_[eu, ev]), 99.9) < 0.12
    assert d.u.dtype == np.float32 and d.white.dtype == np.float32 and d.mask.dtype == bool


def test_plane_fit_method_is_unbiased_but_less_accurate_than_edges(clean):
    ut, vt = truth()
    rms = {}
    for method in ("edges", "plane"):
        d = decode_colrow(clean, PROJECTOR, subpixel=True, method=method)
        m = _interior(d.mask)
        e = np.r_[d.u[m] - ut[m], d.v[m] - vt[m]]
        assert abs(e.mean()) < 0.01
        rms[method] = np.sqrt(np.mean(e**2))
    # Measured 0.014 (edges) and 0.026 px (7x7 plane): the plane also smooths the warp's curvature.
    assert rms["plane"] < 0.05 and rms["plane"] > 1.3 * rms["edges"], rms


def test_noisy_camera_still_well_below_a_tenth_of_a_pixel():
    images = render(np.ones((H, W)), noise=2.0, seed=3)
    d = decode_colrow(images, PROJECTOR)
    ut, vt = truth()
    m = _interior(d.mask)
    assert m[on_projector()].mean() > 0.95
    rms = np.sqrt(np.mean(np.r_[d.u[m] - ut[m], d.v[m] - vt[m]] ** 2))
    assert rms < 0.06, rms


def test_more_edges_per_side_average_the_noise_down():
    """A dim surface (60 grey levels of contrast) under heavy noise (8 levels)."""
    images = render(np.full((H, W), 0.3), noise=8.0, seed=5)
    ut, vt = truth()
    rms = {}
    for k in (1, 2):
        d = decode_colrow(images, PROJECTOR, edges_per_side=k)
        m = _interior(d.mask)
        assert m[on_projector()].mean() > 0.95
        e = np.r_[d.u[m] - ut[m], d.v[m] - vt[m]]
        assert abs(e.mean()) < 0.01
        rms[k] = np.sqrt(np.mean(e**2))
    # Measured 0.072 and 0.049 px.
    assert rms[1] < 0.1 and rms[2] < 0.8 * rms[1], rms


def test_dark_and_outside_regions_are_masked():
    albedo = np.ones((H, W))
    albedo[40:80, 30:70] = 0.02  # 4 grey levels of contrast: below min_contrast
    images = render(albedo, noise=1.0, seed=1)
    d = decode_colrow(images, PROJECTOR)
    ut, vt = truth()
    assert not d.mask[40:80, 30:70].any()
    assert np.isnan(d.u[40:80, 30:70]).all() and np.isnan(d.v[40:80, 30:70]).all()
    # Columns >= 100 and rows >= 70 exist in the 10-bit patterns but not on this projector.
    outside = (ut >= PROJECTOR[0] + 0.5) | (vt >= PROJECTOR[1] + 0.5)
    assert outside.mean() > 0.2 and not d.mask[outside].any()
    inside = on_projector()
    inside[38:82, 28:72] = False
    good = _interior(d.mask)
    assert good[inside].mean() > 0.97
    assert np.max(np.abs(d.u[good] - ut[good])) < 0.3 and np.max(np.abs(d.v[good] - vt[good])) < 0.3


def test_noise_only_pixels_are_rejected():
    """Where the projector does not reach (pure camera noise) nothing is decoded."""
    rng = np.random.default_rng(7)
    images = [np.clip(rng.normal(30, 6, (H, W)), 0, 255).astype(np.uint8) for _ in range(42)]
    images[0] = np.full((H, W), 90, np.uint8)  # a white image bright enough to pass min_contrast
    d = decode_colrow(images, PROJECTOR)
    assert d.mask.mean() < 0.01


def test_sixteen_bit_images_give_the_same_result(clean):
    d8 = decode_colrow(clean, PROJECTOR)
    d16 = decode_colrow([im.astype(np.uint16) * 257 for im in clean], PROJECTOR)
    assert np.array_equal(d8.mask, d16.mask)
    np.testing.assert_allclose(d8.u[d8.mask], d16.u[d8.mask], atol=1e-4)


def test_files_round_trip_and_bad_files(clean, tmp_path):
    paths = []
    for k, im in enumerate(clean):
        paths.append(tmp_path / f"{k:02d}.png")
        cv2.imwrite(str(paths[-1]), im)
    d = decode_colrow_files(paths, PROJECTOR)
    ref = decode_colrow(clean, PROJECTOR)
    assert np.array_equal(d.mask, ref.mask)
    with pytest.raises(SessionError, match="42 images"):
        decode_colrow_files(paths[:41], PROJECTOR)
    paths[17].write_bytes(paths[17].read_bytes()[:200])
    with pytest.raises(SessionError, match="17.png"):
        decode_colrow_files(paths, PROJECTOR)
