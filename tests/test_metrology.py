"""p3d verify (VDI/VDE 2634-2 artefacts) and p3d compare (deviation from a reference), against truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from pipeline.errors import SessionError
from pipeline.metrology.artefact import BallBarArtefact, PlaneArtefact, SphereArtefact, parse_artefact
from pipeline.metrology.compare import MeshDistance, compare_points, transform
from pipeline.metrology.fit import fit_plane, fit_sphere
from pipeline.metrology.params import CompareParams, VerifyParams
from pipeline.metrology.segment import find_plane, find_sphere, local_noise
from pipeline.metrology.verify import verify_view
from pipeline.register.rigid import rigid, rotation_from_vector


def sphere_points(centre, radius, n, sigma, rng, cap_deg=75.0, toward=(0, 0, -1)):
    """Points on the cap of a sphere facing ``toward`` (half-angle cap_deg), radial noise sigma (mm)."""
    d = rng.normal(size=(n * 4, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d @ np.asarray(toward, float) > np.cos(np.radians(cap_deg))][:n]
    return np.asarray(centre) + d * (radius + rng.normal(scale=sigma, size=(len(d), 1)))


def plane_points(n, size, sigma, rng):
    uv = rng.uniform(-0.5, 0.5, size=(n, 2)) * size
    return np.column_stack([uv, rng.normal(scale=sigma, size=n)])


# -- fits and segmentation ----------------------------------------------------------------------


def test_sphere_fit_recovers_centre_and_radius_of_a_noisy_cap():
    rng = np.random.default_rng(1)
    p = sphere_points([3.0, -2.0, 500.0], 12.5, 20000, 0.01, rng, cap_deg=60)
    s = fit_sphere(p)
    assert np.linalg.norm(s.centre - [3.0, -2.0, 500.0]) < 2e-3
    assert abs(s.radius - 12.5) < 2e-3


def test_plane_fit_normal_and_flatness():
    rng = np.random.default_rng(2)
    p = plane_points(10000, [150, 40], 0.01, rng)
    R = rotation_from_vector(np.array([0.3, -0.2, 0.1]))
    q = p @ R.T + [10, 20, 480]
    pl = fit_plane(q)
    assert abs(abs(pl.normal @ R[:, 2]) - 1) < 1e-7
    assert np.std(pl.residuals(q)) == pytest.approx(0.01, rel=0.05)


def test_local_noise_follows_the_noise_not_the_curvature():
    rng = np.random.default_rng(3)
    for sigma in (0.005, 0.02):
        p = sphere_points([0, 0, 0], 12.5, 30000, sigma, rng)
        assert local_noise(p) == pytest.approx(sigma, rel=0.25)


def test_segmentation_separates_sphere_from_post_and_table():
    rng = np.random.default_rng(4)
    ball = sphere_points([0, 0, 500], 12.5, 15000, 0.01, rng, toward=(0, 0, -1))
    # A post (cylinder r = 3 mm) below the sphere and a plane behind it: background.
    t = rng.uniform(0, 2 * np.pi, 3000)
    post = np.column_stack([3 * np.cos(t), 12 + rng.uniform(0, 40, 3000), 500 - 3 * np.abs(np.sin(t))])
    wall = np.column_stack([rng.uniform(-60, 60, 8000), rng.uniform(-40, 40, 8000), np.full(8000, 530.0)])
    wall = wall[np.linalg.norm(wall[:, :2], axis=1) > 14]
    cloud = np.concatenate([ball, post, wall])
    seg = find_sphere(cloud, 12.5)
    got = set(seg.indices.tolist())
    on_ball = set(range(len(ball)))
    assert len(got & on_ball) > 0.999 * len(ball)
    assert len(got - on_ball) < 0.002 * len(ball)  # only post points touching the sphere
    assert seg.sigma_fit_um == pytest.approx(10, rel=0.1)
    # The band follows the data's noise: ten times the robust sigma.
    assert seg.band_um == pytest.approx(10 * seg.sigma_fit_um)


def test_plane_segmentation_ignores_the_post_behind():
    rng = np.random.default_rng(5)
    plate = plane_points(20000, [150, 40], 0.008, rng) + [0, 0, 500]
    t = rng.uniform(0, 2 * np.pi, 4000)
    post = np.column_stack([3 * np.cos(t), rng.uniform(20, 80, 4000), 506 + 3 * np.sin(t)])
    seg = find_plane(np.concatenate([plate, post]))
    assert set(seg.indices.tolist()) == set(range(len(plate)))


# -- the quantities ------------------------------------------------------------------------------


def test_verify_sphere_size_form_and_exclusion_count():
    rng = np.random.default_rng(6)
    true_d = 25.008  # 8 µm larger than calibrated
    p = sphere_points([0, 0, 500], true_d / 2, 20000, 0.01, rng)
    rec, feats = verify_view(p, SphereArtefact(type="sphere", diameter_mm=25.0), VerifyParams())
    assert rec["PS"]["value_um"] == pytest.approx(8.0, abs=1.5)
    assert rec["PS"]["pass"]
    n = rec["sphere"]["points"] + rec["sphere"]["excluded"]
    assert rec["sphere"]["excluded"] == int(np.floor(0.003 * n))
    r = feats[0].residuals * 1e3
    assert rec["PF"]["value_um"] == pytest.approx(r.max() - r.min(), abs=1e-3)
    # Gaussian σ = 10 µm over 99.7 % of the points: a range of about 6σ.
    assert 45 < rec["PF"]["value_um"] < 70


def test_verify_ball_bar_spacing_error():
    rng = np.random.default_rng(7)
    a, b = np.array([-50.0, 10.0, 500.0]), np.array([60.0, -20.0, 520.0])
    dist = float(np.linalg.norm(b - a))
    cloud = np.concatenate([sphere_points(a, 12.5, 8000, 0.01, rng), sphere_points(b, 10.0, 8000, 0.01, rng)])
    art = BallBarArtefact(type="ball_bar", diameters_mm=(25.0, 20.0), centre_distance_mm=dist - 0.015)
    rec, _ = verify_view(cloud, art, VerifyParams())
    assert rec["SD"]["value_um"] == pytest.approx(15.0, abs=2.0)
    assert rec["SD"]["pass"] and rec["spheres"][0]["diameter_mm"] == pytest.approx(25.0, abs=0.003)
    assert rec["spheres"][1]["diameter_mm"] == pytest.approx(20.0, abs=0.003)


def test_verify_plane_flatness_fails_a_bowed_plate():
    rng = np.random.default_rng(8)
    p = plane_points(20000, [150, 40], 0.004, rng)
    p[:, 2] += 0.1 * (p[:, 0] / 75) ** 2  # 100 µm bow over the length
    rec, _ = verify_view(p + [0, 0, 500], PlaneArtefact(type="plane", length_mm=150, width_mm=40), VerifyParams())
    assert 95 < rec["F"]["value_um"] < 130
    assert not rec["F"]["pass"] and not rec["pass"]


def test_artefact_manifest_errors_name_file_and_key(tmp_path):
    path = tmp_path / "session.json"
    with pytest.raises(SessionError, match=r"session.json \[artefact.type\]: unknown artefact type 'cube'"):
        parse_artefact({"type": "cube"}, path)
    with pytest.raises(SessionError, match=r"\[artefact.diameter_mm\]: missing required key"):
        parse_artefact({"type": "sphere"}, path)
    with pytest.raises(SessionError, match=r"\[artefact\]: names no artefact"):
        parse_artefact(None, path)
    assert parse_artefact({"type": "plane", "length_mm": 150, "width_mm": 40, "serial": "x"}, path).length_mm == 150


# -- the virtual rig end to end ----------------------------------------------------------------


@pytest.fixture(scope="module")
def sphere_session(tmp_path_factory) -> Path:
    from capture.sim.artefacts import ArtefactPose, capture_artefact_session
    from capture.sim.params import SimRigParams

    path = tmp_path_factory.mktemp("artefact") / "sphere"
    pose = ArtefactPose("sphere", (0.0, 0.0, 80.0), sizes={"diameter_mm": 25.0}, name="sphere")
    return capture_artefact_session(path, pose, SimRigParams(camera_width=512, camera_height=384, supersample=2))


def test_p3d_verify_on_a_rendered_sphere(sphere_session):
    from capture.sim.truth import load_truth, truth_dir
    from pipeline.cli import app
    from pipeline.geometry import object_from_camera

    result = CliRunner().invoke(app, ["verify", str(sphere_session)])
    assert result.exit_code in (0, 1), result.output
    out = json.loads((sphere_session / "work" / "verify" / "verify.json").read_text())
    view = out["views"][0]
    assert (sphere_session / "work" / "verify" / view["maps"][0]).is_file()
    cal = load_truth(sphere_session).calibration
    T = object_from_camera(cal.turntable.origin_array, cal.turntable.axis_array, 0.0)
    centre = T[:3, :3] @ np.asarray(view["sphere"]["centre_mm"]) + T[:3, 3]
    true = json.loads((truth_dir(sphere_session) / "artefact.json").read_text())["centres_mm"][0]
    assert np.linalg.norm(centre - true) < 0.1  # 512 × 384: ~1000 points, noise ~ 40 µm each
    assert abs(view["PS"]["value_um"]) < 100
    # The post below the sphere was seen and set aside, not fitted.
    assert view["sphere"]["background_near"] > 0
    assert (view["PF"]["pass"] and view["PS"]["pass"]) == (result.exit_code == 0)
    # The report shows the quantities and the residual map.
    from pipeline.report_html.page import build_report

    page = build_report(sphere_session).html
    assert 'id="metrology"' in page and "Acceptance test: sphere" in page and 'alt="residuals of view 000' in page


def test_p3d_verify_unknown_artefact_writes_nothing(sphere_session, tmp_path):
    import shutil

    from pipeline.cli import app

    s = tmp_path / "s"
    shutil.copytree(sphere_session, s, ignore=shutil.ignore_patterns("work"))
    manifest = json.loads((s / "session.json").read_text())
    manifest["artefact"] = {"type": "tetrahedron", "edge_mm": 30}
    (s / "session.json").write_text(json.dumps(manifest))
    result = CliRunner().invoke(app, ["verify", str(s)])
    assert result.exit_code == 2
    assert "session.json [artefact.type]: unknown artefact type 'tetrahedron'" in result.output
    assert not (s / "work").exists()


# -- compare -------------------------------------------------------------------------------------


def test_mesh_distance_is_exact_on_a_coarse_cad_mesh():
    box = trimesh.creation.box(extents=(100, 60, 40))  # 12 triangles, like a CAD STL
    rng = np.random.default_rng(9)
    p = rng.uniform(-45, 45, size=(5000, 3)) * [1, 0.5, 0.3]
    p[:, 2] = 20 + rng.normal(scale=0.05, size=5000)  # near the top face
    _, n, s = MeshDistance(box.vertices, box.faces).closest(p)
    assert np.allclose(s, p[:, 2] - 20, atol=1e-9)
    assert np.allclose(n, [0, 0, 1])


def test_compare_recovers_a_misplaced_scan():
    from capture.sim.bust import make_bust_mesh

    mesh = make_bust_mesh(1.0)
    rng = np.random.default_rng(10)
    pts, face = trimesh.sample.sample_surface(mesh, 30000, seed=1)
    noise = rng.normal(scale=0.01, size=len(pts))
    scan = pts + mesh.face_normals[face] * noise[:, None]
    keep = scan[:, 0] > -20  # a partial scan: the front and sides
    scan, noise = scan[keep], noise[keep]
    T = rigid(rotation_from_vector(np.radians([0.4, -0.3, 0.5])), np.array([0.4, -0.3, 0.2]))
    moved = transform(T, scan)
    ref = MeshDistance(mesh.vertices, mesh.faces)
    res = compare_points(moved, ref, np.asarray(mesh.vertices), CompareParams(sample=10_000))
    # Deviations agree with the truth (the noise put in) point by point.
    assert np.median(np.abs(res.deviation_mm - noise)) * 1e3 < 1.0
    assert res.summary["within_tolerance"] > 0.99
    # From far away the features' (principal axes') start is needed, and finds it.
    far = transform(rigid(rotation_from_vector(np.radians([0, 0, 30])), np.array([5.0, 3.0, -4.0])), scan)
    res2 = compare_points(far, ref, np.asarray(mesh.vertices), CompareParams(align="initial+icp", sample=10_000))
    assert np.median(np.abs(res2.deviation_mm - noise)) * 1e3 < 1.0


def test_compare_on_the_virtual_rig_agrees_with_truth(simplified_sample):
    """The fused cloud of the sample session against the true bust: the deviations p3d compare
    reports agree with the benchmark's truth distances (pipeline.metrics.SurfaceDistance)."""
    from capture.sim.truth import load_truth
    from pipeline.formats.ply import read_ply
    from pipeline.metrics import SurfaceDistance

    mesh = load_truth(simplified_sample).mesh()
    pts = read_ply(simplified_sample / "work" / "fuse" / "fused.ply")["points"]
    _, truth_signed = SurfaceDistance(mesh.vertices, mesh.faces)(pts)
    ref = MeshDistance(mesh.vertices, mesh.faces)
    as_is = compare_points(pts, ref, np.asarray(mesh.vertices), CompareParams(align="none"))
    assert np.median(np.abs(as_is.deviation_mm - truth_signed)) * 1e3 < 1.0
    assert abs(as_is.summary["median_um"] - np.median(truth_signed) * 1e3) < 1.0
    # Best-fit alignment from a start 0.3° / 0.3 mm off lands where it lands from the truth's pose.
    params = CompareParams(sample=20_000)  # the alignment needs no more; all points are measured
    fitted = compare_points(pts, ref, np.asarray(mesh.vertices), params)
    T = rigid(rotation_from_vector(np.radians([0.2, -0.1, 0.3])), np.array([0.2, 0.1, -0.2]))
    moved = compare_points(transform(T, pts), ref, np.asarray(mesh.vertices), params)
    assert np.median(np.abs(moved.deviation_mm - fitted.deviation_mm)) * 1e3 < 1.0


@pytest.fixture(scope="module")
def small_reference(tmp_path_factory) -> tuple[Path, Path]:
    """The fused sample and a 2 mm bust STL (mm), and the same in metres."""
    from capture.sim.bust import make_bust_mesh

    folder = tmp_path_factory.mktemp("ref")
    mesh = make_bust_mesh(2.0)
    mm = folder / "bust.stl"
    mesh.export(mm)
    metres = mesh.copy()
    metres.apply_scale(1e-3)
    m = folder / "bust-m.stl"
    metres.export(m)
    return mm, m


def _fused_copy(simplified_sample, tmp_path):
    from tests.conftest import copy_session

    return copy_session(simplified_sample, tmp_path / "s", with_work=True)


def test_p3d_compare_writes_json_maps_and_histogram(simplified_sample, small_reference, tmp_path):
    from pipeline.cli import app

    s = _fused_copy(simplified_sample, tmp_path)
    result = CliRunner().invoke(app, ["compare", str(s), str(small_reference[0])])
    assert result.exit_code == 0, result.output
    out = json.loads((s / "work" / "compare" / "compare.json").read_text())
    assert out["deviation"]["n"] > 10000 and 0.5 < out["deviation"]["within_tolerance"] <= 1.0
    for name in out["pictures"]:
        assert (s / "work" / "compare" / name).stat().st_size > 1000
    # Metres read as metres give the same result.
    result = CliRunner().invoke(app, ["compare", str(s), str(small_reference[1]), "--units", "m"])
    assert result.exit_code == 0, result.output


@pytest.mark.parametrize("case", ["not-a-mesh", "empty", "units", "no-overlap", "unknown-format"])
def test_p3d_compare_bad_reference_names_it_and_writes_nothing(case, simplified_sample, small_reference, tmp_path):
    from pipeline.cli import app
    from pipeline.formats.ply import write_ply

    s = _fused_copy(simplified_sample, tmp_path)
    ref, args = tmp_path / "ref.ply", []
    if case == "not-a-mesh":
        write_ply(ref, np.random.default_rng(0).normal(size=(100, 3)))
        expect = "holds no triangles"
    elif case == "empty":
        ref.write_bytes(b"")
        expect = "is empty"
    elif case == "units":
        ref = small_reference[1]  # in metres, stated (by default) as mm
        expect = "pass --units m"
    elif case == "no-overlap":
        mesh = trimesh.load(small_reference[0])
        mesh.apply_translation([400.0, 0, 0])
        ref = tmp_path / "far.stl"
        mesh.export(ref)
        expect = "does not overlap the scan"
    else:
        ref = tmp_path / "ref.dwg"
        ref.write_bytes(b"AC1032")
        expect = "unknown reference format"
    result = CliRunner().invoke(app, ["compare", str(s), str(ref), *args])
    assert result.exit_code != 0
    assert str(ref) in result.output and expect in result.output, result.output
    assert not (s / "work" / "compare").exists()


def test_step_reference_through_gmsh(tmp_path):
    """A STEP solid (a 40 × 30 × 20 mm box written by gmsh's OpenCASCADE) read as triangles, in mm or in."""
    import gmsh

    from pipeline.metrology.reference import read_reference

    path = tmp_path / "box.step"
    gmsh.initialize(["-noenv"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.occ.addBox(0, 0, 0, 40, 30, 20)
        gmsh.model.occ.synchronize()
        gmsh.write(str(path))
    finally:
        gmsh.finalize()
    ref = read_reference(path)
    assert len(ref.faces) >= 12
    assert np.allclose(ref.vertices.min(axis=0), 0, atol=1e-6) and np.allclose(ref.vertices.max(axis=0), [40, 30, 20])
    # The top face is at z = 20 exactly: distances of points above it are exact.
    p = np.column_stack([np.random.default_rng(0).uniform(5, 25, (200, 2)), np.full(200, 20.5)])
    assert np.allclose(MeshDistance(ref.vertices, ref.faces).closest(p)[2], 0.5, atol=1e-9)
    inches = read_reference(path, units="in")
    assert np.allclose(inches.vertices.max(axis=0), [40 * 25.4, 30 * 25.4, 20 * 25.4])
