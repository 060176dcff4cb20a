"""Decode stage: sub-pixel estimators, Gray code, line-shift decoding, image reading.

Known truth comes from two synthetic sources:

- line profiles: a one-projector-pixel box (2.5 camera px wide) blurred by a Gaussian
  and integrated over each camera pixel, in closed form, at known sub-pixel centres;
- a 20-image view rendered from a known smooth map u(x, y) of projector column per
  camera position: each pattern is integrated exactly over sub-pixel cells (u is
  linear inside a cell), blurred, averaged into pixels, given ambient light, albedo,
  noise and 8-bit quantisation.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d
from scipy.special import ndtr

from pipeline.decode import (
    DecodeParams,
    Observations,
    ViewDecoder,
    assign_columns,
    decode_gray_columns,
    decode_view,
    decode_view_files,
    gray_column_map,
    gray_to_binary,
    read_view_stack,
    subpixel_offsets,
)
from pipeline.decode.graycode import binary_to_gray, false_colour
from pipeline.decode.subpixel import RADIUS, br4
from pipeline.errors import SessionError

# -- line profiles -------------------------------------------------------------------

_INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)


def _psi(z: np.ndarray) -> np.ndarray:
    """Antiderivative of the normal CDF: d/dz psi = Phi."""
    return z * ndtr(z) + _INV_SQRT_2PI * np.exp(-0.5 * z * z)


def line_profile(i: np.ndarray, centre: np.ndarray, width: float = 2.5, sigma: float = 1.0) -> np.ndarray:
    """Pixel i's integral of a unit box of ``width`` px centred at ``centre``, blurred by sigma."""
    a, b, h = i + 0.5 - centre, i - 0.5 - centre, width / 2.0
    return sigma * (_psi((a + h) / sigma) - _psi((b + h) / sigma) - _psi((a - h) / sigma) + _psi((b - h) / sigma))


def profile_errors(method: str, noise: float, sigma: float = 1.0, n: int = 3000, seed: int = 1):
    """(true centres, estimated - true) for ``n`` lines of amplitude 150 grey levels."""
    rng = np.random.default_rng(seed)
    centre = 20.0 + rng.uniform(-0.5, 0.5, n)
    i = np.arange(41)
    f = 150.0 * line_profile(i[None, :], centre[:, None], sigma=sigma)
    if noise:
        f = np.round(f + noise * rng.standard_normal(f.shape))
    peak = np.argmax(f, axis=1)
    r = RADIUS[method]
    window = np.stack([f[np.arange(n), peak + j] for j in range(-r, r + 1)], axis=1)
    return centre, peak + subpixel_offsets(window, method) - centre


def worst_bias(centre: np.ndarray, error: np.ndarray) -> float:
    """Largest |mean error| over ten bins of the true sub-pixel phase."""
    phase = centre - np.round(centre)
    bins = np.clip(((phase + 0.5) * 10).astype(int), 0, 9)
    return float(max(abs(error[bins == b].mean()) for b in range(10)))


# Honest tolerances: measured values (docs/decode.md) plus about 30 %.
#                     method        clean bias, clean rms, noisy rms (noise 1.5 grey levels)
TOLERANCES = {
    "br4": (0.03, 0.022, 0.033),
    "blais_rioux4": (0.02, 0.015, 0.027),
    "gaussian3": (0.005, 0.004, 0.034),
    "parabolic": (0.03, 0.023, 0.042),
    "centre_of_mass": (0.14, 0.09, 0.094),
}


@pytest.mark.parametrize("method", sorted(TOLERANCES))
def test_estimator_errors_on_blurred_lines(method):
    max_bias, max_rms, max_noisy_rms = TOLERANCES[method]
    centre, error = profile_errors(method, noise=0.0)
    assert np.all(np.isfinite(error))
    assert worst_bias(centre, error) <= max_bias
    assert np.sqrt(np.mean(error**2)) <= max_rms
    _, noisy = profile_errors(method, noise=1.5)
    assert np.sqrt(np.mean(noisy**2)) <= max_noisy_rms


@pytest.mark.parametrize("method", sorted(TOLERANCES))
def test_estimators_are_symmetric(method):
    r = RADIUS[method]
    j = np.arange(-r, r + 1)
    centres = np.array([0.0, 0.13, -0.31, 0.45])
    window = 100.0 * line_profile(j[None, :], centres[:, None])
    delta = subpixel_offsets(window, method)
    mirrored = subpixel_offsets(window[:, ::-1], method)
    assert abs(delta[0]) < 1e-6
    np.testing.assert_allclose(mirrored, -delta, atol=1e-6)
    assert np.all(np.sign(delta[1:]) == np.sign(centres[1:]))


def test_br4_is_the_original_formula():
    # g(x) = f(x-1) - f(x+1) = -30 < 0, g(x+1) = f(x) - f(x+2) = 80: delta = -30 / (-30 - 80).
    right = br4(*np.array([[10.0], [50.0], [100.0], [80.0], [20.0]]))
    assert right[0] == pytest.approx(30.0 / 110.0)
    # Mirror: g(x) = 30 > 0, g(x-1) = f(x-2) - f(x) = -80: delta = -80 / (-80 - 30) - 1.
    left = br4(*np.array([[20.0], [80.0], [100.0], [50.0], [10.0]]))
    assert left[0] == pytest.approx(80.0 / 110.0 - 1.0)
    flat = br4(*np.array([[10.0], [50.0], [100.0], [50.0], [10.0]]))
    assert flat[0] == 0.0
    # Integer input (as gathered from images) gives the same.
    window = np.array([[10, 50, 100, 80, 20]], np.int16)
    assert subpixel_offsets(window, "br4")[0] == pytest.approx(30.0 / 110.0, rel=1e-6)


def test_subpixel_rejects_short_windows():
    with pytest.raises(ValueError, match="needs 7 samples"):
        subpixel_offsets(np.zeros((3, 5)), "blais_rioux4")
    with pytest.raises(ValueError, match="unknown"):
        subpixel_offsets(np.zeros((3, 5)), "magic")


# -- Gray code -----------------------------------------------------------------------


def test_gray_to_binary_inverts_gray_code():
    value = np.arange(1024, dtype=np.uint16)
    np.testing.assert_array_equal(gray_to_binary(binary_to_gray(value)), value)
    # Neighbouring columns differ in one bit of their Gray code.
    diff = binary_to_gray(value[1:]) ^ binary_to_gray(value[:-1])
    assert np.all((diff & (diff - 1)) == 0)


def test_decode_gray_columns_exact_on_ideal_images():
    column = np.arange(800, dtype=np.uint16)[None, :].repeat(3, 0)
    code = binary_to_gray(column)
    white, black = np.full(column.shape, 200, np.uint8), np.full(column.shape, 20, np.uint8)
    bits = np.stack([np.where((code >> b) & 1, 200, 20).astype(np.uint8) for b in range(9, -1, -1)])
    decoded, margin = decode_gray_columns(white, black, bits)
    np.testing.assert_array_equal(decoded, column)
    assert decoded.dtype == np.int16 and np.all(margin == 90)


def test_assign_columns_corrects_gray_errors_up_to_three():
    true = np.arange(8, 790)
    for error in (-3, -2, -1, 0, 1, 2, 3):
        np.testing.assert_array_equal(assign_columns(true % 8, true + error), true)


# -- a synthetic view ------------------------------------------------------------------

H, W = 32, 800


def default_u(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Projector column at camera (x, y): 0.4 column a pixel, slight curvature and tilt."""
    return 0.4 * x + 37.3 + 4e-5 * (x - 400.0) ** 2 + 0.011 * y


def default_u_x(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return 0.4 + 8e-5 * (x - 400.0)


def pattern_columns(index: int, n_columns: int = 800) -> np.ndarray:
    """(n_columns,) float: which projector columns image ``index`` lights."""
    c = np.arange(n_columns)
    if index == 0:
        return np.ones(n_columns)
    if index == 1:
        return np.zeros(n_columns)
    if index < 12:
        return ((binary_to_gray(c) >> (11 - index)) & 1).astype(float)
    return (c % 8 == index - 12).astype(float)


def render_pattern(lit: np.ndarray, u, shape, blur: float, supersample: int = 4) -> np.ndarray:
    """(H, W) float in [0, 1]: pattern ``lit`` seen through u, blurred, pixel-integrated.

    Each sub-pixel cell gets the exact mean of the pattern over its u interval (the
    pattern's running integral at the cell's ends), so line edges are not quantised.
    """
    h, w = shape
    s = supersample
    edges = np.arange(w * s + 1) / s - 0.5
    y = np.arange(h)[:, None].astype(float)
    u_edge = u(edges[None, :], y)
    running = np.concatenate([[0.0], np.cumsum(lit)])
    t = u_edge + 0.5  # column c covers t in [c, c + 1)
    c = np.clip(np.floor(t).astype(int), 0, len(lit))
    inside = c < len(lit)
    integral = running[c] + np.where(inside, lit[np.minimum(c, len(lit) - 1)] * (t - c), 0.0)
    integral[t < 0] = 0.0
    cells = np.diff(integral, axis=1) / np.diff(u_edge, axis=1)
    cells = gaussian_filter1d(cells, blur * s, axis=1, mode="nearest")
    return cells.reshape(h, w, s).mean(axis=2)


def render_view(
    u=default_u,
    shape=(H, W),
    albedo: np.ndarray | float = 170.0,
    ambient: float = 12.0,
    leak: float = 0.02,
    blur: float = 1.0,
    noise: float = 1.5,
    gray_shift: float = 0.0,
    seed: int = 0,
) -> np.ndarray:
    """(20, H, W) uint8 view; ``gray_shift`` moves the Gray patterns by that many columns."""
    rng = np.random.default_rng(seed)
    images = np.empty((20,) + tuple(shape), np.uint8)
    for index in range(20):
        shift = gray_shift if 2 <= index < 12 else 0.0
        light = render_pattern(pattern_columns(index), lambda x, y, shift=shift: u(x, y) + shift, shape, blur)
        value = ambient + albedo * (leak + (1.0 - leak) * light)
        value = value + noise * rng.standard_normal(value.shape)
        images[index] = np.clip(np.round(value), 0, 255)
    return images


def x_errors(obs: Observations, u=default_u, u_x=default_u_x) -> np.ndarray:
    """Camera-px distance from each observation to where u equals its column."""
    return (u(obs.x, obs.y) - obs.column) / u_x(obs.x, obs.y)


def expected_lines(u=default_u, shape=(H, W), margin: int = 4) -> int:
    """Lines whose centre lies at least ``margin`` px inside the image, over all rows."""
    x = np.arange(margin, shape[1] - margin, dtype=float)
    total = 0
    for y in range(shape[0]):
        uu = u(x, float(y))
        total += int(np.floor(uu.max()) - np.ceil(uu.min()) + 1)
    return total


@pytest.fixture(scope="module")
def view() -> np.ndarray:
    return render_view()


@pytest.fixture(scope="module")
def observations(view) -> Observations:
    return decode_view(view, DecodeParams())


def test_decode_view_recovers_line_centres(observations):
    obs = observations
    error = x_errors(obs)
    assert np.all(np.abs(error) < 0.5 / 0.4 * 0.9), "a column is wrong"  # wrong column = 2.5 px
    assert np.sqrt(np.mean(error**2)) <= 0.05
    assert len(obs) >= 0.95 * expected_lines()
    assert obs.x.dtype == np.float64 and obs.y.dtype == np.float64
    assert obs.column.dtype == np.int32 and obs.quality.dtype == np.float32 and obs.white.dtype == np.float32
    assert np.all((obs.quality > 0.3) & (obs.quality <= 1.0))
    # Grey value: the white image at a flat albedo of 170 over ambient 12.
    assert np.all(np.abs(obs.white - 182.0) < 8.0)


def test_observations_sorted_and_unique(observations):
    key = observations.y.astype(np.int64) * 800 + observations.column
    assert np.all(np.diff(key) > 0)
    assert observations.image_shape == (H, W)


@pytest.mark.parametrize("method", ["gaussian3", "parabolic", "blais_rioux4", "centre_of_mass"])
def test_decode_view_with_other_estimators(view, method):
    obs = decode_view(view, DecodeParams(subpixel=method))
    error = x_errors(obs)
    limit = 0.15 if method == "centre_of_mass" else 0.06
    assert np.sqrt(np.mean(error**2)) <= limit
    assert np.all(np.abs(error) < 1.1)


def test_gray_code_off_by_one_is_corrected():
    # Gray patterns displaced by 0.7 column: at most line peaks the Gray code says c + 1.
    images = render_view(gray_shift=0.7, seed=3)
    column, valid = gray_column_map(images)
    obs = decode_view(images)
    gray_at_obs = column[obs.y.astype(int), np.round(obs.x).astype(int)]
    assert np.mean(gray_at_obs == obs.column + 1) > 0.5
    assert np.all(np.abs(x_errors(obs)) < 1.0)
    assert len(obs) >= 0.95 * expected_lines()
    # Displaced by 2.6 columns the codes disagree beyond max_code_offset = 2.
    far = decode_view(render_view(gray_shift=2.6, seed=4))
    assert np.all(np.abs(x_errors(far)) < 1.0)
    assert far.rejected["code_offset"] > 0.5 * expected_lines()


def test_low_contrast_saturated_and_shadow_regions_give_nothing():
    x = np.arange(W)
    albedo = np.full((H, W), 170.0)
    # Low: a contrast of 2.9 grey levels, 1.4 sigma of the noise of white - black.
    bands = {"low": (100, 220, 3.0), "saturated": (320, 440, 420.0), "shadow": (540, 660, 0.0)}
    for lo, hi, value in bands.values():
        albedo[:, lo:hi] = value
    obs = decode_view(render_view(albedo=albedo, seed=5))
    for lo, hi, _ in bands.values():
        inside = (obs.x > lo + 1.5) & (obs.x < hi - 2.5)
        assert not np.any(inside)
    assert obs.rejected["saturated"] > 0
    # Validity is only a pre-filter (3 sigma of white - black, 2.1 here): the shadow band
    # stays invalid but for noise; the low band (2.9 grey levels) is partly valid, and the
    # line tests (a peak 3 sigma of its noise above black) find nothing there.
    step = obs.preview_step
    shadow = obs.column_preview[:, 540 // step + 1 : 660 // step]
    assert np.mean(shadow == -1) > 0.95  # 3 sigma: a few noise pixels pass
    assert H * (W - 2 * 120) - 2 * H <= obs.valid_pixels <= H * (W - 120) + 0.05 * 120 * H
    # Elsewhere the lines are still found and right.
    assert np.all(np.abs(x_errors(obs)) < 1.0)
    good = (x < 95) | ((x > 225) & (x < 315)) | ((x > 445) & (x < 535)) | (x > 665)
    assert len(obs) > 0.9 * expected_lines() * good.mean()


def test_column_map_and_preview(view, observations):
    column, valid = gray_column_map(view)
    assert column.shape == (H, W) and column.dtype == np.int16 and valid.all()
    truth = np.round(default_u(np.arange(W)[None, :], np.arange(H)[:, None]))
    assert np.mean(np.abs(column - truth) <= 1) > 0.99
    preview = observations.column_preview
    np.testing.assert_array_equal(preview, column[:: observations.preview_step, :: observations.preview_step])
    assert false_colour(preview).shape == preview.shape + (3,)


def test_sixteen_bit_gives_the_same_lines(view, observations):
    obs16 = decode_view(view.astype(np.uint16) * np.uint16(257))
    assert abs(len(obs16) - len(observations)) <= 0.01 * len(observations)
    common, i8, i16 = np.intersect1d(
        observations.y * 1000 + observations.column, obs16.y * 1000 + obs16.column, return_indices=True
    )
    assert common.size >= 0.99 * len(observations)
    np.testing.assert_allclose(obs16.x[i16], observations.x[i8], atol=1e-5)


def test_incremental_decoder_accepts_any_order(view, observations):
    decoder = ViewDecoder((H, W), DecodeParams())
    for index in np.random.default_rng(7).permutation(20):
        decoder.add(int(index), view[index])
    obs = decoder.finish()
    np.testing.assert_array_equal(obs.x, observations.x)
    np.testing.assert_array_equal(obs.column, observations.column)


def test_save_load_round_trip(tmp_path, observations):
    path = tmp_path / "obs.npz"
    observations.save(path)
    with np.load(path, allow_pickle=False) as data:
        assert data["x"].shape == observations.x.shape
    back = Observations.load(path)
    for name in ("x", "y", "column", "quality", "white", "column_preview"):
        np.testing.assert_array_equal(getattr(back, name), getattr(observations, name))
    assert back.rejected == observations.rejected and back.image_shape == (H, W)
    assert back.valid_pixels == observations.valid_pixels


def test_params_forbid_unknown_keys():
    with pytest.raises(Exception, match="extra"):
        DecodeParams(min_contrats=3)
    for name, field in DecodeParams.model_fields.items():
        assert field.description and field.description.endswith("."), name


# -- reading images --------------------------------------------------------------------


def write_view(folder: Path, images: np.ndarray) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / f"{i:02d}.png" for i in range(len(images))]
    for path, image in zip(paths, images):
        cv2.imwrite(str(path), image)
    return paths


def test_read_and_decode_files_match_memory(tmp_path, view, observations):
    paths = write_view(tmp_path, view)
    np.testing.assert_array_equal(read_view_stack(paths, W, H), view)
    obs = decode_view_files(paths, W, H, DecodeParams())
    np.testing.assert_array_equal(obs.x, observations.x)


def test_read_colour_picks_the_configured_channel(tmp_path):
    bgr = np.zeros((4, 6, 3), np.uint8)
    bgr[..., 0], bgr[..., 1], bgr[..., 2] = 10, 100, 200
    path = tmp_path / "c.png"
    cv2.imwrite(str(path), bgr)
    assert read_view_stack([path], 6, 4)[0, 0, 0] == 100  # green by default
    assert read_view_stack([path], 6, 4, channel="red")[0, 0, 0] == 200
    assert read_view_stack([path], 6, 4, channel="blue")[0, 0, 0] == 10
    assert read_view_stack([path], 6, 4, channel="gray")[0, 0, 0] == round(0.114 * 10 + 0.587 * 100 + 0.299 * 200)
    cv2.imwrite(str(path), (bgr.astype(np.uint16) * 257))
    stack = read_view_stack([path], 6, 4)
    assert stack.dtype == np.uint16 and stack[0, 0, 0] == 100 * 257


def test_bad_images_raise_session_error_naming_the_file(tmp_path):
    good = np.zeros((4, 6), np.uint8)
    paths = write_view(tmp_path, np.stack([good] * 3))

    paths[1].unlink()
    with pytest.raises(SessionError, match="missing") as err:
        read_view_stack(paths, 6, 4)
    assert err.value.path == paths[1]

    paths[1].write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    with pytest.raises(SessionError, match="decode") as err:
        read_view_stack(paths, 6, 4)
    assert err.value.path == paths[1]

    truncated = paths[0].read_bytes()
    paths[1].write_bytes(truncated[: len(truncated) // 2])
    with pytest.raises(SessionError) as err:
        read_view_stack(paths, 6, 4)
    assert err.value.path == paths[1]

    cv2.imwrite(str(paths[1]), np.zeros((5, 6), np.uint8))
    with pytest.raises(SessionError, match=r"6×5 pixels; expected 6×4") as err:
        read_view_stack(paths, 6, 4)
    assert err.value.path == paths[1]

    cv2.imwrite(str(paths[1]), np.zeros((4, 6), np.uint16))
    with pytest.raises(SessionError, match="bit depth") as err:
        read_view_stack(paths, 6, 4, threads=1)
    assert err.value.path == paths[1]


def test_strips_and_regions_do_not_change_the_result(monkeypatch):
    from pipeline.decode import lineshift

    albedo = np.full((H, W), 170.0)
    albedo[:, 300:420] = 0.0  # a shadow across every strip
    albedo[10:17, :] = 0.0  # rows without a valid pixel: whole strips skipped
    albedo[20:, :150] = 3.0  # strips of different valid spans
    images = render_view(albedo=albedo, seed=8)
    whole = decode_view(images, threads=1)
    monkeypatch.setattr(lineshift, "STRIP_ROWS", 5)
    strips = decode_view(images, threads=3)
    for name in ("x", "y", "column", "quality", "white"):
        np.testing.assert_array_equal(getattr(strips, name), getattr(whole, name))
    assert strips.rejected == whole.rejected
    assert not np.any((whole.y >= 10) & (whole.y < 17))


def test_repeated_cells_keep_the_best_of_close_copies_only():
    from pipeline.decode.lineshift import MAX_DUPLICATE_SPREAD_PX, _sort_unique

    assert MAX_DUPLICATE_SPREAD_PX == 5
    key = np.array([7, 3, 7, 9, 3, 3, 12, 12, 20, 20])
    x = np.array([100, 40, 103, 200, 41, 60, 300, 302, 400, 406], np.int32)  # peak pixels
    quality = np.array([50, 30, 90, 10, 80, 99, 5, 5, 70, 20], np.uint8)
    # 7: one wide line split in two, 3 px apart (the better copy stays); 3: copies 20 px
    # apart (ambiguous, all go); 12: equal quality (the first stays); 20: 6 px apart (all go).
    order, dropped = _sort_unique(key, x, quality)
    assert order.tolist() == [2, 3, 6] and dropped == 7
    # Entries of key may be a subset of the band's peaks (keep maps them).
    x_band, quality_band = np.r_[np.int32(0), 500, x], np.r_[np.uint8(255), 255, quality]
    order, dropped = _sort_unique(key, x_band, quality_band, keep=np.arange(len(key)) + 2)
    assert order.tolist() == [2, 3, 6] and dropped == 7
    order, dropped = _sort_unique(np.array([4, 1, 9]), x, quality)
    assert order.tolist() == [1, 0, 2] and dropped == 0


def test_decoder_refuses_incomplete_or_repeated_input(view):
    decoder = ViewDecoder((H, W), DecodeParams())
    decoder.add(0, view[0])
    with pytest.raises(ValueError, match="given twice"):
        decoder.add(0, view[0])
    with pytest.raises(ValueError, match="shape"):
        decoder.add(1, view[1][:, :-1])
    with pytest.raises(ValueError, match="not added"):
        decoder.finish()


def test_decode_view_files_names_a_corrupt_image(tmp_path, view):
    paths = write_view(tmp_path, view)
    paths[15].write_bytes(b"not a png")
    with pytest.raises(SessionError) as err:
        decode_view_files(paths, W, H)
    assert err.value.path == paths[15]


def test_full_projector_range_every_gray_bit():
    def u(x, y):
        return 0.4 * x - 10.0 + 0.002 * y

    def u_x(x, y):
        return np.full_like(np.asarray(x, float), 0.4)

    shape = (6, 2100)  # columns -10 … 830: the projector's 0 … 799 and dark beyond
    obs = decode_view(render_view(u=u, shape=shape, seed=9))
    error = x_errors(obs, u, u_x)
    assert np.all(np.abs(error) < 0.5)
    assert np.sqrt(np.mean(error**2)) <= 0.05
    assert obs.column.min() <= 1 and obs.column.max() >= 798
    per_row = np.bincount(obs.y.astype(int), minlength=shape[0])
    assert np.all(per_row >= 0.97 * 800)


def test_a_view_without_light_gives_no_observations(tmp_path):
    obs = decode_view(render_view(albedo=0.0, seed=10))
    # Noise alone (sigma 2.1 grey levels on white - black, min_contrast 8 at 3.8 sigma) makes
    # a few isolated pixels valid, and no line.
    assert len(obs) == 0 and obs.valid_pixels <= 1e-3 * H * W
    assert np.all(obs.column_preview == -1)
    obs.save(tmp_path / "empty.npz")
    assert len(Observations.load(tmp_path / "empty.npz")) == 0


def _faint_line_view(shifts: tuple[int, ...]) -> np.ndarray:
    """(20, 8, 32) uint8 view: black 10, white 20, every Gray bit dark (column 0), and
    a faint line (2 grey levels above black) at row 4, x = 15, in each of ``shifts``."""
    images = np.full((20, 8, 32), 10, np.uint8)
    images[0] = 20
    for k in shifts:
        images[12 + k, 4, 14:17] = (11, 12, 11)
    return images


def test_equally_bright_shift_images_decide_nothing_whatever_their_order():
    one = decode_view(_faint_line_view((1,)), DecodeParams(), threads=1)
    assert list(zip(one.y, one.column)) == [(4.0, 1)]  # a lone faint line is decoded
    assert one.x[0] == pytest.approx(15.0)
    results = []
    for lines in (range(12, 20), range(19, 11, -1)):
        images = _faint_line_view((1, 2))
        decoder = ViewDecoder(images.shape[1:], DecodeParams(), threads=1)
        for index in (0, 1, *lines, *range(2, 12)):
            decoder.add(index, images[index])
        results.append(decoder.finish())
    # Shifts 1 and 2 are equally bright at the peak: which line it is cannot be told, so
    # neither is kept (before, the image read first won, so results depended on timing).
    for obs in results:
        assert len(obs.x) == 0
        assert obs.rejected["not_dominant"] == 2
