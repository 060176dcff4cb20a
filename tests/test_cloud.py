"""Cloud stage: triangulation, working volume, normals, build_cloud.

The tests build a realistic synthetic rig (camera 2048x1536 at ~500 mm from the object,
projector 800x600 turned ~20 deg about the camera's y axis, ~180 mm to the side, both with
Brown distortion) and synthetic observations that are exactly consistent with it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.cloud import (
    GRID_NORMAL,
    NO_NORMAL,
    PCA_NORMAL,
    CloudParams,
    build_cloud,
    estimate_normals,
    working_volume_mask,
)
from pipeline.cloud.triangulate import triangulate
from pipeline.cloud.volume import field_volume
from pipeline.errors import StageError
from pipeline.geometry import pixel_rays, project, turntable_basis
from pipeline.session import Calibration

SPHERE_CENTRE = np.array([5.0, -10.0, 520.0])
SPHERE_RADIUS = 60.0


# -- the synthetic rig ---------------------------------------------------------------


def make_calibration(
    turntable: bool = True, camera_distortion: bool = True, projector_distortion: bool = True
) -> Calibration:
    """A rig like the real one; the flags can zero either lens's distortion coefficients."""
    theta = np.deg2rad(20.0)  # the projector, 180 mm to the right, turns back toward the object
    c, s = np.cos(theta), np.sin(theta)
    R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    centre = np.array([180.0, -15.0, 25.0])  # projector centre, camera frame, mm
    t = -R @ centre
    up = np.array([0.0, -np.cos(np.deg2rad(20)), -np.sin(np.deg2rad(20))])
    data = {
        "format": "p3d-calibration/1",
        "camera": {
            "width": 2048,
            "height": 1536,
            "K": [[3800.0, 0.0, 1019.3], [0.0, 3804.0, 771.8], [0.0, 0.0, 1.0]],
            "dist": [-0.15, 0.1, 1.1e-3, -0.8e-3, 0.0] if camera_distortion else [0.0] * 5,
        },
        "projector": {
            "width": 800,
            "height": 600,
            "K": [[1450.0, 0.0, 404.0], [0.0, 1452.0, 310.0], [0.0, 0.0, 1.0]],
            "dist": [0.06, -0.03, 6e-4, -4e-4, 0.0] if projector_distortion else [0.0] * 5,
        },
        "projector_from_camera": {"R": R.tolist(), "t": t.tolist()},
    }
    if turntable:
        data["turntable"] = {"origin": (SPHERE_CENTRE - 70.0 * up).tolist(), "axis": up.tolist()}
    return Calibration.model_validate(data)


def _projector_frame(calib: Calibration, points: np.ndarray) -> np.ndarray:
    pose = calib.projector_from_camera
    return points @ pose.R_array.T + pose.t_array


def _projector_centre(calib: Calibration) -> np.ndarray:
    pose = calib.projector_from_camera
    return -pose.R_array.T @ pose.t_array


def sphere_hits(calib: Calibration, x: np.ndarray, y: np.ndarray):
    """Front intersection of camera pixels' rays with the sphere: (points, hit mask)."""
    d = pixel_rays(x, y, calib.camera.K_array, calib.camera.dist_array)
    b = d @ SPHERE_CENTRE
    disc = b * b - SPHERE_CENTRE @ SPHERE_CENTRE + SPHERE_RADIUS**2
    s = b - np.sqrt(np.where(disc > 0, disc, np.nan))
    return d * s[:, None], disc > 0


def projector_u(calib: Calibration, points: np.ndarray) -> np.ndarray:
    return project(_projector_frame(calib, points), calib.projector.K_array, calib.projector.dist_array)[:, 0]


def lit_and_seen(calib: Calibration, points: np.ndarray, margin_deg: float = 10.0) -> np.ndarray:
    """Sphere points facing both devices by more than ``margin_deg``, inside the projector image."""
    n = (points - SPHERE_CENTRE) / SPHERE_RADIUS
    to_cam = -points / np.linalg.norm(points, axis=1, keepdims=True).clip(1e-9)
    to_proj = _projector_centre(calib) - points
    to_proj /= np.linalg.norm(to_proj, axis=1, keepdims=True)
    lim = np.sin(np.deg2rad(margin_deg))
    uv = project(_projector_frame(calib, points), calib.projector.K_array, calib.projector.dist_array)
    inside = (uv[:, 0] > 0) & (uv[:, 0] < 799) & (uv[:, 1] > 0) & (uv[:, 1] < 599)
    return (np.einsum("ij,ij->i", n, to_cam) > lim) & (np.einsum("ij,ij->i", n, to_proj) > lim) & inside


def sphere_observations(calib: Calibration, rows: np.ndarray):
    """Decode-like observations of the sphere: integer rows and columns, exact sub-pixel x.

    For each camera row, the projector column u(x) seen along the row is sampled, each
    integer column's crossing bracketed and then refined by Newton steps on the exact
    model, so that the sphere point seen at (x, y) projects to exactly u = c.
    Returns x, y, column (int32), sorted by (y, column).
    """
    xs, ys, cs = [], [], []
    grid = np.arange(0.0, 2048.0, 2.0)
    for row in rows:
        yy = np.full(grid.size, float(row))
        pts, hit = sphere_hits(calib, grid, yy)
        good = hit & lit_and_seen(calib, np.nan_to_num(pts))
        u = np.where(good, projector_u(calib, np.nan_to_num(pts)), np.nan)
        # Brackets [i, i+1] of consecutive good samples that contain an integer column.
        ok = good[:-1] & good[1:] & (u[1:] > u[:-1])
        lo, hi = np.floor(u[:-1]), np.floor(u[1:])
        for i in np.flatnonzero(ok & (hi > lo)):
            for col in np.arange(lo[i] + 1, hi[i] + 1):
                f = (col - u[i]) / (u[i + 1] - u[i])
                xs.append(grid[i] + f * 2.0)
                ys.append(float(row))
                cs.append(col)
    x, y, c = np.array(xs), np.array(ys), np.array(cs)
    for _ in range(8):  # Newton on u(x) = c with a central-difference slope
        h = 1e-4
        up = projector_u(calib, sphere_hits(calib, x + h, y)[0])
        um = projector_u(calib, sphere_hits(calib, x - h, y)[0])
        u0 = projector_u(calib, sphere_hits(calib, x, y)[0])
        x = x - (u0 - c) * 2 * h / (up - um)
    order = np.lexsort((c, y))
    return x[order], y[order], c[order].astype(np.int32)


@pytest.fixture(scope="module")
def calib() -> Calibration:
    return make_calibration()


@pytest.fixture(scope="module")
def sphere_obs(calib):
    return sphere_observations(calib, np.arange(700, 860))


def random_sphere_points(calib: Calibration, n: int, seed: int = 0) -> np.ndarray:
    """Points on the sphere that both devices see."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(4 * n, 3))
    pts = SPHERE_CENTRE + SPHERE_RADIUS * v / np.linalg.norm(v, axis=1, keepdims=True)
    return pts[lit_and_seen(calib, pts)][:n]


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)))


# -- triangulation -------------------------------------------------------------------


def test_triangulate_recovers_points_from_continuous_columns(calib):
    truth = random_sphere_points(calib, 3000)
    xy = project(truth, calib.camera.K_array, calib.camera.dist_array)
    points, valid = triangulate(xy[:, 0], xy[:, 1], projector_u(calib, truth), calib)
    assert valid.all()
    assert np.abs(points - truth).max() <= 1e-6


def test_triangulate_is_exact_on_consistent_integer_observations(calib, sphere_obs):
    x, y, column = sphere_obs
    assert column.dtype == np.int32 and np.all(y == np.round(y))
    truth, _ = sphere_hits(calib, x, y)
    assert np.abs(projector_u(calib, truth) - column).max() < 1e-7  # the fixture is consistent
    points, valid = triangulate(x, y, column, calib)
    assert valid.all()
    assert np.abs(points - truth).max() <= 1e-6


def plane_observations(calib: Calibration, step: float = 16.0):
    """A tilted plane filling the camera's view: pixels, continuous columns, true points."""
    gx, gy = np.meshgrid(np.arange(0.0, 2048.0, step), np.arange(0.0, 1536.0, step))
    x, y = gx.ravel(), gy.ravel()
    d = pixel_rays(x, y, calib.camera.K_array, calib.camera.dist_array)
    normal = np.array([0.15, -0.3, -1.0]) / np.linalg.norm([0.15, -0.3, -1.0])
    points = d * ((normal @ [0.0, 0.0, 520.0]) / (d @ normal))[:, None]
    uv = project(_projector_frame(calib, points), calib.projector.K_array, calib.projector.dist_array)
    lit = (uv[:, 0] >= 0) & (uv[:, 0] <= 799) & (uv[:, 1] >= 0) & (uv[:, 1] <= 599)
    return x[lit], y[lit], uv[lit, 0], points[lit]


@pytest.mark.parametrize("ignored", ["camera", "projector"])
def test_triangulate_uses_the_full_lens_models(calib, ignored):
    """Leaving out either lens's distortion errs far beyond 10 um: the full model is in use."""
    x, y, u, truth = plane_observations(calib)
    points, valid = triangulate(x, y, u, calib)
    assert valid.all() and np.abs(points - truth).max() <= 1e-6
    wrong = make_calibration(camera_distortion=ignored != "camera", projector_distortion=ignored != "projector")
    points, valid = triangulate(x, y, u, wrong)
    err = np.linalg.norm(points[valid] - truth[valid], axis=1)
    assert np.median(err) > 0.1  # 0.9 mm (camera) and 0.3 mm (projector) in this rig


def test_triangulate_rejects_points_behind_the_camera(calib):
    # Along the central camera ray the depth grows without bound as the column nears the
    # projection u_inf of the ray's point at infinity; past it, the "intersection" lies
    # behind the camera.
    pose = calib.projector_from_camera
    Kp, dp = calib.projector.K_array, calib.projector.dist_array
    u_inf = project(np.array([[0.0, 0.0, 1.0]]) @ pose.R_array.T, Kp, dp)[0, 0]
    u_far = projector_u(calib, np.array([[0.0, 0.0, 2000.0]]))[0]
    cx, cy = calib.camera.K_array[0, 2], calib.camera.K_array[1, 2]
    xn, yn = 0.0, 0.0  # the principal point's ray (the camera's distortion is zero there)
    columns = np.array([u_far, 2 * u_inf - u_far])
    points, valid = triangulate(np.full(2, cx), np.full(2, cy), columns, calib)
    assert valid.tolist() == [True, False]
    assert np.allclose(points[0], [xn, yn, 2000.0], atol=1e-6)
    assert np.isnan(points[1]).all()


def test_triangulate_rejects_rays_along_the_column_surfaces(calib):
    """A rig whose baseline runs along the projector columns cannot triangulate columns."""
    data = calib.model_dump()
    data["projector_from_camera"] = {"R": np.eye(3).tolist(), "t": [0.0, -150.0, 0.0]}
    vertical = Calibration.model_validate(data)
    x = np.array([900.0, 1000.0, 1100.0])
    points, valid = triangulate(x, np.full(3, 700.0), np.array([350, 400, 450]), vertical)
    assert not valid.any()


def test_triangulate_empty_and_mismatched(calib):
    points, valid = triangulate(np.empty(0), np.empty(0), np.empty(0, np.int32), calib)
    assert points.shape == (0, 3) and valid.shape == (0,)
    with pytest.raises(ValueError):
        triangulate(np.zeros(3), np.zeros(2), np.zeros(3), calib)


# -- working volume ------------------------------------------------------------------


def test_working_volume_keeps_the_cylinder_only(calib):
    tt = calib.turntable
    M = turntable_basis(tt.origin_array, tt.axis_array)
    # (x, y, z) in the turntable frame and whether the default volume keeps it.
    cases = [
        ((0, 0, 50), True),
        ((60, -70, 249), True),
        ((0, 99, 1.5), True),
        ((0, 60, 1.2), True),  # an object's base, just above the table
        ((0, 101, 50), False),
        ((-80, 80, 50), False),  # beyond 100 mm of the axis
        ((10, 10, 0.6), False),
        ((10, 10, -30), False),  # the table (its noisy points) and below
        ((10, 10, 251), False),
    ]
    local = np.array([c[0] for c in cases], dtype=float)
    points = tt.origin_array + local @ M  # back to the camera frame
    points = np.vstack([points, [np.nan] * 3])
    keep, stats = working_volume_mask(points, tt, 100.0, CloudParams().z_min_mm, 250.0)
    assert keep.tolist() == [c[1] for c in cases] + [False]
    assert stats == {
        "volume": "cylinder",
        "outside_radius": 2,
        "below": 2,
        "above": 1,
        "radius_mm": 100.0,
        "z_max_mm": 250.0,
    }


def pinhole_rig(camera_height_mm: float = 100.0, distance_mm: float = 500.0) -> Calibration:
    """A camera looking horizontally at a vertical turntable axis ``distance_mm`` ahead, its
    centre ``camera_height_mm`` above the table; no distortion; a projector beside it with a
    wider field (so the camera's field bounds the volume)."""
    theta = np.deg2rad(15.0)
    c, s = np.cos(theta), np.sin(theta)
    R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    centre = np.array([130.0, 0.0, 0.0])
    return Calibration.model_validate(
        {
            "format": "p3d-calibration/1",
            "camera": {
                "width": 2000,
                "height": 1500,
                "K": [[4000.0, 0.0, 999.5], [0.0, 4000.0, 749.5], [0.0, 0.0, 1.0]],
                "dist": [0.0] * 5,
            },
            "projector": {
                "width": 800,
                "height": 600,
                "K": [[1000.0, 0.0, 399.5], [0.0, 1000.0, 299.5], [0.0, 0.0, 1.0]],
                "dist": [0.0] * 5,
            },
            "projector_from_camera": {"R": R.tolist(), "t": (-R @ centre).tolist()},
            "turntable": {"origin": [0.0, camera_height_mm, distance_mm], "axis": [0.0, -1.0, 0.0]},
        }
    )


def test_field_volume_is_the_cameras_field_at_the_axis():
    # The borders' rays x/z = ±1000/4000 meet the plane of the axis 125 mm beside it; the top
    # border's y/z = -750/4000 reaches 100 + 0.1875 · 625 mm at the far side of that cylinder.
    radius, z_max = field_volume(pinhole_rig())
    assert radius == pytest.approx(125.0, rel=1e-9)
    assert z_max == pytest.approx(100.0 + 0.1875 * 625.0, rel=1e-9)
    # The volume follows the set-up: twice as far, twice the field.
    radius2, _ = field_volume(pinhole_rig(distance_mm=1000.0))
    assert radius2 == pytest.approx(250.0, rel=1e-9)


def test_default_volume_holds_the_sample_object_and_not_the_table():
    """The sample session's calibration gives a cylinder that holds every true surface point of
    the object (all views) with room to spare, and the default keeps the table out."""
    from capture.sim.truth import load_truth
    from pipeline.cloud.volume import resolve_volume
    from pipeline.session import Session

    path = Path(__file__).resolve().parent.parent / "sessions" / "sample-bust"
    radius, z_min, z_max = resolve_volume(CloudParams(), Session(path).calibration)
    truth = load_truth(path)
    pts = np.concatenate([v.points for v in truth.views if v is not None])  # object frame: z up the axis
    r, z = np.hypot(pts[:, 0], pts[:, 1]), pts[:, 2]
    assert 1.2 * r.max() < radius < 4 * r.max()  # the bust's 72 mm; the field 146 mm
    assert 1.05 * z.max() < z_max < 2 * z.max()
    assert z_min > 0  # the table top (z = 0) is cut
    # Given values win over the field's.
    assert resolve_volume(CloudParams(radius_mm=90.0, z_max_mm=200.0), Session(path).calibration) == (
        90.0,
        z_min,
        200.0,
    )


def test_working_volume_without_turntable_keeps_all(calib):
    points = np.array([[0.0, 0.0, 500.0], [1e4, 0.0, 500.0], [np.nan, 0.0, 0.0]])
    keep, stats = working_volume_mask(points, None, 100.0, 1.0, 250.0)
    assert keep.tolist() == [True, True, False]
    assert "no turntable" in stats["volume"]


def test_threads_do_not_change_the_cloud(calib, sphere_obs):
    x, y, column = sphere_obs
    args = (x, y, column, np.ones(len(x)), np.full(len(x), 0.5), calib, CloudParams())
    one = build_cloud(*args, threads=1)
    for threads in (2, 5):
        many = build_cloud(*args, threads=threads)
        for name in ("points", "normals", "grey", "quality", "row", "column"):
            assert np.array_equal(getattr(many, name), getattr(one, name)), name
        assert {k: v for k, v in many.stats.items() if k != "seconds"} == {
            k: v for k, v in one.stats.items() if k != "seconds"
        }


# -- normals -------------------------------------------------------------------------


def test_sphere_normals_are_true_and_face_the_camera(calib, sphere_obs):
    x, y, column = sphere_obs
    cloud = build_cloud(x, y, column, np.ones(len(x)), np.full(len(x), 0.5), calib, CloudParams())
    assert len(cloud) > 0.98 * len(x)
    truth = (cloud.points - SPHERE_CENTRE) / SPHERE_RADIUS
    err = angle_deg(cloud.normals.astype(float), truth)
    assert np.median(err) < 1.0
    assert np.percentile(err, 99) < 5.0
    assert np.all(np.einsum("ij,ij->i", cloud.normals, cloud.points) < 0)
    assert np.allclose(np.linalg.norm(cloud.normals, axis=1), 1.0, atol=1e-6)
    assert cloud.stats["normals_grid"] > 0.95 * len(cloud)


def _plane_grid(rows: int, cols: int, step_at: int | None = None):
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    r, c = r.ravel(), c.ravel()
    z = 500.0 + (20.0 if step_at is not None else 0.0) * (c >= (step_at or 0))
    pts = np.stack([c * 0.4 - 10.0, r * 0.13 - 1.0, z], axis=1)
    return pts, r, c


def test_normals_do_not_cross_depth_steps():
    pts, r, c = _plane_grid(12, 40, step_at=20)
    normals, source = estimate_normals(pts, r, c)
    assert (source == GRID_NORMAL).all()
    assert np.allclose(normals, [0.0, 0.0, -1.0], atol=1e-6)


def test_normals_fall_back_to_pca_or_none():
    pts, r, c = _plane_grid(20, 20)
    sparse = (r % 2 == 0) & (c % 2 == 0)  # no point keeps a grid neighbour
    pts, r, c = pts[sparse], r[sparse], c[sparse]
    m = len(pts)
    # Then one point alone, and a lone line of points (no plane to fit).
    line = np.stack([np.arange(10) * 0.2, np.zeros(10), np.full(10, 700.0)], axis=1)
    pts = np.vstack([pts, [[500.0, 500.0, 900.0]], line])
    r, c = np.concatenate([r, [0], np.full(10, 100)]), np.concatenate([c, [100], np.arange(10) * 3])
    normals, source = estimate_normals(pts, r, c)
    assert (source[:m] == PCA_NORMAL).all() and (source[m:] == NO_NORMAL).all()
    assert np.allclose(normals[:m], [0.0, 0.0, -1.0], atol=1e-6)
    assert np.all(normals[m:] == 0)


# -- build_cloud ---------------------------------------------------------------------


def test_build_cloud_crops_and_counts(calib, sphere_obs):
    x, y, column = sphere_obs
    white = np.linspace(0, 1, len(x), dtype=np.float32)
    quality = np.linspace(1, 2, len(x), dtype=np.float32)
    params = CloudParams(z_max_mm=70.0)  # the sphere spans 10 to 130 mm above the table
    cloud = build_cloud(x, y, column, quality, white, calib, params)
    s = cloud.stats
    assert s["observations"] == len(x)
    assert s["outside_volume"] > 0 and s["above"] == s["outside_volume"]
    assert s["points"] == len(cloud) == s["observations"] - s["not_triangulated"] - s["outside_volume"] - s["no_normal"]
    tt = calib.turntable
    M = turntable_basis(tt.origin_array, tt.axis_array)
    assert ((cloud.points - tt.origin_array) @ M.T)[:, 2].max() <= 70.0
    # The per-point arrays follow their observations.
    idx = np.searchsorted(white, cloud.grey)
    assert np.array_equal(cloud.row, y[idx].astype(np.int32))
    assert np.array_equal(cloud.column, column[idx])
    assert np.allclose(cloud.quality, quality[idx])
    assert cloud.normals.dtype == np.float32 and cloud.grey.dtype == np.float32


def test_build_cloud_of_nothing_is_empty(calib):
    cloud = build_cloud(np.empty(0), np.empty(0), np.empty(0, np.int32), np.empty(0), np.empty(0), calib, CloudParams())
    assert len(cloud) == 0 and cloud.points.shape == (0, 3) and cloud.normals.shape == (0, 3)
    assert cloud.stats["observations"] == 0 and cloud.stats["points"] == 0


def test_build_cloud_rejects_arrays_of_different_lengths(calib):
    with pytest.raises(StageError, match="differ in length"):
        build_cloud(np.zeros(3), np.zeros(3), np.zeros(2, np.int32), np.zeros(3), np.zeros(3), calib)


def test_params_are_strict_and_documented():
    with pytest.raises(ValueError):
        CloudParams(radius=5.0)
    with pytest.raises(ValueError):
        CloudParams(z_min_mm=10.0, z_max_mm=5.0)
    for name, f in CloudParams.model_fields.items():
        assert f.description and f.description.endswith("."), name


# -- the fast (table) triangulation --------------------------------------------------


def strong_calibration() -> Calibration:
    """The test rig with lenses about twice as strong (and k3 terms)."""
    data = make_calibration().model_dump()
    data["camera"]["dist"] = [-0.35, 0.25, 2e-3, -1.5e-3, -0.05]
    data["projector"]["dist"] = [0.15, -0.1, 1.5e-3, -1e-3, 0.02]
    return Calibration.model_validate(data)


def random_observations(calib: Calibration, n: int, seed: int = 0):
    """Rays through random sub-pixel x on integer rows, paired with random integer
    columns (many pairs meet far away, behind a device or outside the projector rows)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-20.0, calib.camera.width + 20.0, n)
    y = rng.integers(-3, calib.camera.height + 3, n).astype(np.float64)
    column = rng.integers(-3, calib.projector.width + 3, n).astype(np.int32)
    return x, y, column


def certified(x, y, column, calib):
    """(n,) bool: the points the table solver certifies (the others go to the exact one)."""
    from pipeline.cloud.triangulate import triangulate_tables

    points, ok = triangulate_tables(x, y, column, calib)
    assert np.isfinite(points[ok]).all() and np.isnan(points[~ok]).all()
    return ok


@pytest.mark.parametrize("which", ["test", "strong"])
def test_fast_triangulation_agrees_with_the_exact_solver(which):
    from pipeline.cloud.triangulate import triangulate_exact

    calib = make_calibration() if which == "test" else strong_calibration()
    x, y, column = random_observations(calib, 60000)
    fast, fast_valid = triangulate(x, y, column, calib)
    exact, exact_valid = triangulate_exact(x, y, column, calib)
    assert np.array_equal(fast_valid, exact_valid)
    assert 0.5 * len(x) < exact_valid.sum() < len(x)  # both kinds of pair are there
    assert np.abs(fast[fast_valid] - exact[exact_valid]).max() <= 1e-6
    assert np.isnan(fast[~fast_valid]).all()
    ok = certified(x, y, column, calib)
    assert ok.sum() > 0.4 * len(x) and not (ok & ~exact_valid).any()


def test_fast_triangulation_is_exact_on_the_sphere(calib, sphere_obs):
    from pipeline.cloud.triangulate import triangulate_exact

    x, y, column = sphere_obs
    assert certified(x, y, column, calib).all()  # the tables take every real observation
    points, valid = triangulate(x, y, column, calib)
    exact, _ = triangulate_exact(x, y, column, calib)
    truth, _ = sphere_hits(calib, x, y)
    assert valid.all()
    assert np.abs(points - exact).max() <= 1e-7
    assert np.abs(points - truth).max() <= 1e-6


def test_fast_triangulation_checks_each_point_where_l1_changes_sign(calib, sphere_obs, monkeypatch):
    """The per-point orientation and angle checks give the same as the combined test."""
    import dataclasses
    import importlib

    tri = importlib.import_module("pipeline.cloud.triangulate")
    x, y, column = sphere_obs
    tables = tri.rig_tables(calib, 50.0)
    assert tables.l1_sign != 0
    before = certified(x, y, column, calib)
    monkeypatch.setattr(tri, "rig_tables", lambda c, m: dataclasses.replace(tables, l1_sign=0))
    assert np.array_equal(certified(x, y, column, calib), before)
    points, valid = triangulate(x, y, column, calib)
    exact, _ = tri.triangulate_exact(x, y, column, calib)
    assert valid.all() and np.abs(points - exact).max() <= 1e-7


def test_rig_tables_are_accurate_and_cached(calib):
    from pipeline.cloud.tables import rig_tables

    for c in (calib, strong_calibration()):
        tables = rig_tables(c, 50.0)
        assert tables.camera.max_error < 1e-11 and tables.projector.max_error < 1e-11
        assert rig_tables(c, 50.0) is tables  # built once per calibration and margin
    assert rig_tables(calib, 20.0) is not rig_tables(calib, 50.0)


def test_fast_triangulation_of_the_sample_session(processed_sample):
    """Real decoded observations of the checked-in sample: fast path equals the exact solver."""
    from pipeline.cloud.triangulate import triangulate_exact
    from pipeline.decode.observations import Observations
    from pipeline.session import Session

    root = processed_sample
    obs = Observations.load(root / "work" / "decode" / "view-000.npz")
    cal = Session(root).calibration
    points, valid = triangulate(obs.x, obs.y, obs.column, cal)
    exact, exact_valid = triangulate_exact(obs.x, obs.y, obs.column, cal)
    assert np.array_equal(valid, exact_valid)
    assert np.abs(points[valid] - exact[valid]).max() <= 1e-6
    # (At this reduced size the tables certify few points and the exact solver takes them;
    # the full-size agreement is tested on the synthetic rig above.)


def test_build_cloud_takes_points_the_tables_cannot(calib, sphere_obs):
    """Observations off the integer rows go to the exact solver and keep their order."""
    from pipeline.cloud.triangulate import triangulate_exact

    x, y, column = sphere_obs
    y = y.copy()
    y[::50] += 0.25  # off-grid rows: not for the tables (nor grid neighbours)
    cloud = build_cloud(x, y, column, np.ones(len(x)), np.arange(len(x), dtype=np.float32), calib)
    points, valid = triangulate_exact(x, y, column, calib)
    from pipeline.cloud.volume import resolve_volume

    inside, stats = working_volume_mask(points, calib.turntable, *resolve_volume(CloudParams(), calib))
    normals, source = estimate_normals(points[valid & inside], y[valid & inside], column[valid & inside])
    keep = np.flatnonzero(valid & inside)[source > 0]
    assert np.array_equal(cloud.grey.astype(int), keep)
    assert np.abs(cloud.points - points[keep]).max() <= 1e-7
    assert angle_deg(cloud.normals.astype(float), normals[source > 0].astype(float)).max() < 0.01
    assert {k: cloud.stats[k] for k in stats} == stats


def test_build_cloud_fuses_triangulation_and_crop_as_the_separate_steps():
    """Random pairs: certified and uncertified points, inside and outside the cylinder for
    every reason; the fused pass keeps, counts and orders them as the separate steps."""
    calib = make_calibration()
    x, y, column = random_observations(calib, 40000, seed=5)
    ok = certified(x, y, column, calib)
    points, valid = triangulate(x, y, column, calib)
    params = CloudParams(radius_mm=150.0, z_min_mm=-50.0, z_max_mm=150.0, drop_without_normal=False)
    inside, stats = working_volume_mask(points, calib.turntable, params.radius_mm, params.z_min_mm, params.z_max_mm)
    keep = np.flatnonzero(valid & inside)
    assert (valid & ~ok & inside).sum() > 10 and (ok & inside).sum() > 1000  # both solvers keep points
    assert min(stats["outside_radius"], stats["below"], stats["above"]) > 100
    cloud = build_cloud(x, y, column, np.ones(len(x)), np.arange(len(x), dtype=np.float32), calib, params)
    assert np.array_equal(cloud.grey.astype(int), keep)
    assert np.array_equal(cloud.points, points[keep])  # the same solvers: the same bits
    assert {k: cloud.stats[k] for k in stats} == stats
    assert cloud.stats["not_triangulated"] == int((~valid).sum())
    assert cloud.stats["outside_volume"] == int((valid & ~inside).sum())


# -- normals: the fast paths against the general ones ----------------------------------


def test_normals_do_not_depend_on_the_order_of_the_points(calib, sphere_obs):
    x, y, column = sphere_obs
    points, _ = triangulate(x, y, column, calib)
    normals, source = estimate_normals(points, y, column)  # sorted: adjacent columns
    order = np.random.default_rng(3).permutation(len(x))  # unsorted: looked up
    shuffled, s_source = estimate_normals(points[order], y[order], column[order])
    assert np.array_equal(s_source, source[order])
    assert np.allclose(shuffled, normals[order], atol=1e-6)


def test_closed_form_eigenvectors_match_eigh():
    from pipeline.sym3 import smallest_eigen, upper_triangle

    rng = np.random.default_rng(7)
    A = rng.normal(size=(2000, 3, 3))
    A = A @ A.transpose(0, 2, 1)
    A[:500, 2] *= 1e-3  # flat neighbourhoods (the usual case)
    A[:500, :, 2] *= 1e-3
    l0, l1, v = smallest_eigen(*upper_triangle(A))
    w, vec = np.linalg.eigh(A)
    assert np.allclose(l0, w[:, 0], atol=1e-9 * w[:, 2].max()) and np.allclose(l1, w[:, 1], rtol=1e-9, atol=1e-9)
    sep = w[:, 1] > 4 * np.maximum(w[:, 0], 0)
    cos = np.abs(np.einsum("ij,ij->i", v, vec[:, :, 0]))[sep]
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 1e-5


def test_build_cloud_without_turntable_keeps_every_valid_point(sphere_obs):
    calib = make_calibration(turntable=False)
    x, y, column = sphere_obs
    cloud = build_cloud(x, y, column, np.ones(len(x)), np.arange(len(x), dtype=np.float32), calib)
    points, valid = triangulate(x, y, column, calib)
    assert "no turntable" in cloud.stats["volume"]
    assert cloud.stats["outside_volume"] == 0 and cloud.stats["not_triangulated"] == int((~valid).sum())
    keep = cloud.grey.astype(int)
    assert np.array_equal(points[keep], cloud.points)
    assert len(keep) == valid.sum() - cloud.stats["no_normal"]
