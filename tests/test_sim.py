"""The virtual rig at a small size: session contract, truth, angles, and an independent
check of the rendered geometry (Gray-code decoding against the projector model)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from scipy.special import ndtr

from capture.session_writer import SessionWriter
from capture.sim import SimRigParams, capture_sim_session, load_truth, truth_dir, view_angles
from capture.sim.bust import (
    BUST_HEIGHT_MM,
    RELIEF_CHART_RADIUS,
    RELIEF_FEATURES,
    RELIEF_TEXT,
    base_radius,
    make_bust_mesh,
    relief_height,
)
from capture.sim.render import build_pattern_table, pattern_columns
from capture.sim.rig import default_rig_calibration
from pipeline.errors import SessionError
from pipeline.geometry import object_from_camera, project, transform
from pipeline.session import Calibration, Session, SessionManifest

SMALL = dict(camera_width=320, camera_height=240, supersample=2, views=2, mesh_spacing_mm=0.8)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    root = tmp_path_factory.mktemp("sim") / "scan-small"
    calls = []
    capture_sim_session(root, SimRigParams(**SMALL), progress=lambda i, n: calls.append((i, n)))
    assert calls == [(0, 2), (1, 2)]
    return root


def _images(sess: Session, index: int) -> np.ndarray:
    return np.stack([cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sess.image_paths(index)]).astype(np.float32)


def _camera_from_object(calib: Calibration, angle: float) -> np.ndarray:
    return np.linalg.inv(object_from_camera(calib.turntable.origin_array, calib.turntable.axis_array, angle))


# --- the session on disk -----------------------------------------------------------------
def test_truth_is_a_sibling_not_inside(session):
    t = truth_dir(session)
    assert t == session.parent / "scan-small.truth"
    assert t.is_dir() and (t / "truth.json").is_file() and (t / "object.ply").is_file()
    assert sorted(p.name for p in t.glob("view-*.npz")) == ["view-000.npz", "view-001.npz"]
    assert sorted(p.name for p in session.iterdir()) == ["calibration.json", "session.json", "views"]
    assert sorted(p.name for p in (session / "views").iterdir()) == ["000", "001"]  # no temporary folders left


def test_manifests_validate_with_pipeline_models(session):
    sess = Session(session)
    m = sess.manifest
    assert (m.format, m.kind, m.pattern_set) == ("p3d-session/1", "scan", "gray10-lineshift8")
    assert (m.camera.width, m.camera.height, m.projector.width, m.projector.height) == (320, 240, 800, 600)
    assert m.created.endswith("Z") and m.rig["name"]
    assert sess.calibration.turntable is not None
    assert sess.view_indices() == [0, 1]
    for i in (0, 1):
        img = cv2.imread(str(sess.image_path(i, 19)), cv2.IMREAD_UNCHANGED)
        assert img.dtype == np.uint8 and img.shape == (240, 320)


def test_angles_true_and_reported(session):
    sess, tr = Session(session), load_truth(session)
    assert tr.true_angles_deg[0] == 0.0 and tr.reported_angles_deg[0] == 0.0
    assert sess.view_manifest(0).angle_deg == 0.0
    assert sess.view_manifest(1).angle_deg == tr.reported_angles_deg[1] == round(tr.true_angles_deg[1])
    # Many views, no rendering: the jitter's bounds hold for every view after 000.
    true, reported = view_angles(SimRigParams(views=36, step_deg=10.0))
    err = np.abs(true - 10.0 * np.arange(36))[1:]
    assert np.all(err >= 0.3) and np.all(err <= 0.6)
    assert np.array_equal(reported, np.round(true)) and true[0] == 0.0


def test_truth_round_trip(session):
    tr = load_truth(session)
    assert tr.params == SimRigParams(**SMALL)
    assert tr.calibration == Session(session).calibration
    for v in tr.views:
        assert len(v.points) > 1000 and np.all(np.isfinite(v.points))
        assert v.pixels.dtype == np.int32 and len(np.unique(v.pixels, axis=0)) == len(v.pixels)
        assert v.normals.shape == v.points.shape and np.allclose(np.linalg.norm(v.normals, axis=1), 1.0)
        assert np.all(v.points[:, 2] >= -1e-9)  # on the bust, never on the disc (z < 0)


def test_truth_points_project_to_their_pixels(session):
    tr = load_truth(session)
    cal = tr.calibration
    for i, v in enumerate(tr.views):
        xc = transform(_camera_from_object(cal, tr.true_angles_deg[i]), v.points)
        uv = project(xc, cal.camera.K_array, cal.camera.dist_array)
        assert np.abs(uv - v.pixels).max() < 1e-3  # truth is stored as float32 (~10 nm)


# --- the images --------------------------------------------------------------------------
def test_white_brighter_than_black_on_the_object(session):
    sess, tr = Session(session), load_truth(session)
    for i, v in enumerate(tr.views):
        im = _images(sess, i)
        white, black = im[0][v.pixels[:, 1], v.pixels[:, 0]], im[1][v.pixels[:, 1], v.pixels[:, 0]]
        assert np.mean(white > black) > 0.99
        assert np.median(white - black) > 60
        assert np.median(black) > 0  # the DLP's black is not zero


def _decode_gray(bits: np.ndarray) -> np.ndarray:
    """bits : (10, n) 0/1, MSB first → binary column numbers (n,). Independent of the renderer."""
    gray = np.zeros(bits.shape[1], np.int64)
    for b in bits:
        gray = (gray << 1) | b
    binary = gray.copy()
    shift = gray >> 1
    while np.any(shift):
        binary ^= shift
        shift >>= 1
    return binary


def test_gray_code_matches_projector_model(session):
    sess, tr = Session(session), load_truth(session)
    cal = tr.calibration
    R, t = cal.projector_from_camera.R_array, cal.projector_from_camera.t_array
    for i, v in enumerate(tr.views):
        im = _images(sess, i)
        vals = im[:, v.pixels[:, 1], v.pixels[:, 0]]
        white, black = vals[0], vals[1]
        decoded = _decode_gray((vals[2:12] > (white + black) / 2).astype(np.int64))
        xc = transform(_camera_from_object(cal, tr.true_angles_deg[i]), v.points)
        u = project(xc @ R.T + t, cal.projector.K_array, cal.projector.dist_array)[:, 0]
        column = np.floor(u + 0.5).astype(np.int64)
        well_lit = white - black > 25
        assert well_lit.mean() > 0.8
        assert np.mean(np.abs(decoded - column)[well_lit] <= 1) >= 0.95


def test_cast_shadows_exist_and_are_dark(session):
    sess, tr = Session(session), load_truth(session)
    n_shadow = 0
    for i, v in enumerate(tr.views):
        if len(v.shadow_pixels) == 0:
            continue
        n_shadow += len(v.shadow_pixels)
        im = _images(sess, i)
        sj, si = v.shadow_pixels[:, 1], v.shadow_pixels[:, 0]
        lit = np.median(im[0][v.pixels[:, 1], v.pixels[:, 0]] - im[1][v.pixels[:, 1], v.pixels[:, 0]])
        assert np.median(im[0][sj, si] - im[1][sj, si]) < 0.2 * lit
        # a shadowed pixel is never a truth (lit) pixel
        lit_set = set(map(tuple, v.pixels.tolist()))
        assert not any(tuple(p) in lit_set for p in v.shadow_pixels.tolist())
    assert n_shadow > 0


def test_refuses_a_session_that_holds_views(session):
    with pytest.raises(SessionError):
        capture_sim_session(session, SimRigParams(**SMALL))


# --- the parts ---------------------------------------------------------------------------
def test_pattern_columns_follow_the_contract():
    w = 800
    c = np.arange(w)
    assert pattern_columns(0, w).all() and not pattern_columns(1, w).any()
    assert np.array_equal(pattern_columns(2, w), c >= 512)  # MSB of the Gray code is the MSB of c
    bits = np.stack([pattern_columns(k, w) for k in range(2, 12)]).astype(np.int64)
    assert np.array_equal(_decode_gray(bits), c)
    shifts = np.stack([pattern_columns(k, w) for k in range(12, 20)])
    assert np.array_equal(shifts.sum(axis=0), np.ones(w)) and np.array_equal(np.argmax(shifts, axis=0), c % 8)


def test_pattern_table_is_box_convolved_with_gaussian():
    table = build_pattern_table(800, 0.35, 1.0, black_level=0.025)
    rng = np.random.default_rng(0)
    u = rng.uniform(-3, 802, 2000).astype(np.float32)
    sigma = np.full(u.shape, 0.6, np.float32)  # exactly a table level
    got = table.lookup(u, sigma)
    c = np.arange(800)[None, :]
    box = ndtr((u[:, None] - c + 0.5) / 0.6) - ndtr((u[:, None] - c - 0.5) / 0.6)  # (n, 800)
    lit = np.stack([pattern_columns(k, 800) for k in range(20)]).astype(float)
    expected = box @ (0.025 * lit[0:1] + 0.975 * lit).T
    assert np.abs(got - expected).max() < 2e-3  # linear interpolation at 1/32 px


def test_mesh_is_a_closed_bust_that_fits():
    mesh = make_bust_mesh(1.0)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    lo, hi = mesh.bounds
    assert lo[2] == 0.0 and 120 <= hi[2] <= 160 and hi[2] == BUST_HEIGHT_MM
    assert np.hypot(mesh.vertices[:, 0], mesh.vertices[:, 1]).max() <= 80
    # Not rotationally symmetric: no rotation about z maps the shape onto itself.
    z, phi = np.meshgrid(np.linspace(5, 145, 60), np.linspace(-np.pi, np.pi, 90, endpoint=False), indexing="ij")
    r = base_radius(z, phi)
    for shift in range(1, 90):
        assert np.abs(np.roll(r, shift, axis=1) - r).max() > 3.0


def test_relief_spans_0_2_to_2_mm():
    for f in RELIEF_FEATURES:
        phi = np.pi + f["arc_mm"] / RELIEF_CHART_RADIUS
        h = relief_height(np.array([phi]), np.array([np.mean(f["z_mm"])]))[0]
        assert h == pytest.approx(f["height_mm"], rel=0.05)
    heights = [abs(f["height_mm"]) for f in RELIEF_FEATURES] + [abs(t["height_mm"]) for t in RELIEF_TEXT]
    assert min(heights) == pytest.approx(0.2) and max(heights) == pytest.approx(2.0)
    z, phi = np.meshgrid(np.linspace(0, 40, 400), np.linspace(-np.pi, np.pi, 4000), indexing="ij")
    h = relief_height(phi.ravel(), z.ravel())
    assert 1.9 <= np.abs(h).max() <= 2.01
    front = np.abs(phi.ravel()) < 1.0
    assert h[front].max() == pytest.approx(1.0, abs=0.03) and h[front].min() == pytest.approx(-0.5, abs=0.03)
    assert np.all(h[z.ravel() < 3.0] == 0.0)  # nothing near the table


def test_rig_keeps_field_of_view_when_scaled():
    full, small = default_rig_calibration(), default_rig_calibration((512, 384))
    assert small.camera.K[0][0] == pytest.approx(full.camera.K[0][0] / 4)
    assert (small.camera.K[0][2] + 0.5) == pytest.approx((full.camera.K[0][2] + 0.5) / 4)
    assert np.linalg.norm(full.turntable.axis) == pytest.approx(1.0)
    assert full.turntable.axis[1] < -0.9  # up is -y in the camera: the camera looks slightly down
    R = np.asarray(full.projector_from_camera.R)
    assert np.degrees(np.arccos(R[2, 2])) == pytest.approx(20.0, abs=0.5)


def test_session_writer_writes_views_whole(tmp_path):
    cal = default_rig_calibration((64, 48))
    w = SessionWriter(tmp_path / "s", cal, "test rig").create()
    SessionManifest.model_validate(json.loads((tmp_path / "s" / "session.json").read_text()))
    imgs = np.zeros((20, 48, 64), np.uint8)
    w.write_view(0, imgs, 0.0)
    assert json.loads((tmp_path / "s/views/000/view.json").read_text())["complete"] is True
    with pytest.raises(SessionError):
        w.write_view(0, imgs, 0.0)
    with pytest.raises(SessionError):
        w.write_view(1, imgs[:19], 45.0)
    with pytest.raises(SessionError):
        w.write_view(1, np.zeros((20, 48, 63), np.uint8), 45.0)
    assert sorted(p.name for p in (tmp_path / "s/views").iterdir()) == ["000"]
    with pytest.raises(SessionError):
        SessionWriter(tmp_path / "s", cal, "test rig").create()
