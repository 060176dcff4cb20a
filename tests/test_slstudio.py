"""SLStudio's captures: its pattern sets on synthetic rows against their closed form, the importer's
conventions and bad input, and the real skull against the authors' cloud on a band of rows."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline import patterns
from pipeline.calibrate.camera import find_corners
from pipeline.calibrate.params import CalibrateParams
from pipeline.calibrate.solve import _decode_view
from pipeline.cli import app
from pipeline.cloud.build import build_cloud
from pipeline.cloud.params import CloudParams
from pipeline.decode.params import DecodeParams
from pipeline.errors import CalibrationError, SessionError
from pipeline.importers.slstudio import import_slstudio, read_calibration_xml
from pipeline.importers.slstudio_reference import board_corners, load_point_cloud_mat, nearest_distances, quadric_noise
from pipeline.patterns.gray_noinv_edges import bit_offsets, flipping_bit, strongest_in_order
from pipeline.session import Session
from tests.support import require_external

runner = CliRunner()


# -- synthetic rows: projector coordinate u = a + b·x + c·y on the camera, blurred ----------------


def render(
    profile: np.ndarray, h: int, w: int, a: float, b: float, c: float = 0.0, blur_px: float = 1.2, oversample: int = 8
) -> np.ndarray:
    """(h, w) float64 camera image of a column profile (values per projector column), each camera
    pixel integrating its footprint, then a Gaussian blur of ``blur_px`` camera pixels."""
    xs = (np.arange(w * oversample) + 0.5) / oversample - 0.5
    out = np.empty((h, w))
    for y in range(h):
        u = a + c * y + b * xs
        v = profile[np.clip(np.floor(u + 0.5).astype(int), 0, len(profile) - 1)].astype(np.float64)
        out[y] = v.reshape(w, oversample).mean(axis=1)
    return cv2.GaussianBlur(out, (0, 0), blur_px, borderType=cv2.BORDER_REPLICATE) if blur_px > 0 else out


def camera_levels(images: list[np.ndarray], dtype, black: float = 12.0, gain: float = 0.8) -> np.ndarray:
    """The camera's grey levels: black + gain · sent value, in uint8 or uint16 (× 257)."""
    scale = 257.0 if dtype == np.uint16 else 1.0
    return np.stack([np.rint((black + gain * im) * scale) for im in images]).astype(dtype)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_gray_noinv_edges_lie_where_the_stripes_meet(dtype):
    codec = patterns.build("gray-noinv", {"bits": 7}, 200, 40)  # B = 8: stripes of 2 columns
    assert codec.image_count == 9 and codec.stripe_width == 2
    h, w, a, b, c = 24, 320, 20.0, 0.5, 0.05  # 2 camera pixels a projector column
    profiles = [p.values for p in codec.profiles()]
    images = camera_levels([render(p, h, w, a, b, c) for p in profiles], dtype)
    obs = codec.decode(images, DecodeParams())
    expected_x = (obs.column - a - c * obs.y) / b
    assert len(obs) > 0.9 * h * (b * w - 2) / 2  # nearly every stripe edge of every row
    err = obs.x - expected_x
    # Linear interpolation between two samples of a blurred step: unbiased, 0.02 px RMS (measured
    # 0.020 at 8 and 16 bits; 0.025 without the along-edge fit).
    assert abs(err.mean()) < 0.01 and np.sqrt(np.mean(err**2)) < 0.03 and np.abs(err).max() < 0.15, err
    # Stripe edges, moved by the measured bit offsets: none worth a hundredth of a column here.
    nominal = codec.edge_coordinate(np.floor((obs.column + 0.5) / 2 - 0.5 + 0.25))
    assert np.abs(obs.column - nominal).max() < 0.01
    assert obs.rejected["off_line"] <= 0.002 * len(obs)  # an edge at the end of a row


def test_gray_noinv_edges_survive_a_misread_finest_bit():
    """The finest bit read wrong on the pixel left of every wider stripe's edge of one row: those
    edges are named by the bits above their own and still found, where they lie."""
    codec = patterns.build("gray-noinv", {"bits": 7}, 200, 40)
    h, w, a, b, c = 8, 320, 20.0, 0.5, 0.05
    images = camera_levels([render(p.values, h, w, a, b, c) for p in codec.profiles()], np.uint8)
    clean = codec.decode(images, DecodeParams(along_line_rows=0))
    row = 4
    edges = np.rint((clean.column + 0.5) / 2 - 1).astype(int)
    target = (clean.y == row) & (flipping_bit(edges) >= 1)
    assert target.sum() > 20
    bad = images.copy()
    finest = bad[-1]
    for x in np.floor(clean.x[target]).astype(int):  # the pixel left of each wider edge
        finest[row, x] = 255 - finest[row, x]  # the finest bit read the other way
    obs = codec.decode(bad, DecodeParams(along_line_rows=0))
    got = {(y, e): x for y, e, x in zip(obs.y, np.rint((obs.column + 0.5) / 2 - 1).astype(int), obs.x)}
    for x, e in zip(clean.x[target], edges[target]):
        assert abs(got[(float(row), e)] - x) < 1e-9, e


def test_a_duplicate_edge_keeps_the_copy_that_stands_out():
    """(row, edge) found twice: the copy with twice the swing, else the one on the edge's course
    over the rows above and below, else neither."""
    stride = 100
    rows = np.arange(6)
    # Edge 7 on rows 0-5 at x = 40 + 0.5·row; row 2 has a weak noise copy at x = 60 (strength
    # decides), row 3 an equally strong one at x = 30 (the course decides), row 4 two copies
    # equally far from the course (neither kept).
    key = list(rows * stride + 7) + [2 * stride + 7, 3 * stride + 7]
    x = list(40 + 0.5 * rows) + [60.0, 30.0]
    quality = [0.8] * 6 + [0.3, 0.8]
    x[4] = 40 + 0.5 * 4 + 1.0
    key.append(4 * stride + 7), x.append(40 + 0.5 * 4 - 1.0), quality.append(0.8)
    counts = np.zeros(5, np.int64)
    keep = strongest_in_order(np.array(key), np.array(quality), counts, np.array(x), stride)
    got = {key[i] // stride: x[i] for i in keep}
    assert sorted(got) == [0, 1, 2, 3, 5] and got[2] == 41.0 and got[3] == 41.5, got
    assert counts[4] == 4  # the noise copy, the far copy, both copies of row 4


def test_gray_noinv_images_are_the_top_bits_of_the_gray_code():
    codec = patterns.build("gray-noinv", {"bits": 10}, 1824, 1140)  # SLStudio's: bits 10 … 1 of 11
    images = codec.images()
    assert len(images) == 12 and (images[0] == 255).all() and (images[1] == 0).all()
    c = np.arange(1824)
    for i, bit in enumerate(range(10, 0, -1)):
        assert np.array_equal(images[2 + i][0] == 255, (((c ^ (c >> 1)) >> bit) & 1) == 1)
    with pytest.raises(patterns.PatternParamsError, match="pattern.bits"):
        patterns.build("gray-noinv", {"bits": 11}, 912, 1140)  # 912 columns need only 10 bits


def test_bit_offsets_recover_a_shifted_bit():
    """Edges on smooth rows with bit 0's moved by +0.1 stripe: the offsets say so, the rest 0."""
    rng = np.random.default_rng(3)
    xs, ys, es = [], [], []
    for y in range(60):
        e = np.arange(5, 300)
        x = 10.0 + 3.1 * e + 0.002 * e**2 + 0.3 * y + rng.normal(0, 0.02, e.size)
        x = np.where(flipping_bit(e) == 0, x + 0.1 * (3.1 + 0.004 * e), x)  # +0.1 of the local spacing
        xs.append(x), ys.append(np.full(e.size, float(y))), es.append(e)
    offsets, counts = bit_offsets(np.concatenate(xs), np.concatenate(ys), np.concatenate(es).astype(np.int32))
    assert counts[0] > 1000 and abs(offsets[0] - 0.1) < 0.005, offsets[:4]
    assert np.all(np.abs(offsets[1:5]) < 0.005), offsets[:5]
    # A plain loop over the definition: bit 0's edges sit 0.1 off their neighbours' midpoint.
    x, e = xs[0], es[0]
    r = [
        (x[i] - (x[i - 1] + x[i + 1]) / 2) / ((x[i + 1] - x[i - 1]) / 2)
        for i in range(1, len(e) - 1)
        if flipping_bit(np.array([e[i]]))[0] == 0
    ]
    assert abs(np.median(r) - 0.1) < 0.01


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
@pytest.mark.parametrize("window", ["3x3", "1x1"])
def test_fringe_cue_columns_match_the_closed_form(dtype, window):
    codec = patterns.build("fringe-cue", {"steps": 3, "periods": 16}, 1824, 1140)  # SLStudio's 2x3
    assert codec.image_count == 6 and codec.period == 114
    h, w, a, b, c = 30, 400, 300.0, 2.5, 0.3
    images = camera_levels(
        [render(p.values, h, w, a, b, c, blur_px=1.0) for p in codec.profiles()], dtype, black=20.0, gain=0.6
    )
    obs = codec.decode(images, DecodeParams(phase_window=window))
    inner = (obs.x > 2) & (obs.x < w - 3) & (obs.y > 1) & (obs.y < h - 2)
    assert inner.sum() > 0.95 * (w - 5) * (h - 3)
    err = obs.column[inner] - (a + b * obs.x[inner] + c * obs.y[inner])
    # The pattern is 8-bit and truncated, the pixels integrate 2.5 columns: a few hundredths of a column.
    assert np.abs(np.median(err)) < 0.05 and np.percentile(np.abs(err), 99) < 0.25, np.percentile(np.abs(err), 99)


def test_fringe_single_and_colrow_sets():
    single = patterns.build("fringe-single", {"steps": 3}, 1824, 1140)
    assert single.image_count == 3
    calib = patterns.build("fringe-cue-colrow", {"steps": 3, "periods": 16, "row_periods": 16}, 1824, 1140)
    assert calib.image_count == 12 and calib.kinds == ("calibration",)
    h, w = 20, 60
    u_true = 500.0 + 2.0 * np.arange(w)[None, :] + 0.0 * np.arange(h)[:, None]
    v_true = 300.0 + 1.5 * np.arange(h)[:, None] + 0.0 * np.arange(w)[None, :]
    images = []
    for p in calib.profiles():
        coord = u_true if p.axis == "columns" else v_true
        images.append(np.interp(coord, np.arange(len(p.values)), p.values.astype(float)))
    u, v, shading, status = calib.decode_uv(camera_levels(images, np.uint8, black=10, gain=0.7))
    assert np.nanmax(np.abs(u - u_true)) < 0.6 and np.nanmax(np.abs(v - v_true)) < 0.6
    assert np.isfinite(u).all() and shading.min() > 30


# -- the importer ------------------------------------------------------------------------------


def write_xml(path: Path, screen=(1824, 1140), frame=(64, 48), broken: bool = False) -> None:
    if broken:
        path.write_text("<?xml version='1.0'?><opencv_storage><Kc type_id='opencv-matrix'><rows>3")
        return
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    angle = np.radians(17.5)
    R = cv2.Rodrigues(np.array([0.1, angle, 0.05]))[0]
    for key, value in (
        ("Kc", np.array([[90.0, 0, 31.5], [0, 90.0, 23.5], [0, 0, 1]])),
        ("kc", np.array([[-0.05], [0], [0], [0], [0]])),
        ("Kp", np.array([[2600.0, 0, 866.5], [0, 2600.0, 1109.1], [0, 0, 1]])),
        ("kp", np.array([[-0.03], [0], [0], [0], [0]])),
        ("Rp", R),
        ("Tp", np.array([[-145.3], [-36.5], [67.9]])),
    ):
        fs.write(key, value.astype(np.float32))
    for key, value in (
        ("frameWidth", frame[0]),
        ("frameHeight", frame[1]),
        ("screenResX", screen[0]),
        ("screenResY", screen[1]),
    ):
        fs.write(key, int(value))
    fs.release()


def fake_capture(root: Path, frames: int, size=(64, 48), ext: str = "bmp", **xml) -> Path:
    folder = root / "skull"
    folder.mkdir(parents=True)
    rng = np.random.default_rng(frames)
    for k in range(frames):
        cv2.imwrite(str(folder / f"frameSeq_{k:02d}.{ext}"), rng.integers(0, 256, (size[1], size[0]), np.uint8))
    write_xml(root / "calibration.xml" if "at" not in xml else xml.pop("at"), **xml)
    if not (folder / "calibration.xml").exists():
        (folder / "calibration.xml").write_bytes((root / "calibration.xml").read_bytes())
    return folder


def test_import_converts_frames_and_conventions(tmp_path):
    source = fake_capture(tmp_path, 12)
    dest = import_slstudio(source, tmp_path / "s")
    s = Session(dest)
    assert s.manifest.pattern_set == "gray-noinv" and s.codec.params.bits == 10
    assert (s.manifest.projector.width, s.manifest.projector.height) == (1824, 1140)
    for k in range(12):  # BMP re-encoded as PNG, the same pixels
        bmp = cv2.imread(str(source / f"frameSeq_{k:02d}.bmp"), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(cv2.imread(str(s.image_path(0, k)), cv2.IMREAD_UNCHANGED), bmp)
    cal = s.calibration
    fs = cv2.FileStorage(str(source / "calibration.xml"), cv2.FILE_STORAGE_READ)
    assert np.allclose(cal.projector_from_camera.R_array, fs.getNode("Rp").mat(), atol=1e-6)
    assert np.allclose(cal.projector_from_camera.t_array, fs.getNode("Tp").mat().ravel(), atol=1e-4)
    assert np.allclose(cal.projector.K_array, fs.getNode("Kp").mat(), atol=1e-3)
    assert np.allclose(cal.camera.dist_array, fs.getNode("kc").mat().ravel())
    assert not cal.projector.dist_array.any()  # ignored, as SLStudio triangulates
    with_kp, _ = read_calibration_xml(source / "calibration.xml", "xml")
    assert with_kp.projector.dist_array[0] == pytest.approx(-0.03)
    # X_proj = R X_cam + t: a camera-frame point lands where cv2.projectPoints with (R, t) puts it.
    X = np.array([[10.0, -5.0, 400.0]])
    p = cal.projector_from_camera.R_array @ X[0] + cal.projector_from_camera.t_array
    q, _ = cv2.projectPoints(
        X,
        cv2.Rodrigues(cal.projector_from_camera.R_array)[0],
        cal.projector_from_camera.t_array,
        cal.projector.K_array,
        None,
    )
    assert np.allclose(q.ravel(), (cal.projector.K_array @ p)[:2] / p[2])


@pytest.mark.parametrize(
    "frames, codec, pattern_set", [(6, None, "fringe-cue"), (3, None, "fringe-single"), (6, "2x3", "fringe-cue")]
)
def test_import_takes_the_codec_from_the_frames(tmp_path, frames, codec, pattern_set):
    source = fake_capture(tmp_path, frames, ext="png")
    assert Session(import_slstudio(source, tmp_path / "s", codec=codec)).manifest.pattern_set == pattern_set


def test_import_refuses_bad_input_and_writes_nothing(tmp_path):
    cases = []
    src = fake_capture(tmp_path / "a", 5)
    cases.append((src, {}, SessionError, "holds 5 frameSeq frames"))
    src = fake_capture(tmp_path / "b", 12)
    cases.append((src, {"codec": "2x3"}, SessionError, "SLStudio's 2x3 has 6"))
    src = fake_capture(tmp_path / "c", 12)
    (src / "frameSeq_04.bmp").unlink()
    cases.append((src, {}, SessionError, "frame 04 is missing"))
    src = fake_capture(tmp_path / "d", 12, screen=(500, 1140))  # 10 Gray bits need more than 512 columns
    cases.append((src, {}, CalibrationError, "does not fit"))
    src = fake_capture(tmp_path / "e", 12, frame=(80, 48))
    cases.append((src, {}, SessionError, "says the camera is 80x48"))
    src = fake_capture(tmp_path / "f", 12, broken=True)
    cases.append((src, {}, CalibrationError, "not a readable OpenCV FileStorage"))
    src = fake_capture(tmp_path / "g", 12)
    (src / "frameSeq_07.bmp").write_bytes((src / "frameSeq_07.bmp").read_bytes()[:500])
    cases.append((src, {}, SessionError, "cannot decode the BMP"))
    for source, options, error, text in cases:
        dest = source.parent / "out"
        with pytest.raises(error, match=text) as info:
            import_slstudio(source, dest, **options)
        assert info.value.path is not None and info.value.path.exists() or "missing" in text
        assert not dest.exists() and not any(p.name.startswith(".out") for p in source.parent.iterdir())
    # The command: one line naming the file, exit code 2, nothing written.
    result = runner.invoke(
        app, ["import", "--kind", "slstudio", str(tmp_path / "a" / "skull"), str(tmp_path / "a" / "out")]
    )
    assert result.exit_code == 2 and result.output.count("\n") == 1
    assert "frameSeq frames" in result.output and str(tmp_path / "a" / "skull") in result.output


# -- the real skull, a band of rows ------------------------------------------------------------

BAND = slice(560, 760)  # rows across the eye sockets and the cheek bones


@pytest.fixture(scope="module")
def slstudio(tmp_path_factory) -> Path:
    return require_external("slstudio_example")


def _band_cloud(session: Session):
    images = np.stack([cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in session.image_paths(0)])
    obs = session.codec.decode(images[:, BAND], DecodeParams())
    return build_cloud(
        obs.x,
        obs.y + BAND.start,
        obs.column,
        obs.quality,
        obs.white,
        session.calibration,
        CloudParams(),
        grid_column=obs.grid_column(),
    ).points


def test_real_skull_against_the_authors_cloud(slstudio, tmp_path):
    ref, idx = load_point_cloud_mat(slstudio / "skull_gray" / "pointCloud.mat")
    inner = (idx[:, 0] >= BAND.start + 6) & (idx[:, 0] < BAND.stop - 6)  # the along-edge fits need rows
    ref = ref[inner]
    ref_noise, patches = quadric_noise(ref)
    figures = {}
    for name in ("skull_gray", "skull_2x3"):
        points = _band_cloud(Session(import_slstudio(slstudio / name, tmp_path / name)))
        d = nearest_distances(ref, points)
        figures[name] = (np.median(d), np.mean(d < 0.5), quadric_noise(points, centres=patches)[0] / ref_noise)
    # Measured on this band (the whole view in brackets, docs/real-data.md): Gray 0.040 mm median
    # (0.064), 97.5 % within 0.5 mm (96.7 %), noise 0.85 x the authors' (0.89); 2x3 0.131 mm
    # (0.126), 96.4 % (95.9 %), 1.59 x (1.78). Bounds: a little beyond what is measured (the plain
    # numpy decodes' floors, SOURCE.md: 0.096 mm Gray, 0.13 mm 2x3). Before edges were named by
    # the bits above their own and the lowest bit's offset measured locally: Gray 0.041 mm,
    # 96.9 %, 1.17 x.
    gray, phase = figures["skull_gray"], figures["skull_2x3"]
    assert gray[0] <= 0.045 and gray[1] >= 0.965 and gray[2] <= 0.95, gray
    assert phase[0] <= 0.14 and phase[1] >= 0.95 and phase[2] <= 1.8, phase


def test_real_calibration_import_and_its_boards(slstudio, tmp_path):
    s = Session(import_slstudio(slstudio / "calibration", tmp_path / "cal"))
    m = s.manifest
    assert m.kind == "calibration" and m.pattern_set == "fringe-cue-colrow" and s.view_indices() == list(range(6))
    assert m.board is not None and tuple(m.board.inner_corners) == (13, 9) and m.board.square_mm == 10.0
    images = np.stack([cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in s.image_paths(0)])
    u, v, shading, _ = s.codec.decode_uv(images)
    corners, detector = board_corners(shading, (13, 9))
    assert detector == "classic" and corners.shape == (117, 2)
    assert np.isfinite(u[np.rint(corners[:, 1]).astype(int), np.rint(corners[:, 0]).astype(int)]).mean() > 0.95
    # p3d calibrate's view of the same pose: (u, v), a mask and the board in the shading.
    dec = _decode_view(s, 0, (1824, 1140), CalibrateParams())
    found = find_corners(dec.white, (13, 9), "classic")
    assert found is not None and len(found) == 117
    assert dec.mask[np.rint(found[:, 1]).astype(int), np.rint(found[:, 0]).astype(int)].mean() > 0.95
    assert np.nanmax(dec.u) < 1824 and np.nanmin(dec.v) > -1 and np.nanmax(dec.v) < 1140
    # calseq2, whose board OpenCV's classic detector misses (as it did for the authors): found on
    # the mean of its frames by findChessboardCornersSB, contrast-normalised.
    dec2 = _decode_view(s, 1, (1824, 1140), CalibrateParams())
    assert find_corners(dec2.white, (13, 9), "classic") is None
    found2 = find_corners(dec2.white, (13, 9), "sb")
    assert found2 is not None and len(found2) == 117
    spacing = np.linalg.norm(np.diff(found2.reshape(9, 13, 2), axis=1), axis=2)
    assert 55 < np.median(spacing) < 75 and spacing.std() < 0.1 * np.median(spacing)  # measured 66 px
