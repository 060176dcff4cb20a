"""``p3d import --kind kamino410``: the real procam capture as a session, its board's flatness, bad captures."""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline.calibrate.colrow import decode_colrow_files
from pipeline.cli import app
from pipeline.errors import CalibrationError, SessionError
from pipeline.importers.kamino410 import P3D_FROM_KAMINO, import_kamino410
from pipeline.measure.board_evidence import evidence
from pipeline.measure.board_plane import measure
from pipeline.session import Session

runner = CliRunner()


@pytest.fixture(scope="module")
def kamino(external_data) -> Path:
    return external_data / "procam_calibration_kamino410"


@pytest.fixture(scope="module")
def imported(kamino, tmp_path_factory) -> Path:
    return import_kamino410(kamino, tmp_path_factory.mktemp("import") / "kamino")


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_import_writes_a_valid_calibration_session(kamino, imported):
    s = Session(imported)
    m = s.manifest
    assert (m.kind, m.pattern_set) == ("calibration", "gray-colrow-inv")
    assert (m.camera.width, m.camera.height, m.projector.width, m.projector.height) == (1280, 1024, 1024, 768)
    assert m.board is not None and m.board.inner_corners == (9, 7) and m.board.square_mm == 75.0
    assert s.view_indices() == [0]
    # Byte copies under the new numbers: white, black, column pattern/inverse, row pattern/inverse.
    for k, kk in [(0, 40), (1, 41), (2, 0), (11, 18), (12, 1), (21, 19), (22, 20), (32, 21), (41, 39)]:
        assert _digest(s.image_path(0, k)) == _digest(kamino / "capture_0" / f"graycode_{kk:02d}.png")
    assert sorted(P3D_FROM_KAMINO) == list(range(42))
    # Calibration: read the XML independently; projector matrix in code units (÷2), pose as is.
    fs = cv2.FileStorage(str(kamino / "calibration_result.xml"), cv2.FILE_STORAGE_READ)
    cal = s.calibration
    np.testing.assert_allclose(cal.camera.K_array, fs.getNode("cam_int").mat())
    np.testing.assert_allclose(cal.projector.K_array[:2], fs.getNode("proj_int").mat()[:2] / 2)
    np.testing.assert_allclose(cal.projector.dist_array, fs.getNode("proj_dist").mat().ravel())
    np.testing.assert_allclose(cal.projector_from_camera.R_array, fs.getNode("roration").mat())
    np.testing.assert_allclose(cal.projector_from_camera.t_array, fs.getNode("translation").mat().ravel())
    assert cal.turntable is None
    assert not list(imported.parent.glob(".*tmp*"))


def test_the_tool_s_own_patterns_decode_to_their_pixels(kamino):
    """The projected pattern files, put in p3d order, decode to exactly column and row."""
    paths = [kamino / "graycode_pattern" / f"pattern_{kk:02d}.png" for kk in P3D_FROM_KAMINO]
    d = decode_colrow_files(paths, (1024, 768), subpixel=False)
    rows, cols = np.mgrid[0:768, 0:1024]
    assert d.mask.all()
    assert np.array_equal(d.u, cols.astype(np.float32)) and np.array_equal(d.v, rows.astype(np.float32))


def test_board_plane_rms_with_subpixel_codes(imported):
    r = measure(imported, methods={"integer": dict(subpixel=False), "edges": dict(subpixel=True)})
    integer, edges = r["integer"], r["edges"]
    assert edges["points"] > 100_000
    # The board is where SOURCE.md found it.
    assert 3600 < edges["median_z"] < 3700
    # Integer codes reproduce SOURCE.md's 3.3 units.
    assert 3.0 < integer["plane_rms"] < 3.7
    # Sub-pixel codes halve it (measured 1.63; the target of 1 is not reached) ...
    assert edges["plane_rms"] < 0.55 * integer["plane_rms"] and edges["plane_rms"] < 1.8
    # ... and what is left is mostly a smooth bow (1.45 units RMS over 30 px) that integer codes
    # show just the same, so it is not the decoder's: about a quadric the board is at 0.58.
    # Where it comes from instead: the tests below.
    assert abs(edges["smooth_rms"] - integer["smooth_rms"]) < 0.15
    assert edges["quadric_rms"] < 0.8 and edges["quadric_rms"] < 0.3 * integer["quadric_rms"]


@pytest.fixture(scope="module")
def why(imported, kamino) -> dict:
    """pipeline.measure.board_evidence.evidence on the imported view (about 20 s of CPU)."""
    return evidence(imported, kamino)


def test_projector_convention_by_the_epipolar_residual(why):
    """The importer's 2c (codes at pixel centres) is where the decoded (u, v) agree best with the
    calibration's epipolar geometry, a criterion that knows nothing of the board's shape."""
    conv = why["conventions"]
    ours = conv["2c (importer)"]
    assert ours["epi_median"] < 0.6 and ours["epi_rms"] < 0.8  # measured 0.51 / 0.67 code px
    assert abs(ours["epi_mean"]) < 0.2  # measured -0.13
    assert conv["c (codes as they are)"]["epi_median"] > 100  # measured 239: the XML is in 2x codes
    for name in (
        "2c + 0.5",
        "2c + 1",
        "2c - 1",
        "2c, camera + 0.5 px",
        "2c, projector lens reversed",
        "2c, no lens distortion",
    ):
        assert conv[name]["epi_rms"] > ours["epi_rms"], name  # measured 0.69 ... 2.12
    # Half-pixel offsets move the board 2-4 units in depth and leave its flatness alone.
    for name in ("2c + 0.5", "2c + 1", "2c - 1", "2c, camera + 0.5 px"):
        assert abs(conv[name]["plane_rms"] - ours["plane_rms"]) < 0.05, name
    # Turning the camera's lens model round lowers the epipolar residual (0.49), but the camera's
    # own corners refute it: a flat board fits them at 0.126 px as calibrated, 0.305 px reversed.
    lens = why["camera_flat_by_lens"]
    assert lens["distort"] > 2 * lens["undistort"] and lens["none"] > lens["undistort"]


def test_the_bow_is_in_the_calibration_not_in_the_board(why):
    # The reference calibration fits this pose's corners as well as it says it fits its 5 poses
    # (pooled stereo RMS, measured 0.870 against the XML's 0.857) ...
    assert 0.7 < why["stereo_rms_xml"] < 1.0
    # ... and triangulates those very corners with the dense board's bow: 1.92 units out of the
    # flat grid (the dense board: 1.63), at the right scale (squares of 75.06 units).
    assert 1.5 < why["corners_out_of_plane"] < 2.5 and abs(why["square"] - 75.0) < 0.3
    # The camera alone sees a flat board: 0.126 px, where a board with the triangulated heights
    # would leave 0.264 px.
    assert why["camera_flat_px"] < 0.16 and why["bowed_camera_px"] > 1.8 * why["camera_flat_px"]
    # The board's shape from the 5 white images (object points released): 0.47 units RMS and
    # unrelated to the bow (correlation -0.24), while the same fit recovers a board that has the
    # bow to 0.16 units (correlation +1.00).
    released = why["released"]
    assert released["views"] == 5 and released["heights_rms"] < 0.7 and abs(released["correlation"]) < 0.5
    assert released["test_error"] < 0.4 and released["test_correlation"] > 0.95
    # The projector's model fits the flat board twice as badly as the camera's (0.265 code px =
    # 0.53 XML px), and no pose mends it: R, T from this view's corners cut the epipolar residual
    # from 0.67 to 0.10 code px but leave the board less flat (2.21).
    assert why["projector_flat_px"] > 0.2
    assert why["view_pose"]["epi_rms"] < 0.3 * why["epi_rms"]
    assert why["view_pose"]["plane_rms"] > why["using"]["both"]["plane_rms"]


def test_the_row_alone_carries_the_depth(why):
    """The baseline is nearly vertical: v alone gives the board of u and v together, bow and all;
    u alone is several times worse (measured 1.63 / 1.64 / 5.00)."""
    using = why["using"]
    assert abs(using["row"]["plane_rms"] - using["both"]["plane_rms"]) < 0.05
    assert abs(using["row"]["smooth_rms"] - using["both"]["smooth_rms"]) < 0.05
    assert using["column"]["plane_rms"] > 2 * using["both"]["plane_rms"]


# -- bad captures ------------------------------------------------------------------------------

W, H = 16, 12


def _fake_capture(root: Path, kamino: Path, n_images: int = 42) -> Path:
    """A tiny capture in the tool's layout: the real XML's numbers with a 16x12 camera (its
    intrinsics scaled to that size, so that they stay physical)."""
    src = cv2.FileStorage(str(kamino / "calibration_result.xml"), cv2.FILE_STORAGE_READ)
    root.mkdir()
    fs = cv2.FileStorage(str(root / "calibration_result.xml"), cv2.FILE_STORAGE_WRITE)
    fs.write("img_shape", np.array([[H], [W]], np.float64))
    columns = src.getNode("img_shape").mat().ravel()[1]
    fs.write("cam_int", np.diag([W / columns, W / columns, 1.0]) @ src.getNode("cam_int").mat())
    for name in ("cam_dist", "proj_int", "proj_dist", "roration", "translation"):
        fs.write(name, src.getNode(name).mat())
    fs.release()
    (root / "capture_0").mkdir()
    for k in range(n_images):
        cv2.imwrite(str(root / "capture_0" / f"graycode_{k:02d}.png"), np.full((H, W), 5 * k, np.uint8))
    return root


def _fails(source: Path, dest: Path, error, match: str):
    with pytest.raises(error, match=match) as info:
        import_kamino410(source, dest)
    assert not dest.exists() and not list(dest.parent.glob(f".{dest.name}*"))
    return info.value


def test_a_good_fake_capture_imports(kamino, tmp_path):
    src = _fake_capture(tmp_path / "src", kamino)
    out = import_kamino410(src, tmp_path / "out")
    assert Session(out).view_indices() == [0]


def test_missing_or_broken_calibration_file(kamino, tmp_path):
    src = _fake_capture(tmp_path / "src", kamino)
    xml = src / "calibration_result.xml"
    text = xml.read_text()
    xml.write_text(text.replace("roration", "rotation"))
    e = _fails(src, tmp_path / "out", CalibrationError, "missing matrix")
    assert e.path == xml and e.key == "roration"
    xml.write_text('<?xml version="1.0"?>\n<opencv_storage><cam_int>not closed')
    _fails(src, tmp_path / "out", CalibrationError, "calibration_result.xml: not a readable OpenCV FileStorage")
    xml.unlink()
    _fails(src, tmp_path / "out", CalibrationError, "calibration_result.xml: calibration file is missing")


def test_rotation_that_is_not_a_rotation(kamino, tmp_path):
    src = _fake_capture(tmp_path / "src", kamino)
    xml = src / "calibration_result.xml"
    text = xml.read_text()
    start = text.index("<roration")
    data = text.index("<data>", start) + len("<data>")
    xml.write_text(text[:data] + " 2. 0. 0. 0. 1. 0. 0. 0. 1." + text[text.index("</data>", data) :])
    _fails(src, tmp_path / "out", CalibrationError, "projector_from_camera.*not a rotation")


def test_incomplete_or_damaged_capture(kamino, tmp_path):
    src = _fake_capture(tmp_path / "src", kamino)
    missing = src / "capture_0" / "graycode_17.png"
    missing.rename(src / "capture_0" / "moved.png")
    e = _fails(src, tmp_path / "out", SessionError, "image is missing")
    assert e.path == missing
    (src / "capture_0" / "moved.png").rename(missing)
    cv2.imwrite(str(missing), np.zeros((H + 1, W), np.uint8))
    _fails(src, tmp_path / "out", SessionError, r"graycode_17.png: image is 16x13 pixels; .*img_shape")
    good = (src / "capture_0" / "graycode_00.png").read_bytes()
    missing.write_bytes(good[: len(good) // 2])
    _fails(src, tmp_path / "out", SessionError, "graycode_17.png: cannot decode image")
    missing.write_bytes(b"GIF89a" + good[6:])
    _fails(src, tmp_path / "out", SessionError, "graycode_17.png: is not a PNG")


def test_no_captures_or_no_source(kamino, tmp_path):
    src = _fake_capture(tmp_path / "src", kamino)
    (src / "capture_0").rename(src / "pose_0")
    _fails(src, tmp_path / "out", SessionError, "holds no capture_N folders")
    _fails(tmp_path / "nowhere", tmp_path / "out", SessionError, "capture folder does not exist")


def test_dest_that_exists_or_lies_inside_the_source(kamino, tmp_path):
    src = _fake_capture(tmp_path / "src", kamino)
    (tmp_path / "out").mkdir()
    with pytest.raises(SessionError, match="already exists"):
        import_kamino410(src, tmp_path / "out")
    assert not any((tmp_path / "out").iterdir())
    _fails(src, src / "inside", SessionError, "inside the capture folder")


def test_cli_import_and_its_errors(kamino, tmp_path):
    src = _fake_capture(tmp_path / "src", kamino)
    ok = runner.invoke(app, ["import", str(src), str(tmp_path / "s"), "--kind", "kamino410"])
    assert ok.exit_code == 0, ok.output
    assert Session(tmp_path / "s").manifest.kind == "calibration"
    (src / "capture_0" / "graycode_41.png").unlink()
    bad = runner.invoke(app, ["import", str(src), str(tmp_path / "t")])
    assert bad.exit_code == 2
    assert bad.output.strip().splitlines() == [
        f"error: {src / 'capture_0' / 'graycode_41.png'}: image is missing "
        "(a capture holds graycode_00.png … graycode_41.png)"
    ]
    assert not (tmp_path / "t").exists()
    unknown = runner.invoke(app, ["import", str(src), str(tmp_path / "u"), "--kind", "other"])
    assert unknown.exit_code == 2 and "unknown capture kind 'other'" in unknown.output
    wrong = runner.invoke(app, ["import", str(src), str(tmp_path / "u"), "--projector", "1024"])
    assert wrong.exit_code != 0 and not (tmp_path / "u").exists()


def test_impossible_options(kamino, tmp_path):
    from pipeline.errors import ConfigError

    src = _fake_capture(tmp_path / "src", kamino)
    with pytest.raises(ConfigError, match="square_mm"):
        import_kamino410(src, tmp_path / "out", square_mm=-1.0)
    with pytest.raises(ConfigError, match="projector_scale"):
        import_kamino410(src, tmp_path / "out", projector_scale=0.0)
    assert not (tmp_path / "out").exists()
