"""Colour: ΔE00, the per-point albedo model, the session contract, carrying colour, and a
small colour session through every stage against the virtual rig's truth."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from capture.session_writer import SessionWriter
from capture.sim.rig import default_rig_calibration
from pipeline.colour.albedo import point_albedo
from pipeline.colour.carry import colour_at, from_ply, ply_properties, premultiply, unpremultiply
from pipeline.colour.images import preflight as colour_preflight
from pipeline.colour.photometry import Photometry, parse_photometry
from pipeline.colour.space import delta_e00, srgb8, srgb8_to_linear
from pipeline.errors import CalibrationError, SessionError
from pipeline.session import Session, SessionManifest


# --- ΔE00: Sharma, Wu & Dalal (2005), Table 1 -------------------------------------------------
@pytest.mark.parametrize(
    "lab1, lab2, expected",
    [
        ((50.0, 2.6772, -79.7751), (50.0, 0.0, -82.7485), 2.0425),
        ((50.0, 3.1571, -77.2803), (50.0, 0.0, -82.7485), 2.8615),
        ((50.0, -1.3802, -84.2814), (50.0, 0.0, -82.7485), 1.0000),
        ((50.0, 2.49, -0.001), (50.0, -2.49, 0.0009), 7.1792),
        ((50.0, 2.5, 0.0), (73.0, 25.0, -18.0), 27.1492),
        ((60.2574, -34.0099, 36.2677), (60.4626, -34.1751, 39.4387), 1.2644),
        ((2.0776, 0.0795, -1.135), (0.9033, -0.0636, -0.5514), 0.9082),
    ],
)
def test_delta_e00_matches_the_published_pairs(lab1, lab2, expected):
    assert delta_e00(np.array([lab1]), np.array([lab2]))[0] == pytest.approx(expected, abs=1e-4)


def test_srgb_round_trip():
    values = np.arange(256, dtype=np.uint8)[:, None].repeat(3, axis=1)
    assert np.array_equal(srgb8(srgb8_to_linear(values)), values)


# --- the albedo model, closed form ------------------------------------------------------------
def _plane_view(albedo_rgb, tilt_deg=25.0, white_dn=200.0, ambient=0.04, size=(160, 120)):
    """A tilted plane 520 mm in front of the rig's camera, rendered by the model albedo.py inverts."""
    cal = default_rig_calibration(size)
    w, h = size
    j, i = np.mgrid[0:h, 0:w].astype(np.float64)
    from pipeline.geometry import undistort_normalized

    xn, yn = undistort_normalized(i.ravel(), j.ravel(), cal.camera.K_array, cal.camera.dist_array)
    rays = np.stack([xn, yn, np.ones_like(xn)], axis=1)
    t = np.deg2rad(tilt_deg)
    normal = np.array([np.sin(t), 0.0, -np.cos(t)])  # faces the camera
    centre = np.array([0.0, 0.0, 520.0])
    s = (centre @ normal) / (rays @ normal)
    pts = rays * s[:, None]
    R, tt = cal.projector_from_camera.R_array, cal.projector_from_camera.t_array
    light = -R.T @ tt - pts
    d = np.linalg.norm(light, axis=1)
    cos_i = light @ normal / d
    vig = 1.0 / (1.0 + xn**2 + yn**2) ** 2
    ref = 500.0
    direct = white_dn * (ref / d) ** 2 * cos_i * vig
    white = direct + ambient * 255 * vig  # grey albedo 1 in the grey images
    black = ambient * 255 * vig
    rgb = (direct + ambient * 255 * vig)[:, None] * np.asarray(albedo_rgb)[None, :]
    phot = Photometry((white_dn,) * 3, ref, "cos4", True)
    return (
        cal,
        phot,
        pts,
        np.repeat(normal[None], len(pts), axis=0),
        rgb.reshape(h, w, 3).astype(np.float32),
        white.reshape(h, w).astype(np.float32),
        black.reshape(h, w).astype(np.float32),
    )


def test_albedo_undoes_distance_incidence_vignetting_and_ambient():
    true = np.array([0.7, 0.35, 0.15])
    cal, phot, pts, normals, rgb, white, black = _plane_view(true)
    # Points between pixel centres: the samples are interpolated.
    inner = (np.abs(pts[:, 0]) < 60) & (np.abs(pts[:, 1]) < 40)
    pc = point_albedo(pts[inner] + 0.01, normals[inner], cal, phot, rgb, 1e9, white.ravel()[inner], black, 1e9)
    assert np.all(pc.weight > 0)
    assert np.allclose(pc.albedo, true, rtol=2e-3)
    # Without the ambient split (no black image) the estimate would be off by the ambient share.
    pc0 = point_albedo(pts[inner], normals[inner], cal, phot, rgb, 1e9, white.ravel()[inner], np.zeros_like(black), 1e9)
    assert not np.allclose(pc0.albedo, true, rtol=2e-2)


def test_clipped_shadowed_and_grazing_samples_are_rejected():
    true = np.array([0.5, 0.5, 0.5])
    cal, phot, pts, normals, rgb, white, black = _plane_view(true)
    sel = (np.abs(pts[:, 0]) < 30) & (np.abs(pts[:, 1]) < 20)
    p, n = pts[sel], normals[sel]
    white_at = white.ravel()[sel]
    full = float(rgb.max()) + 10
    clipped = rgb.copy()
    clipped[..., 0] = full
    pc = point_albedo(p, n, cal, phot, clipped, full, white_at, black, 1e9)
    assert np.all(pc.weight == 0) and pc.rejected["clipped"] == len(p)
    pc = point_albedo(p, n, cal, phot, rgb, 1e9, white_at, white * 0.9, 1e9)  # mostly ambient: a shadow
    assert np.all(pc.weight == 0) and pc.rejected["shadow"] == len(p)
    R, t = cal.projector_from_camera.R_array, cal.projector_from_camera.t_array
    light = -R.T @ t - p
    light /= np.linalg.norm(light, axis=1, keepdims=True)
    across = np.cross(light, [0.0, 1.0, 0.0])
    across /= np.linalg.norm(across, axis=1, keepdims=True)
    across *= -np.sign(np.einsum("nd,nd->n", across, p))[:, None]  # toward the camera
    grazing = np.cos(np.deg2rad(80)) * light + np.sin(np.deg2rad(80)) * across  # lit at 80°
    pc = point_albedo(p, grazing, cal, phot, rgb, 1e9, white_at, black, 1e9)
    assert np.all(pc.weight == 0) and pc.rejected["grazing"] == len(p)
    pc = point_albedo(p, np.zeros_like(n), cal, phot, rgb, 1e9, white_at, black, 1e9)
    assert pc.rejected["no_normal"] == len(p)


def test_photometry_section_is_validated():
    assert parse_photometry(
        {"white_dn": [1, 2, 3], "reference_mm": 500, "vignetting": {"radial": [0.1, 0, 0]}}, Path("c.json")
    ).vignetting == (0.1, 0.0, 0.0)
    for bad, key in [
        ({"white_dn": [1, 2], "reference_mm": 5}, "colour.white_dn"),
        ({"white_dn": [1, 2, -3], "reference_mm": 5}, "colour.white_dn"),
        ({"white_dn": [1, 2, 3]}, "colour.reference_mm"),
        ({"white_dn": [1, 2, 3], "reference_mm": 5, "vignetting": "cos3"}, "colour.vignetting"),
    ]:
        with pytest.raises(CalibrationError) as info:
            parse_photometry(bad, Path("c.json"))
        assert info.value.key == key and "c.json" in str(info.value)


# --- the session contract --------------------------------------------------------------------
def _session(tmp_path: Path, colour: np.ndarray | None, name: str = "s") -> Session:
    cal = default_rig_calibration((64, 48))
    extra = {"manifest_extra": {"colour": {"white": "white-rgb.png"}}} if colour is not None else {}
    writer = SessionWriter(tmp_path / name, cal, "test", **extra).create()
    writer.write_view(0, [np.zeros((48, 64), np.uint8)] * 20, 0.0, colour=colour)
    return Session(tmp_path / name)


def test_colour_session_is_valid_and_grey_sessions_stay_valid(tmp_path):
    grey = _session(tmp_path, None, "grey")
    assert grey.manifest.colour is None and grey.colour_image_path(0) is None
    colour = _session(tmp_path, np.full((48, 64, 3), 100, np.uint16))
    colour.view_manifest(0)
    colour_preflight(colour, [0])  # 16-bit RGB is fine
    assert colour.colour_image_path(0) == colour.view_dir(0) / "white-rgb.png"


def test_missing_or_wrong_colour_image_names_the_file(tmp_path):
    s = _session(tmp_path, np.zeros((48, 64, 3), np.uint8))
    path = s.colour_image_path(0)
    assert path is not None
    cv2.imwrite(str(path), np.zeros((48, 63, 3), np.uint8))
    with pytest.raises(SessionError, match="63×48") as info:
        colour_preflight(s, [0])
    assert str(path) in str(info.value)
    cv2.imwrite(str(path), np.zeros((48, 64), np.uint8))
    with pytest.raises(SessionError, match="expected 8- or 16-bit RGB"):
        colour_preflight(s, [0])
    path.unlink()
    with pytest.raises(SessionError, match="colour image missing") as info:
        Session(s.root).view_manifest(0)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("name", ["00.png", "a/b.png", "white.jpg", ".hidden.png"])
def test_colour_file_name_must_be_a_plain_png(name):
    base = {
        "format": "p3d-session/1",
        "kind": "scan",
        "pattern_set": "gray10-lineshift8",
        "camera": {"width": 64, "height": 48},
        "projector": {"width": 800, "height": 600},
    }
    with pytest.raises(Exception, match="plain .png file name"):
        SessionManifest.model_validate({**base, "colour": {"white": name}})


# --- carrying colour ---------------------------------------------------------------------------
def test_premultiplied_colour_round_trips_through_ply_properties():
    albedo = np.array([[0.2, 0.4, 0.6], [0.9, 0.1, 0.0], [0.5, 0.5, 0.5]], np.float32)
    weight = np.array([1.0, 0.0, 0.25], np.float32)
    props = ply_properties(premultiply(albedo, weight))
    back_albedo, back_weight = unpremultiply(from_ply(props))
    assert np.allclose(back_weight, weight)
    assert np.allclose(back_albedo[[0, 2]], albedo[[0, 2]], atol=1e-6) and np.all(back_albedo[1] == 0)
    assert ply_properties(None) == {} and from_ply({"points": np.zeros((1, 3))}) is None


def test_colour_at_takes_the_weighted_blend_of_the_nearest_samples():
    pts = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    c = premultiply(np.array([[1.0, 0, 0], [0.0, 0, 1]]), np.array([1.0, 1.0]))
    out_albedo, out_w = unpremultiply(colour_at(np.array([[0.0, 0, 0], [0.5, 0, 0]]), pts, c, k=2))
    assert out_albedo[0, 0] > 0.6 and out_albedo[0, 2] < 0.4  # on sample 0: mostly its red
    assert np.allclose(out_albedo[1], [0.5, 0, 0.5])  # midway: the even blend
    uncoloured = premultiply(np.array([[1.0, 0, 0], [0.0, 0, 1]]), np.array([1.0, 0.0]))
    assert np.allclose(unpremultiply(colour_at(np.array([[1.0, 0, 0]]), pts, uncoloured, k=2))[0], [1, 0, 0])


def test_fusion_blends_colour_by_weight():
    from pipeline.fuse.fusion import FusionSettings, fuse_views
    from pipeline.fuse.params import FuseParams
    from pipeline.fuse.weighted import WeightedCloud

    rng = np.random.default_rng(1)
    g = np.stack(np.meshgrid(np.arange(40) * 0.2, np.arange(40) * 0.2), -1).reshape(-1, 2)
    pts = np.column_stack([g, np.zeros(len(g))])
    n = np.tile([0.0, 0.0, 1.0], (len(g), 1))
    a = WeightedCloud(
        pts, n, np.ones(len(g)), None, premultiply(np.tile([0.6, 0.2, 0.2], (len(g), 1)), np.full(len(g), 1.0))
    )
    b = WeightedCloud(
        pts + rng.normal(0, 0.002, pts.shape) * [0, 0, 1],
        n,
        np.ones(len(g)),
        None,
        premultiply(np.tile([0.2, 0.2, 0.6], (len(g), 1)), np.full(len(g), 3.0)),
    )
    result = fuse_views([a, b], FusionSettings.from_params(FuseParams(), 0.2))
    albedo, w = unpremultiply(result.cloud.colour)
    inner = result.fused
    assert inner.sum() > 100
    assert np.allclose(albedo[inner], [0.3, 0.2, 0.5], atol=0.02)  # weights 1 : 3


# --- a small colour session through every stage ----------------------------------------------
@pytest.fixture(scope="module")
def colour_session(tmp_path_factory):
    from capture.sim import SimRigParams, capture_sim_session
    from pipeline.actions import run

    root = tmp_path_factory.mktemp("colour") / "s"
    params = SimRigParams(
        camera_width=320, camera_height=240, views=2, step_deg=25.0, colour=True, mesh_spacing_mm=0.5, supersample=2
    )
    capture_sim_session(root, params)
    run(
        root,
        ["decode", "cloud", "register", "fuse", "simplify", "mesh", "export"],
        sets=['export.formats=["ply","obj","glb"]'],
    )
    return root


def test_colour_session_albedo_matches_the_truth(colour_session):
    from capture.sim import load_truth
    from capture.sim.objects import make_object
    from pipeline.colour.space import delta_e00_linear
    from pipeline.formats.ply import read_ply
    from pipeline.geometry import object_from_camera

    truth = load_truth(colour_session)
    assert truth.views[0] is not None and truth.views[0].albedo_rgb is not None
    obj = make_object(truth.params)
    tt = truth.calibration.turntable
    cloud = read_ply(colour_session / "work/cloud/view-001.ply")
    albedo, weight = unpremultiply(from_ply(cloud))
    ok = weight > 0
    assert ok.mean() > 0.6
    T = object_from_camera(tt.origin_array, tt.axis_array, truth.true_angles_deg[1])
    de = delta_e00_linear(albedo[ok], obj.albedo_rgb(cloud["points"][ok] @ T[:3, :3].T + T[:3, 3]))
    assert np.median(de) < 2.5  # 320 px wide: the colour edges are a few pixels; the bench measures finer


def test_colour_reaches_every_output(colour_session):
    from pipeline.formats.ply import read_ply

    for rel in (
        "work/fuse/fused.ply",
        "work/simplify/simplified.ply",
        "work/mesh/mesh.ply",
        "work/mesh/trimmed.ply",
        "exports/s-cloud.ply",
        "exports/s-mesh.ply",
    ):
        c = from_ply(read_ply(colour_session / rel))
        assert c is not None, rel
        assert (c[:, 3] > 0).mean() > 0.5, rel
    mesh = read_ply(colour_session / "exports/s-mesh.ply")
    rgb = np.column_stack([mesh["red"], mesh["green"], mesh["blue"]])
    assert rgb.std(axis=0).min() > 10  # varied colour, not one grey
    first_v = next(
        line for line in (colour_session / "exports/s-mesh.obj").read_text().splitlines() if line.startswith("v ")
    )
    assert len(first_v.split()) == 7
    import trimesh

    glb = trimesh.load(colour_session / "exports/s-mesh.glb", force="mesh", process=False)
    assert glb.visual.kind == "vertex" and len(glb.visual.vertex_colors) == len(mesh["points"])


def test_grey_sessions_write_no_colour(simplified_sample):
    """A grey-only session's clouds carry no colour property, and its cloud stage reads no more files."""
    from pipeline.formats.ply import read_ply_header
    from pipeline.registry import STAGES

    for rel in ("work/cloud/view-000.ply", "work/fuse/fused.ply", "work/simplify/simplified.ply"):
        header = read_ply_header(simplified_sample / rel)
        names = {p.name for el in header.elements for p in el.properties}
        assert not names & {"red", "albedo_r", "colour_weight"}, rel
    assert STAGES["cloud"].raw_inputs(Session(simplified_sample), 0) == []


# --- the report's viewer shows the colour (headless Chromium, as test_report_browser) ----------
def test_report_viewer_colour_toggle(colour_session, tmp_path_factory):
    from test_report_browser import canvas_picture, chromium_path, open_page, settle

    from pipeline.report_html import ReportOptions, write_report
    from pipeline.report_html.browser import CHROMIUM_ARGS

    path = chromium_path()
    from playwright.sync_api import sync_playwright

    out, _ = write_report(colour_session, options=ReportOptions())

    def saturation(im: np.ndarray) -> float:
        """Mean spread of the channels over the drawn pixels (those unlike the background corner)."""
        drawn = np.abs(im - im[2, 2]).sum(axis=2) > 30
        return float(np.mean((im.max(axis=2) - im.min(axis=2))[drawn]))

    with sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")),
            executable_path=path,
            args=CHROMIUM_ARGS,
            headless=True,
            viewport={"width": 1280, "height": 900},
        )
        page, errors = open_page(context, out.as_uri())
        page.wait_for_function("() => window.p3dViewer && window.p3dViewer.frames > 0", timeout=30_000)
        state = settle(page)
        assert state["mode"] == "surface" and state["available"]["rgb"], state
        clay = canvas_picture(page)
        page.click('button[data-colour="rgb"]')
        state = settle(page)
        assert state["colour"] == "rgb" and page.get_attribute('button[data-colour="rgb"]', "aria-pressed") == "true"
        coloured = canvas_picture(page)
        assert saturation(coloured) > saturation(clay) + 5
        page.click('button[data-mode="points"]')
        page.click('button[data-layer="views"]')
        page.click('button[data-colour="grey"]')
        grey = canvas_picture(page) if settle(page)["colour"] == "grey" else None
        page.click('button[data-colour="rgb"]')
        state = settle(page)
        assert state["colour"] == "rgb" and state["drawn"]["points"] > 0
        assert grey is not None and saturation(canvas_picture(page)) > saturation(grey) + 5
        assert errors == []
        context.close()


def test_compiled_albedo_pass_matches_the_numpy_reference():
    """The kernel against point_albedo_reference on a noisy plane view with clipped, shadowed,
    grazing, normal-less and off-image points mixed in, 8- and 16-bit images."""
    from pipeline.colour.albedo import point_albedo_reference

    rng = np.random.default_rng(3)
    cal, phot, pts, normals, rgb, white, black = _plane_view(np.array([0.6, 0.4, 0.2]))
    h, w = white.shape
    for dtype, full in ((np.uint8, 255.0), (np.uint16, 65535.0)):
        scale = full / 255.0
        img = np.clip(rgb * scale + rng.normal(0, 2, rgb.shape), 0, full).astype(dtype)
        blk = np.clip(black * scale + rng.normal(0, 1, black.shape), 0, full).astype(dtype)
        img[: h // 4, : w // 4] = full  # a clipped corner
        wht = np.clip(white * scale, 1, full).astype(np.float32).ravel().copy()
        n = normals.copy() + rng.normal(0, 0.3, normals.shape)
        n[::17] = 0.0  # no normal
        p = pts + 0.013  # off the pixel centres (the image's border rows lie on its edge)
        p[::23, :2] *= 1.6  # off the image
        wht[::29] = blk.ravel()[::29] + 1.0  # in shadow
        for vig in ("none", "cos4", (0.1, -0.05, 0.01)):
            ph = Photometry(phot.white_dn, phot.reference_mm, vig, True)
            a = point_albedo(p, n, cal, ph, img, full, wht, blk, full)
            b = point_albedo_reference(p, n, cal, ph, img, full, wht, blk, full)
            assert a.rejected == b.rejected and min(a.rejected.values()) > 0
            assert np.array_equal(a.weight > 0, b.weight > 0)
            assert np.allclose(a.albedo, b.albedo, rtol=1e-5, atol=1e-6)
            assert np.allclose(a.weight, b.weight, rtol=1e-5, atol=1e-7)
