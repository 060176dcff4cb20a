"""The register stage: per-view poses against the virtual rig's truth, robustness, bad input.

Errors of a view's pose are measured against the truth as
- rotation: the angle of ``R_est · R_trueᵀ`` (degrees);
- translation: the RMS distance (mm) between the view's own cloud points placed by the
  estimated and by the true pose (so a rotation about a far-away point is not hidden).

The sample session is rendered at 512x384; its clouds carry systematic errors of tens of µm
(``tests/test_accuracy.py``), and the refined poses fit them better than the true poses do,
so the bounds here are those of the data (measured: 0.021° and 38 µm at worst), not of ICP.
Full-resolution figures are in ``docs/register.md``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from support import copy_session, require_external, restamp

from capture.sim.truth import load_truth
from pipeline import actions
from pipeline.errors import CalibrationError, SessionError, StageError
from pipeline.formats.ply import read_ply, write_ply
from pipeline.geometry import object_from_camera, transform, turntable_basis
from pipeline.importers.stanford_bunny import CONF_CONVENTIONS, RING, RING_PAIRS, bunny_conf_lines
from pipeline.importers.stanford_bunny import bunny_conf_poses as read_conf
from pipeline.importers.stanford_bunny import load_bunny_scan as read_scan
from pipeline.measure.pair_fit import PairFit
from pipeline.register import (
    Axis,
    RegisterParams,
    Scan,
    TurntableModel,
    estimate_normals_pca,
    initial_poses,
    kabsch,
    register_views,
    robust_weights,
    turntable_angle_deg,
)
from pipeline.register.adjust import match_stats
from pipeline.register.rigid import displacement_rms, rigid, rotation_angle_deg, rotation_from_vector, twist_between
from pipeline.session import Session


def bunny_folder() -> Path:
    """The Stanford bunny's range scans, real data read in place (skipped when absent)."""
    return require_external("stanford_bunny_range_scans")


# -- helpers ---------------------------------------------------------------------------


def poses_of(session: Path) -> dict:
    return json.loads((session / "work" / "register" / "poses.json").read_text())


def pose_errors(session: Path, doc: dict) -> list[tuple[float, float]]:
    """(rotation error in degrees, translation error in mm) per view, against the truth."""
    truth = load_truth(session)
    tt = truth.calibration.turntable
    out = []
    for row in doc["views"]:
        v = row["index"]
        if row["matrix"] is None:  # excluded: no pose to measure
            out.append((float("nan"), float("nan")))
            continue
        T = np.asarray(row["matrix"])
        T_true = object_from_camera(tt.origin_array, tt.axis_array, truth.true_angles_deg[v])
        points = read_ply(session / "work" / "cloud" / f"view-{v:03d}.ply")["points"]
        out.append((rotation_angle_deg(T[:3, :3] @ T_true[:3, :3].T), displacement_rms(T, T_true, points)))
    return out


def sample_scans(session: Path) -> tuple[list[Scan], np.ndarray, np.ndarray]:
    """The session's clouds as scans, its reported angles and starting poses."""
    s = Session(session)
    views = s.view_indices()
    scans = [
        Scan.build(**{k: c[k] for k in ("points", "normals")})
        for c in (read_ply(s.stage_dir("cloud") / f"view-{v:03d}.ply") for v in views)
    ]
    angles = np.array([s.view_manifest(v).angle_deg for v in views])
    tt = s.calibration.turntable
    return scans, angles, initial_poses(tt.origin_array, tt.axis_array, angles)


def set_angle(session: Path, view: int, angle: float) -> None:
    path = session / "views" / f"{view:03d}" / "view.json"
    meta = json.loads(path.read_text())
    meta["angle_deg"] = angle
    path.write_text(json.dumps(meta))


@pytest.fixture(scope="module")
def registered(processed_sample, tmp_path_factory) -> Path:
    """A copy of the processed sample (with its truth) after the register stage."""
    dst = copy_session(processed_sample, tmp_path_factory.mktemp("register") / "s", with_work=True, with_truth=True)
    actions.run(dst, ["register"])
    return dst


# -- the sample session against its truth ------------------------------------------------


def test_refined_poses_match_the_truth(registered):
    errors = pose_errors(registered, poses_of(registered))
    assert errors[0][0] < 1e-9 and errors[0][1] < 1e-9  # view 000 keeps its turntable pose exactly
    rot = [e[0] for e in errors]
    trans = [e[1] for e in errors]
    assert max(rot) < 0.035, rot  # measured 0.021°
    assert max(trans) < 0.060, trans  # measured 0.038 mm
    # The reported angles were 0.3-0.6° off (read out to 1°): ICP removed 95 % of that.
    truth = load_truth(registered)
    reported_error = np.abs(truth.reported_angles_deg - truth.true_angles_deg)[1:]
    assert np.all(np.array(rot[1:]) < 0.1 * reported_error)


def test_poses_json_reports_every_view(registered):
    doc = poses_of(registered)
    assert doc["format"] == "p3d-poses/1" and doc["frame"] == "object" and doc["mode"] == "turntable"
    session = Session(registered)
    tt = session.calibration.turntable
    for row in doc["views"]:
        T = np.asarray(row["matrix"])
        assert T.shape == (4, 4) and np.allclose(T[3], [0, 0, 0, 1])
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
        assert row["status"] == "registered" and row["excluded"] is False and row["reason"] == ""
        assert row["angle_reported_deg"] == session.view_manifest(row["index"]).angle_deg
        assert row["angle_correction_deg"] == pytest.approx(row["angle_refined_deg"] - row["angle_reported_deg"])
        assert abs(row["angle_correction_deg"]) < 1.0
        assert 0.5 < row["overlap"] <= 1.0
        assert 0.0 < row["residual_rms_mm"] < 0.1
        # In turntable mode the matrix is the turntable pose at the refined angle (up to the axis refinement).
        T_model = object_from_camera(tt.origin_array, tt.axis_array, row["angle_refined_deg"])
        assert displacement_rms(T, T_model, np.array([[0.0, 0.0, 500.0]])) < 0.1
    view0 = np.asarray(doc["views"][0]["matrix"])
    assert np.array_equal(view0, object_from_camera(tt.origin_array, tt.axis_array, 0.0))
    assert doc["loop"]["closed"] and abs(doc["loop"]["misclosure_deg"]) < 0.1
    assert doc["axis"]["refined"] and doc["axis"]["tilt_deg"] < 0.05 and doc["axis"]["shift_mm"] < 0.05
    assert all(p["accepted"] for p in doc["pairs"]) and len(doc["pairs"]) == 8


def test_rerun_is_fresh_and_the_stamp_holds_small_metrics(registered):
    assert [r.status for r in actions.run(registered, ["register"])] == ["fresh"]
    stamp = json.loads((registered / "work" / "register" / "stage.stamp.json").read_text())
    assert stamp["metrics"]["registered"] == 8 and stamp["metrics"]["excluded"] == []
    assert stamp["metrics"]["warnings"] == []
    assert "views/003/view.json" in stamp["inputs"]  # the reported angles are part of the key


def test_an_angle_reported_10_degrees_off_is_recovered(registered, tmp_path):
    session = copy_session(registered, tmp_path / "s", with_work=True, with_truth=True)
    set_angle(session, 3, 145.0)  # reported 135
    states = {(r.stage, r.view): r.state for r in actions.status(session)}
    assert states[("register", None)] == "stale"
    actions.run(session, ["register"])
    doc = poses_of(session)
    row = doc["views"][3]
    assert row["status"] == "registered"
    assert row["angle_correction_deg"] == pytest.approx(-9.65, abs=0.05)  # true angle 135.348°
    errors = pose_errors(session, doc)
    assert max(e[0] for e in errors) < 0.035 and max(e[1] for e in errors) < 0.060


def assert_excluded(session: Path, view: int, reason: str) -> dict:
    """poses.json marks ``view`` excluded with ``reason``, invents no pose for it, and register's
    metrics and fuse's skip list name it; the other views keep the usual accuracy. Returns poses.json."""
    doc = poses_of(session)
    row = doc["views"][view]
    assert row["excluded"] is True and row["status"] == "excluded" and reason in row["reason"], row
    assert row["matrix"] is None and row["residual_rms_mm"] is None and row["angle_refined_deg"] is None
    assert all(r["excluded"] is False for r in doc["views"] if r["index"] != view)
    stamp = json.loads((session / "work" / "register" / "stage.stamp.json").read_text())
    assert stamp["metrics"]["excluded"] == [view] and stamp["metrics"]["registered"] == 7
    assert reason in stamp["metrics"]["excluded_reasons"][f"{view:03d}"]
    assert any(f"view {view:03d} excluded" in w for w in stamp["metrics"]["warnings"])
    res = actions.run(session, ["fuse"])
    assert [s["view"] for s in res[-1].metrics["skipped"]] == [view]
    assert view not in res[-1].metrics["views"]
    return doc


def test_a_view_that_overlaps_nothing_is_excluded_with_its_reason(registered, tmp_path):
    session = copy_session(registered, tmp_path / "s", with_work=True, with_truth=True)
    path = session / "work" / "cloud" / "view-005.ply"
    cloud = read_ply(path)
    write_ply(path, cloud["points"] + [400.0, 0.0, 0.0], normals=cloud["normals"])  # far beside the table
    restamp(path)
    actions.run(session, ["register"], force=True)
    doc = assert_excluded(session, 5, "overlaps no neighbouring view")
    assert [r["index"] for r in doc["views"] if r["status"] == "registered"] == [0, 1, 2, 3, 4, 6, 7]
    # Its neighbours were paired instead (90° apart they overlap too little to count, 4 %),
    # and the ring 6-7-0-1-2-3-4 still holds every other view.
    assert [4, 6] in [p["views"] for p in doc["pairs"]]
    # The ring is now an open chain (4 and 6 are its ends), so errors add up along it:
    # measured 0.040° at worst.
    errors = pose_errors(session, doc)
    assert max(e[0] for k, e in enumerate(errors) if k != 5) < 0.06


def test_a_view_of_something_else_is_excluded(registered, tmp_path):
    # View 002 sees another object where the bust stands: a ball of 40 mm radius.
    session = copy_session(registered, tmp_path / "s", with_work=True, with_truth=True)
    path = session / "work" / "cloud" / "view-002.ply"
    points = read_ply(path)["points"]
    centre = np.median(points, axis=0)
    rng = np.random.default_rng(3)
    d = rng.normal(size=(20000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 2] < 0]  # the half facing the camera (which looks along +z)
    write_ply(path, centre + 40.0 * d, normals=d)
    restamp(path)
    actions.run(session, ["register"], force=True)
    doc = assert_excluded(session, 2, "overlaps no neighbouring view")
    errors = pose_errors(session, doc)
    assert max(e[0] for k, e in enumerate(errors) if k != 2) < 0.06


def test_a_view_with_an_empty_cloud_is_excluded(registered, tmp_path):
    session = copy_session(registered, tmp_path / "s", with_work=True, with_truth=True)
    write_ply(session / "work" / "cloud" / "view-003.ply", np.zeros((0, 3)), normals=np.zeros((0, 3)))
    restamp(session / "work" / "cloud" / "view-003.ply")
    from typer.testing import CliRunner

    from pipeline.cli import app

    out = CliRunner().invoke(app, ["register", str(session), "--force"])
    assert out.exit_code == 0, out.output
    assert "warning: view 003 excluded: its cloud holds no points" in out.output
    doc = assert_excluded(session, 3, "holds no points")
    errors = pose_errors(session, doc)
    assert max(e[0] for k, e in enumerate(errors) if k != 3) < 0.06
    assert max(e[1] for k, e in enumerate(errors) if k != 3) < 0.08


def test_free_mode_reaches_the_truth_too(processed_sample):
    scans, angles, poses = sample_scans(processed_sample)
    reg = register_views(scans, poses, RegisterParams(mode="free"), angles, Axis(np.zeros(3), np.array([0, 0, 1.0])))
    truth = load_truth(processed_sample)
    tt = truth.calibration.turntable
    assert reg.registered.all() and reg.thetas_deg is None and reg.loop["closed"]
    for k, T in enumerate(reg.poses):
        T_true = object_from_camera(tt.origin_array, tt.axis_array, truth.true_angles_deg[k])
        # Measured 0.035° / 0.067 mm (0.018° / 0.050 mm with decode.min_contrast 16: the dim,
        # noisier points that 8 adds at the sample's 512 x 384 loosen free mode; at full
        # resolution the turntable default is unaffected, 0.0038° / 6.7 µm).
        assert rotation_angle_deg(T[:3, :3] @ T_true[:3, :3].T) < 0.05
        assert displacement_rms(T, T_true, scans[k].points) < 0.09
    # The turn about the calibrated axis that best explains each free pose is the true angle.
    M = turntable_basis(tt.origin_array, tt.axis_array)
    assert abs(turntable_angle_deg(reg.poses[3], M) - truth.true_angles_deg[3]) < 0.03


def test_point_to_point_converges_and_point_to_plane_is_better(processed_sample):
    scans, angles, poses = sample_scans(processed_sample)
    axis = Axis(np.zeros(3), np.array([0, 0, 1.0]))
    truth = load_truth(processed_sample)
    true_angles = truth.true_angles_deg
    fast = dict(sample_points=6000, pair_sample_points=2000, iterations=8)
    worst = {}
    for method in ("point_to_point", "point_to_plane"):
        reg = register_views(scans, poses, RegisterParams(method=method, **fast), angles, axis)
        assert reg.registered.all()
        worst[method] = np.max(np.abs(reg.thetas_deg - true_angles))
    # With these settings point-to-point settles about 0.13° off on this 512x384 session (its nearest neighbours
    # lie up to half the 0.55 mm point spacing beside the true match); point-to-plane 0.02°.
    assert worst["point_to_point"] < 0.3
    assert worst["point_to_plane"] < 0.04
    assert worst["point_to_plane"] < 0.5 * worst["point_to_point"]


# -- bad input -----------------------------------------------------------------------------


def test_a_cloud_with_non_finite_points_is_a_clear_error_naming_the_file(processed_session):
    path = processed_session / "work" / "cloud" / "view-002.ply"
    cloud = read_ply(path)
    cloud["points"][7] = np.nan
    write_ply(path, cloud["points"], normals=cloud["normals"])
    restamp(path)
    with pytest.raises(StageError) as err:
        actions.run(processed_session, ["register"])
    assert "view-002.ply" in str(err.value) and "non-finite" in str(err.value)
    assert not (processed_session / "work" / "register" / "poses.json").exists()


def test_a_view_without_an_angle_or_a_rig_without_an_axis_is_refused(processed_session):
    set_angle(processed_session, 4, None)
    with pytest.raises(SessionError) as err:
        actions.run(processed_session, ["register"])
    assert "angle_deg" in str(err.value) and "004" in str(err.value)
    set_angle(processed_session, 4, 180.0)
    cal_path = processed_session / "calibration.json"
    cal = json.loads(cal_path.read_text())
    del cal["turntable"]
    cal_path.write_text(json.dumps(cal))
    with pytest.raises(CalibrationError) as err:
        actions.run(processed_session, ["register"])
    assert "turntable" in str(err.value)


def test_params_refuse_a_schedule_that_runs_fine_to_coarse():
    with pytest.raises(ValueError):
        RegisterParams(distances_mm=[0.5, 2.0])
    with pytest.raises(ValueError):
        RegisterParams(distances_mm=[5.0, 2.0], global_from_mm=1.0)
    assert RegisterParams().global_distances_mm == [1.0, 0.5]
    assert RegisterParams().pair_distances_mm == [5.0, 2.0, 1.0]


# -- the pieces on synthetic data -----------------------------------------------------------


def height(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A surface with no symmetry (mm): two bumps on a tilted, curved sheet."""
    return (
        8.0 * np.exp(-((x - 5) ** 2 + (y - 8) ** 2) / 120.0)
        + 5.0 * np.exp(-((x + 12) ** 2 + (y + 10) ** 2) / 60.0)
        + 0.004 * x * y
        + 0.01 * x**2
    )


def bumpy_patch(x0: float, x1: float, spacing: float = 0.5, rng=None) -> np.ndarray:
    """(n, 3) mm points of :func:`height` over x0 ≤ x < x1, |y| < 30, 400 mm in front of the origin."""
    x, y = np.meshgrid(np.arange(x0, x1, spacing), np.arange(-30.0, 30.0, spacing))
    pts = np.stack([x.ravel(), y.ravel(), height(x, y).ravel() + 400.0], axis=1)
    if rng is not None:
        pts += rng.normal(0.0, 0.01, pts.shape)
    return pts


def test_free_registration_of_scans_without_normals():
    rng = np.random.default_rng(5)
    world_a, world_b = bumpy_patch(-40, 15, rng=rng), bumpy_patch(-15, 40, rng=rng)
    true_b = rigid(rotation_from_vector(np.deg2rad([3.0, -2.0, 10.0])), np.array([4.0, -3.0, 2.0]))
    cam_b = transform(np.linalg.inv(true_b), world_b)  # view b seen in its own frame
    # Start 2° (about the patch's middle) and 1.5 mm off.
    R = rotation_from_vector(np.deg2rad([1.2, -1.0, 1.2]))
    centre = np.array([0.0, 0.0, 402.0])
    start_b = rigid(R, centre - R @ centre + np.array([1.0, -0.8, 0.7])) @ true_b
    scans = [Scan.build(world_a), Scan.build(cam_b)]  # no normals: PCA ones are estimated
    assert np.allclose(np.linalg.norm(scans[1].normals, axis=1), 1.0)
    reg = register_views(scans, np.stack([np.eye(4), start_b]), RegisterParams(mode="free"))
    assert reg.registered.all() and np.array_equal(reg.poses[0], np.eye(4))
    assert rotation_angle_deg(reg.poses[1][:3, :3] @ true_b[:3, :3].T) < 0.01
    assert displacement_rms(reg.poses[1], true_b, cam_b) < 0.005


def test_pca_normals_are_the_surface_normals_and_face_the_viewpoint():
    pts = bumpy_patch(-20, 20)
    n = estimate_normals_pca(pts, 12)
    assert np.all(n[:, 2] < 0)  # toward the origin, 400 mm in front of which the patch lies
    x, y, e = pts[:, 0], pts[:, 1], 1e-5
    true = np.stack(
        [
            -(height(x + e, y) - height(x - e, y)) / (2 * e),
            -(height(x, y + e) - height(x, y - e)) / (2 * e),
            np.ones(len(x)),
        ],
        axis=1,
    )
    true /= np.linalg.norm(true, axis=1, keepdims=True)
    inner = (np.abs(x) < 18) & (np.abs(y) < 28)  # a neighbourhood at the patch's edge is one-sided
    # Within 1.1° where the bumps curve most (a 12-point neighbourhood spans about 1 mm).
    assert np.min(np.abs(np.einsum("ij,ij->i", n[inner], true[inner]))) > np.cos(np.deg2rad(1.5))


def test_kabsch_recovers_a_rigid_motion_exactly():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(50, 3)) * 30
    T = rigid(rotation_from_vector([0.3, -0.2, 0.5]), np.array([5.0, -2.0, 1.0]))
    assert np.allclose(kabsch(A, transform(T, A), np.ones(50)), T, atol=1e-10)


def test_robust_weights_keep_small_residuals_and_shrink_large_ones():
    r = np.array([0.01, -0.02, 0.015, -0.01, 1.0])  # robust spread 1.4826 · 0.015 mm
    huber = robust_weights(r, "huber", 2.0)
    assert np.all(huber[:4] == 1.0) and huber[4] == pytest.approx(2.0 * 1.4826 * 0.015 / 1.0)
    tukey = robust_weights(r, "tukey", 4.685)
    assert np.all(tukey[:4] > 0.9) and tukey[4] == 0.0
    assert np.all(robust_weights(r, "none", 2.0) == 1.0)


def test_turntable_model_is_the_session_frame_and_its_basis_is_its_derivative():
    origin, axis = np.array([0.0, 68.5, 525.7]), np.array([0.0, -0.978, -0.208])
    axis /= np.linalg.norm(axis)
    angles = np.array([0.0, 45.0, 100.0])
    poses = initial_poses(origin, axis, angles)
    model = TurntableModel(poses[0], 0.0, np.deg2rad(angles), solve=[1, 2], refine_axis=True)
    assert np.allclose(model.poses(), poses, atol=1e-12)
    M = turntable_basis(origin, axis)
    assert turntable_angle_deg(poses[2], M) == pytest.approx(100.0)
    B = model.basis()
    assert B.shape == (18, 6)
    for k in range(6):
        step = np.zeros(6)
        step[k] = 1e-6
        moved = TurntableModel(poses[0], 0.0, np.deg2rad(angles), solve=[1, 2], refine_axis=True)
        moved.step(step)
        twist = np.concatenate([twist_between(a, b) for a, b in zip(moved.poses(), poses)]) / 1e-6
        assert np.allclose(twist, B[:, k], atol=1e-4)
    # View 000 never moves. The other rows are O(1) (rad or mm of twist per unit parameter);
    # the axis columns are finite differences, so round-off leaves ~1e-8 where the truth is 0.
    assert np.abs(B[:6]).max() < 1e-6


# -- real data: the Stanford bunny's range scans ----------------------------------------------


def load_bunny_scan(name: str) -> np.ndarray:
    """(n, 3) points of one range scan in its scanner frame, mm (the reader is the benchmark's)."""
    return read_scan(name, bunny_folder())


def bunny_conf_poses() -> dict[str, np.ndarray]:
    """bun.conf as 4x4 scan→world poses in mm (the reader is shared with the benchmark)."""
    return read_conf(bunny_folder())


def perturbed_starts(true: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Every pose but the first moved by 5° and 5 mm in random directions."""
    start = true.copy()
    for k in range(1, len(true)):
        turn, shift = rng.normal(size=3), rng.normal(size=3)
        start[k] = (
            rigid(
                rotation_from_vector(turn / np.linalg.norm(turn) * np.deg2rad(5.0)), shift / np.linalg.norm(shift) * 5.0
            )
            @ true[k]
        )
    return start


def test_bunny_ring_scans_are_registered_from_5_degrees_and_5_mm_off():
    conf = bunny_conf_poses()
    points = [load_bunny_scan(n) for n in RING]
    scans = [Scan.build(p) for p in points]  # the scans have no normals
    true = np.stack([conf[n] for n in RING])
    rng = np.random.default_rng(1)
    # Tukey's weight settles in ~26 steps on these noisy (170 µm) scans; Huber gets to the same
    # poses but needs up to 50 steps a level (``bench/registration.py --bunny``, docs/register.md).
    params = RegisterParams(
        mode="free",
        distances_mm=[20.0, 10.0, 5.0, 2.0, 1.0],
        global_from_mm=2.0,
        robust="tukey",
        robust_k=4.685,
        iterations=50,
    )
    solutions = []
    for _ in range(3):
        reg = register_views(scans, perturbed_starts(true, rng), params)
        assert reg.registered.all() and np.array_equal(reg.poses[0], np.eye(4)) and reg.loop["closed"]
        solutions.append(reg.poses)
    # Repeatable: three different starts end at the same poses (measured: within 0.0001°, 0.1 µm).
    for other in solutions[1:]:
        assert max(rotation_angle_deg(A[:3, :3] @ B[:3, :3].T) for A, B in zip(other, solutions[0])) < 0.005
        assert max(displacement_rms(A, B, p) for A, B, p in zip(other, solutions[0], points)) < 0.005
    poses = solutions[0]
    rot = [rotation_angle_deg(T[:3, :3] @ Tt[:3, :3].T) for T, Tt in zip(poses, true)]
    trans = [displacement_rms(T, Tt, p) for T, Tt, p in zip(poses, true, points)]
    # The issue asks for 0.1° and 0.2 mm against bun.conf. That is not reachable because bun.conf is
    # itself an ICP result (of all 10 scans, by other software) and is off by more: every start ends
    # at one solution, 0.33° / 0.35 mm from bun.conf at worst (bun180; bun090 0.25° / 0.30 mm), which
    # fits the scans better than bun.conf does (below); Open3D's multiway lands there too (within
    # 0.06°; ``bench/registration.py --bunny-open3d``). So this asserts the measured distance.
    assert max(rot) < 0.4 and max(trans) < 0.42, (rot, trans)
    # ...and the fit is better than bun.conf's on average over the ring pairs (measured 171.4 against
    # 181.9 µm RMS point-to-plane at ≤ 1 mm; the pair 180-270: 196 against 261 µm).
    pairs = [(p.i, p.j) for p in reg.pairs if p.accepted]
    everything = [s.sample(10**6, rng) for s in scans]
    est, _ = match_stats(scans, everything, poses, pairs, 1.0, params)
    ref, _ = match_stats(scans, everything, true, pairs, 1.0, params)
    assert np.mean([r for _, r in est.values()]) < 0.97 * np.mean([r for _, r in ref.values()])


def test_bun_conf_is_read_in_the_convention_that_makes_the_scans_overlap():
    # SOURCE.md's convention (p_w = Rᵀ·p + t, quaternion x, y, z, w) against the other readings of
    # the same lines (R or Rᵀ, the inverse or not, w first), each scored by the share of the ring
    # pairs' points with a neighbour within 1 mm (measured: 61 % against 1-14 % for every other).
    lines = bunny_conf_lines(bunny_folder())
    points = [load_bunny_scan(n) for n in RING]
    fit = PairFit(points, distance=1.0)
    matched = {
        label: np.mean([o for o, _ in fit(np.stack([make(*lines[n]) for n in RING]), RING_PAIRS).values()])
        for label, make in CONF_CONVENTIONS.items()
    }
    first, *others = CONF_CONVENTIONS
    assert np.allclose(
        np.stack([CONF_CONVENTIONS[first](*lines[n]) for n in RING]), np.stack([bunny_conf_poses()[n] for n in RING])
    )  # the reader the tests use
    assert matched[first] > 0.5, matched
    assert all(matched[o] < 0.25 for o in others), matched


def test_axis_leverage_finds_what_breaks_the_symmetry():
    """A cylinder about the axis (a surface of revolution) has no leverage on the rotation about
    it; a box face on its side has, and the sample with an axis share takes those points."""
    from pipeline.register.icp import Scan, sample_indices

    rng = np.random.default_rng(3)
    phi = rng.uniform(0, 2 * np.pi, 20000)
    z = rng.uniform(0, 100, 20000)
    cylinder = np.stack([50 * np.cos(phi), 50 * np.sin(phi), z], axis=1)
    cyl_normals = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], axis=1)
    # A box face at y = 10 … 30, x = 60, whose normal (+y) is not radial.
    u, w = rng.uniform(10, 30, 500), rng.uniform(20, 40, 500)
    face = np.stack([np.full(500, 60.0), u, w], axis=1)
    face_normals = np.tile([0.0, 1.0, 0.0], (500, 1))
    scan = Scan.build(np.vstack([cylinder, face]), np.vstack([cyl_normals, face_normals]))
    lev = scan.axis_leverage(np.zeros(3), np.array([0.0, 0.0, 1.0]))
    assert np.abs(lev[:20000]).max() < 1e-9  # n · (a × p) = 0 on the cylinder
    assert np.all(lev[20000:] == pytest.approx(60.0))  # |(0,1,0) · (z × (60, y, z))| = 60 mm
    even = sample_indices(len(lev), 1000, np.random.default_rng(0))
    biased = sample_indices(len(lev), 1000, np.random.default_rng(0), lev, 0.5)
    assert np.sum(even >= 20000) < 60 and np.sum(biased >= 20000) == 500  # all of the face
    assert len(np.unique(biased)) == 1000 and np.all(np.diff(biased) > 0)
