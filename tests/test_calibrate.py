"""``p3d calibrate`` on the virtual rig: camera, projector and turntable against the truth.

One small calibration session (512 × 384 camera, 9 free poses + 3 on the turntable, 2 × 2
sub-samples per pixel) is rendered once for the module. Tolerances come from what this size
gives (measured values in the comments), not from the full-resolution targets, which
``bench/calibration.py`` measures (``docs/calibration.md``).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from capture.sim.board import BoardSpec, board_albedo
from capture.sim.calibration_session import capture_calibration_session, load_calibration_truth
from capture.sim.params import SimRigParams
from capture.sim.truth import truth_dir
from pipeline.calibrate.camera import find_corners
from pipeline.calibrate.params import CalibrateParams
from pipeline.calibrate.radial import RadialModel, sweep, to_brown
from pipeline.calibrate.report import format_report
from pipeline.calibrate.solve import solve
from pipeline.cli import app
from pipeline.geometry import project, undistort_normalized
from pipeline.session import Calibration


@pytest.fixture(scope="module")
def calib_session(tmp_path_factory) -> Path:
    """The rendered calibration session (read-only: copy before changing)."""
    path = tmp_path_factory.mktemp("calib") / "cal"
    capture_calibration_session(
        path,
        SimRigParams(camera_width=512, camera_height=384, supersample=2),
        free_views=9,
        table_angles_deg=(-30, 0, 30),
    )
    return path


@pytest.fixture(scope="module")
def solved(calib_session):
    return solve(calib_session)


def _copy(src: Path, dst: Path, views: list[int]) -> Path:
    """A copy of a session holding only ``views`` (renumbered from 000)."""
    dst.mkdir(parents=True)
    for name in ("session.json", "calibration.json"):
        shutil.copy2(src / name, dst / name)
    for new, old in enumerate(views):
        target = dst / "views" / f"{new:03d}"
        shutil.copytree(src / "views" / f"{old:03d}", target)
        vj = json.loads((target / "view.json").read_text())
        vj["index"] = new
        (target / "view.json").write_text(json.dumps(vj))
    return dst


def _angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.linalg.norm(cv2.Rodrigues(R)[0])))


# -- the virtual rig's calibration session ------------------------------------------------------


def test_board_albedo_is_the_exact_area_mean():
    """The box-filtered checker equals a brute-force average of the hard checker."""
    board = BoardSpec()
    rng = np.random.default_rng(3)
    n = 16
    x = rng.uniform(-20, 140, n)
    y = rng.uniform(-20, 95, n)
    hx, hy = rng.uniform(0.05, 4.0, n), rng.uniform(0.05, 4.0, n)
    got = board_albedo(x, y, hx, hy, board)
    s = np.linspace(-1, 1, 501)[:-1] + 1 / 500  # midpoints of 500 cells
    x0, x1, y0, y1 = board.printed
    for k in range(n):
        xs, ys = np.meshgrid(x[k] + hx[k] * s, y[k] + hy[k] * s)
        inside = (xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1)
        black = inside & ((np.floor(xs / 15) + np.floor(ys / 15)) % 2 == 0)
        assert got[k] == pytest.approx(np.mean(np.where(black, 0.1, 0.9)), abs=5e-3)


def test_rendered_corners_match_the_true_projection(calib_session):
    """The white images show the board where the true calibration puts it (detector error ~0.05 px)."""
    truth = load_calibration_truth(calib_session)
    cam = truth.calibration.camera
    errors = []
    for i, view in enumerate(truth.views):
        white = cv2.imread(str(calib_session / "views" / f"{i:03d}" / "00.png"), cv2.IMREAD_GRAYSCALE)
        corners = find_corners(white, truth.board.inner)
        assert corners is not None, f"view {i:03d}"
        true = project(truth.board.object_points() @ view.R.T + view.t, cam.K_array, cam.dist_array)
        errors.append(np.linalg.norm(corners - true, axis=1))  # canonical order = the truth's labelling
    e = np.concatenate(errors)
    assert np.sqrt(np.mean(e**2)) < 0.1  # measured 0.05
    assert e.max() < 0.3


# -- recovery against the truth ----------------------------------------------------------------


def test_reprojection_within_targets(solved):
    rms = np.sqrt(np.mean(solved.stereo.view_rms**2, axis=0))
    assert rms[0] <= 0.1 and rms[1] <= 0.15  # measured 0.044 / 0.062
    assert all(r.camera_rms is not None for r in solved.views)  # every view used: none is bad


def test_intrinsics_and_pose_close_to_truth(solved, calib_session):
    truth = load_calibration_truth(calib_session).calibration
    got = solved.calibration
    for dev, f_tol, c_tol in (("camera", 0.6, 1.5), ("projector", 1.0, 2.5)):
        t, g = getattr(truth, dev), getattr(got, dev)
        d = g.K_array - t.K_array
        assert abs(d[0, 0]) < f_tol and abs(d[1, 1]) < f_tol, dev  # measured 0.17 / 0.50 px (camera / projector)
        assert abs(d[0, 2]) < c_tol and abs(d[1, 2]) < c_tol, dev  # measured ≤ 0.43 px
        # The lens as a whole: true pixel rays re-projected by the recovered model.
        j, i = np.mgrid[0 : t.height : 8, 0 : t.width : 8].astype(float)
        xn, yn = undistort_normalized(i.ravel(), j.ravel(), t.K_array, t.dist_array)
        p = project(np.stack([xn, yn, np.ones_like(xn)], 1), g.K_array, g.dist_array)
        assert np.sqrt(np.mean(np.sum((p - np.stack([i.ravel(), j.ravel()], 1)) ** 2, 1))) < 0.6, dev
    dR = got.projector_from_camera.R_array @ truth.projector_from_camera.R_array.T
    assert _angle_deg(dR) < 0.06  # measured 0.020°
    assert np.linalg.norm(got.projector_from_camera.t_array - truth.projector_from_camera.t_array) < 0.4  # 0.1 mm


def test_turntable_axis_and_origin(solved, calib_session):
    truth = load_calibration_truth(calib_session)
    tt, got = truth.calibration.turntable, solved.calibration.turntable
    assert got is not None
    assert np.degrees(np.arccos(np.clip(got.axis_array @ tt.axis_array, -1, 1))) < 0.1  # measured 0.009°
    assert np.linalg.norm(got.origin_array - tt.origin_array) < 0.8  # measured 0.13 mm at this size
    # The recovered turns follow the TRUE angles (view.json's are rounded to 1°).
    table = [v for v in truth.views if v.kind == "table"]
    true_turn = np.array([v.true_angle_deg - table[0].true_angle_deg for v in table])
    assert np.abs(solved.turntable.recovered_deg - true_turn).max() < 0.1
    assert np.abs(solved.turntable.recovered_deg - solved.turntable.reported_deg).max() < 1.5


def test_report_names_every_view(solved):
    text = solved.report()
    for r in solved.views:
        assert f"\n{r.name}   " in text
    st = solved.stereo  # the figures the report prints are the fit's own
    assert f"camera    {np.sqrt(np.mean(st.view_rms[:, 0] ** 2)):.4f} px" in text
    assert f"projector {np.sqrt(np.mean(st.view_rms[:, 1] ** 2)):.4f} px" in text
    o = solved.calibration.turntable.origin
    assert f"origin ({o[0]:.3f}, {o[1]:.3f}, {o[2]:.3f}) mm" in text


# -- the one-parameter radial model --------------------------------------------------------------


def _distort(model: RadialModel, ideal: np.ndarray) -> np.ndarray:
    """Invert ``model.correct`` by fixed-point iteration (the model is a small correction)."""
    x = ideal.copy()
    for _ in range(60):
        x = x + (ideal - model.correct(x))
    return x


def test_radial_sweep_recovers_a_known_model():
    truth = RadialModel(x0=270.0, y0=182.0, f=-0.06 / (320**2), rms=0.0)
    board = BoardSpec()
    K = np.array([[900.0, 0, 256], [0, 900, 192], [0, 0, 1]])
    rng = np.random.default_rng(5)
    views = []
    for _ in range(8):
        rvec = rng.normal(0, 0.35, 3)
        t = (
            np.array([rng.uniform(-40, 40), rng.uniform(-30, 30), rng.uniform(380, 520)])
            - cv2.Rodrigues(rvec)[0] @ board.centre
        )
        ideal = project(board.object_points() @ cv2.Rodrigues(rvec)[0].T + t, K, np.zeros(5))
        views.append(_distort(truth, ideal))
    got = sweep(board.object_points()[:, :2], views, (512, 384))
    assert got.rms < 1e-3
    assert abs(got.x0 - truth.x0) < 1.0 and abs(got.y0 - truth.y0) < 1.0
    assert got.f == pytest.approx(truth.f, rel=0.01)


def test_radial_to_brown_residual():
    """Centred on the principal point, the model is nearly Brown's k1 (with k2, k3 for its inverse)."""
    K = np.array([[900.0, 0, 255.5], [0, 900, 191.5], [0, 0, 1]])
    model = RadialModel(x0=255.5, y0=191.5, f=-0.02 / (320**2), rms=0.0)
    fit = to_brown(model, K, (512, 384))
    assert fit.max_px < 0.01
    assert fit.dist[0] == pytest.approx(model.f * 900**2, rel=0.05)  # k1 ≈ f·fx²
    assert np.abs(fit.dist[2:4]).max() < 1e-6  # centred: no decentring terms


def test_radial1_option(calib_session):
    """The original lens model calibrates, and says how well its Brown form reproduces it."""
    res = solve(calib_session, CalibrateParams(distortion="radial1"))
    assert set(res.radial) == {"camera", "projector"}
    rms = np.sqrt(np.mean(res.stereo.view_rms**2, axis=0))
    # One radial term cannot follow the rig's k2 and decentring: worse than Brown, still sub-pixel.
    assert rms[0] < 0.5 and rms[1] < 0.5
    assert res.radial["camera"][0].f < 0  # pincushion correction of a barrel lens: x2 = (1 − f d²)…, f < 0
    assert "one-parameter radial model" in res.report()


# -- the command and bad input ------------------------------------------------------------------


def test_command_writes_the_calibration(calib_session, solved, tmp_path):
    out = tmp_path / "out" / "recovered.json"
    result = CliRunner().invoke(app, ["calibrate", str(calib_session), "-o", str(out), "--quiet"])
    assert result.exit_code == 0, result.output
    cal = Calibration.model_validate_json(out.read_text())
    assert np.allclose(cal.camera.K_array, solved.calibration.camera.K_array)
    assert np.allclose(cal.turntable.origin_array, solved.calibration.turntable.origin_array)
    report = (tmp_path / "out" / "recovered.report.txt").read_text()
    assert "reprojection RMS" in report
    assert sorted(p.name for p in out.parent.iterdir()) == ["recovered.json", "recovered.report.txt"]


def _fails(session: Path, tmp_path: Path) -> str:
    """Run the command on a bad session: one line, exit code 2, nothing written."""
    out = tmp_path / "never" / "c.json"
    result = CliRunner().invoke(app, ["calibrate", str(session), "-o", str(out)])
    assert result.exit_code == 2, result.output
    assert not out.parent.exists() or not any(out.parent.iterdir())
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ")
    return lines[0]


def test_board_never_found(calib_session, tmp_path):
    s = _copy(calib_session, tmp_path / "s", [0, 1, 2, 3, 4])
    for i in (0, 1, 2, 3, 4):
        cv2.imwrite(str(s / "views" / f"{i:03d}" / "00.png"), np.full((384, 512), 120, np.uint8))
    msg = _fails(s, tmp_path)
    assert "not found in views 000, 001, 002, 003, 004" in msg and "0 of 5" in msg


def test_a_view_without_its_board_is_named_with_the_reason(calib_session, tmp_path):
    s = _copy(calib_session, tmp_path / "s", [0, 1, 2, 3, 4])
    cv2.imwrite(str(s / "views" / "002" / "00.png"), np.full((384, 512), 120, np.uint8))
    res = solve(s)  # four views remain: calibrated, the fifth named with why
    rec = res.views[2]
    assert rec.corners is None and rec.left_out[0].startswith("board not found in the white image (00.png)")
    assert "findChessboardCornersSB" in rec.left_out[0]
    assert "left out: board not found" in format_report(res)


def test_too_few_poses(calib_session, tmp_path):
    msg = _fails(_copy(calib_session, tmp_path / "s", [0, 1, 2]), tmp_path)
    assert "3 of 3 views have the board, at least 4 are needed" in msg


def _unlight_left_half(view: Path) -> None:
    """The projector reaches only the right part of the board: the code images equal black on the left."""
    black = cv2.imread(str(view / "01.png"), cv2.IMREAD_GRAYSCALE)
    for k in range(2, 42):
        img = cv2.imread(str(view / f"{k:02d}.png"), cv2.IMREAD_GRAYSCALE)
        img[:, :256] = black[:, :256]
        cv2.imwrite(str(view / f"{k:02d}.png"), img)


def test_board_partly_outside_the_projector(calib_session, tmp_path):
    s = _copy(calib_session, tmp_path / "s", [0, 1, 2, 3, 4])
    _unlight_left_half(s / "views" / "001")
    res = solve(s)  # one such view: left out of the projector, named, calibration still made
    rec = res.views[1]
    assert rec.corners is not None and rec.projector_rms is None
    assert "could not be mapped into the projector" in rec.left_out[0]
    assert any("views 001" in w for w in res.warnings)
    assert any("no board-on-turntable views" in w for w in res.warnings) and res.calibration.turntable is None
    _unlight_left_half(s / "views" / "003")  # two: only 3 complete views remain
    msg = _fails(s, tmp_path)
    assert "only 3 views have every board corner inside the projector's field" in msg and "001, 003" in msg


def test_scan_session_is_refused(tmp_path):
    from support import SAMPLE

    msg = _fails(SAMPLE, tmp_path)
    assert "session.json [kind]" in msg and "calibration session" in msg


def test_outlier_view_is_flagged_and_left_out(calib_session, tmp_path):
    """A view whose images were bent (its vertical lines curved) is named and left out."""
    s = _copy(calib_session, tmp_path / "s", [0, 1, 2, 3, 4, 5, 6])
    view = s / "views" / "003"
    ys, xs = np.mgrid[0:384, 0:512].astype(np.float32)
    map_x = xs + 10.0 * ((ys - 192) / 192) ** 2  # bends the vertical lines by up to 10 px
    for k in range(42):
        img = cv2.imread(str(view / f"{k:02d}.png"), cv2.IMREAD_GRAYSCALE)
        cv2.imwrite(str(view / f"{k:02d}.png"), cv2.remap(img, map_x, ys, cv2.INTER_LINEAR))
    res = solve(s)
    rec = res.views[3]
    assert rec.camera_rms is None and "outlier in the camera calibration" in rec.left_out[0]
    assert all(r.camera_rms is not None for k, r in enumerate(res.views) if k != 3)
    assert "003   free" in res.report() and "left out: outlier" in res.report()
    assert np.sqrt(np.mean(res.stereo.view_rms[:, 0] ** 2)) < 0.1


def test_merge_sessions_appends_views_and_truth(calib_session, tmp_path):
    from capture.sim.calibration_session import merge_sessions

    truth = json.loads((truth_dir(calib_session) / "truth.json").read_text())
    parts = []
    for name, views in (("a", [0, 1, 2]), ("b", [3, 4])):
        s = _copy(calib_session, tmp_path / name, views)
        truth_dir(s).mkdir()
        (truth_dir(s) / "truth.json").write_text(json.dumps({**truth, "views": [truth["views"][k] for k in views]}))
        parts.append(s)
    merged = merge_sessions(*parts)
    assert not parts[1].exists() and not truth_dir(parts[1]).exists()
    got = load_calibration_truth(merged)
    assert len(got.views) == 5 and np.allclose(got.views[4].R, truth["views"][4]["R"])
    for k in range(5):
        assert json.loads((merged / "views" / f"{k:03d}" / "view.json").read_text())["index"] == k
        same = (merged / "views" / f"{k:03d}" / "07.png").read_bytes() == (
            calib_session / "views" / f"{k:03d}" / "07.png"
        ).read_bytes()
        assert same, k


def test_capture_calibration_command_writes_a_calibration_session(tmp_path):
    from typer.testing import CliRunner

    from capture.sim.truth import truth_dir
    from pipeline.cli import app
    from pipeline.session import Session

    path = tmp_path / "cal"
    res = CliRunner().invoke(
        app, ["capture-calibration", str(path), "--width", "256", "--free-views", "2", "--table-angle", "10"]
    )
    assert res.exit_code == 0, res.output
    session = Session(path)
    m = session.manifest
    assert (m.kind, m.pattern_set, m.image_count) == ("calibration", "gray-colrow-inv", 42)
    assert m.board is not None and tuple(m.board.inner_corners) == (11, 8)
    assert session.view_indices() == [0, 1, 2]
    assert all(len(session.image_paths(v)) == 42 and session.image_paths(v)[41].is_file() for v in range(3))
    assert session.view_manifest(0).angle_deg is None and abs(session.view_manifest(2).angle_deg - 10) <= 1
    assert (truth_dir(path) / "truth.json").is_file()

    bad = CliRunner().invoke(app, ["capture-calibration", str(tmp_path / "bad"), "--width", "100"])
    assert bad.exit_code == 2 and "width" in bad.output and not (tmp_path / "bad").exists()
