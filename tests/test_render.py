"""The render stage: pictures checked against what the camera model and the geometry say.

A sphere in surface mode covers the disc its silhouette cone predicts and is lit as the
lighting model says at its true normals; a cube's wireframe shows its visible edges and
none of its hidden ones; a densely sampled sphere in points mode covers its disc without
holes; the stage writes every declared PNG on a copy of the sample session.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import trimesh
from support import copy_session, restamp
from typer.testing import CliRunner

from pipeline import actions
from pipeline.cli import app
from pipeline.errors import StageError
from pipeline.formats.ply import read_ply, write_ply
from pipeline.mesh.display import decimate_for_display
from pipeline.render.camera import VIEWPOINTS, Camera, framed_camera, viewpoint_rotation
from pipeline.render.outputs import OUTPUTS
from pipeline.render.params import ALL_MODES, ALL_VIEWS, RenderParams
from pipeline.render.points import point_spacing, render_points, splat_radius
from pipeline.render.previews import footprint_mm
from pipeline.render.shading import diffuse, specular
from pipeline.render.surface import CLAY, DisplayMesh, render_surface, vertex_normals
from pipeline.render.wireframe import DisplayWires, render_wireframe


def axis_camera(distance: float, f: float = 500.0, width: int = 400, height: int = 300, view: str = "front") -> Camera:
    """A camera at ``distance`` mm from the origin looking at it from a named viewpoint."""
    R = viewpoint_rotation(*VIEWPOINTS[view])
    return Camera(
        centre=-distance * R[2], R=R, f=f, cx=(width - 1) / 2, cy=(height - 1) / 2, width=width, height=height
    )


def disc_mask(camera: Camera, radius_px: float, grow: float = 0.0) -> np.ndarray:
    j, i = np.mgrid[0 : camera.height, 0 : camera.width]
    return np.hypot(i - camera.cx, j - camera.cy) <= radius_px + grow


def sphere_radius_px(camera: Camera, radius: float, distance: float) -> float:
    """Image radius of a sphere centred on the optical axis: f tan(asin(R / d))."""
    return camera.f * radius / np.sqrt(distance**2 - radius**2)


# -- camera ------------------------------------------------------------------------------


def test_viewpoints_follow_the_object_frame():
    pts = np.array([[50.0, 0, 0], [-50.0, 0, 0], [0, 50.0, 0], [0, -50.0, 0], [0, 0, 50.0], [0, 0, -50.0]])
    front = framed_camera(pts, *VIEWPOINTS["front"], 400, 300)
    uv, z = front.project(pts)
    assert z[0] < z[1]  # +x is nearer: front looks from +x
    assert uv[2, 0] > uv[3, 0]  # the object's left (+y) is on the picture's right
    assert uv[4, 1] < uv[5, 1]  # +z is up
    left = framed_camera(pts, *VIEWPOINTS["left"], 400, 300)
    assert left.project(pts)[1][2] < left.project(pts)[1][3]  # left looks from +y
    top = framed_camera(pts, *VIEWPOINTS["top"], 400, 300)
    uv, z = top.project(pts)
    assert z[4] < z[5] and uv[0, 1] > uv[1, 1]  # from above, the front (+x) at the bottom


def test_framing_fills_the_picture_with_the_margin():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(5000, 3)) * [30.0, 20.0, 60.0] + [5.0, -3.0, 80.0]
    for view in ALL_VIEWS:
        cam = framed_camera(pts, *VIEWPOINTS[view], 640, 480, margin=0.1)
        uv, z = cam.project(pts)
        assert np.all(z > 0)
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        # One axis touches both margins (64 / 48 px from the border, pixel centres at -0.5 + k).
        gaps = np.array([lo[0] + 0.5, 639.5 - hi[0], lo[1] + 0.5, 479.5 - hi[1]])
        assert np.all(gaps >= np.array([64, 64, 48, 48]) - 1e-6)
        assert np.allclose(gaps[:2], 64, atol=1e-6) or np.allclose(gaps[2:], 48, atol=1e-6)
        assert abs(gaps[0] - gaps[1]) < 1e-6 and abs(gaps[2] - gaps[3]) < 1e-6  # centred


# -- surface -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sphere():
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=20.0)
    return DisplayMesh.build(mesh.vertices, mesh.faces)


def test_surface_sphere_covers_the_predicted_disc(sphere):
    distance = 100.0
    cam = axis_camera(distance)
    image, hits = render_surface(sphere, cam)
    r = sphere_radius_px(cam, 20.0, distance)  # 102.1 px
    area = hits.mask.sum()
    assert abs(area / (np.pi * r * r) - 1) < 0.01  # measured +0.02 %
    j, i = np.nonzero(hits.mask)
    assert abs(i.mean() - cam.cx) < 0.2 and abs(j.mean() - cam.cy) < 0.2
    assert not hits.mask[~disc_mask(cam, r, 1.0)].any()
    # Depth: the nearest point of the sphere is at distance - R on the axis.
    assert abs(hits.depth[int(cam.cy), int(cam.cx)] - (distance - 20.0)) < 0.05
    bg = image[~hits.mask]
    assert np.all(bg < 0.3)  # dark background


def test_surface_shading_follows_the_lights_at_the_true_normals(sphere):
    distance = 100.0
    cam = axis_camera(distance)
    image, hits = render_surface(sphere, cam)
    m = hits.mask
    # True normal at each pixel: intersect the pixel's ray with the exact sphere.
    d = cam.ray_directions().reshape(cam.height, cam.width, 3)[m].astype(np.float64)
    o = cam.centre
    b = d @ o
    t = -b - np.sqrt(np.maximum(b * b - (o @ o - 400.0), 0.0))
    n = (o + t[:, None] * d) / 20.0
    n_cam = n @ cam.R.T
    expected = np.clip(CLAY * diffuse(n_cam)[:, None] + specular(n_cam)[:, None], 0, 1)
    err = np.abs(image[m] - expected).max(axis=1)
    inner = disc_mask(cam, sphere_radius_px(cam, 20.0, distance) - 3)[m]  # off the silhouette's facets
    assert np.median(err[inner]) < 0.005 and np.percentile(err[inner], 99) < 0.03
    # The key light comes from the upper left: that half of the disc is the brighter.
    j, i = np.nonzero(m)
    lum = image[m].mean(axis=1)
    upper_left = (i - cam.cx) + (j - cam.cy) < 0
    assert lum[upper_left].mean() > lum[~upper_left].mean() + 0.15
    jb, ib = j[np.argmax(lum)], i[np.argmax(lum)]
    assert ib < cam.cx and jb < cam.cy


def test_inside_of_an_open_mesh_is_drawn_in_its_own_colour():
    # A hemisphere open toward the camera: the viewer looks into it.
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=20.0)
    keep = mesh.triangles_center[:, 0] < 0
    shell = DisplayMesh.build(mesh.vertices, mesh.faces[keep])
    image, hits = render_surface(shell, axis_camera(100.0))
    inside = shell.inside(hits)
    assert inside.mean() > 0.99
    rgb = image[hits.mask]
    assert np.median(rgb[:, 0] - rgb[:, 2]) > 0.1  # warm: red over blue; the outside clay is nearly grey
    # The same hemisphere wound the other way round, normals given: still seen as its inside.
    flipped = DisplayMesh.build(
        mesh.vertices, mesh.faces[keep][:, ::-1], normals=vertex_normals(mesh.vertices, mesh.faces)
    )
    assert flipped.inside(flipped.scene.cast(axis_camera(100.0))).mean() > 0.99


def test_bridged_parts_of_the_surface_are_tinted_blue():
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=20.0)
    support = np.where(mesh.vertices[:, 2] > 0, 5.0, 0.1)  # the upper half far from any sample
    tinted = DisplayMesh.build(mesh.vertices, mesh.faces, bridged=support > 1.0)
    cam = axis_camera(100.0)
    image, hits = render_surface(tinted, cam)
    j = np.mgrid[0 : cam.height, 0 : cam.width][0]
    upper, lower = hits.mask & (j < cam.cy - 8), hits.mask & (j > cam.cy + 8)
    blue = image[..., 2] - image[..., 0]
    assert np.median(blue[upper]) > 0.08 and np.all(blue[lower] < 0.02)  # measured 0.27, -0.007


# -- wireframe ---------------------------------------------------------------------------


def edge_pixels(camera: Camera, a: np.ndarray, b: np.ndarray, step: float = 0.25) -> np.ndarray:
    """(k, 2) int pixel (i, j) along the projected segment a–b."""
    t = np.linspace(0, 1, 400)[:, None]
    uv, _ = camera.project(a + t * (b - a))
    return np.unique(np.rint(uv).astype(int), axis=0)


@pytest.mark.parametrize("view", ["three-quarter", "front"])
def test_cube_wireframe_shows_visible_edges_and_no_hidden_ones(view):
    box = trimesh.creation.box(extents=(40.0, 40.0, 40.0))
    wires = DisplayWires.build(box.vertices, box.faces, 1000)
    cam = framed_camera(np.asarray(box.vertices), *VIEWPOINTS[view], 400, 300, margin=0.15)
    _, cover = render_wireframe(wires, cam)
    # Which faces face the camera; an edge is visible if any of its faces does (convex solid).
    centres = box.triangles_center
    facing = np.einsum("ij,ij->i", box.face_normals, cam.centre - centres) > 1e-6
    edges = {}
    for f, face in enumerate(box.faces):
        for k in range(3):
            e = tuple(sorted((face[k], face[(k + 1) % 3])))
            edges.setdefault(e, []).append(f)
    visible = [e for e, fs in edges.items() if facing[fs].any()]
    hidden = [e for e, fs in edges.items() if not facing[fs].any()]
    assert len(hidden) >= 3
    near_visible = np.zeros(cover.shape, bool)
    for e in visible:
        px = edge_pixels(cam, box.vertices[e[0]], box.vertices[e[1]])
        near_visible[np.clip(px[:, 1], 0, 299), np.clip(px[:, 0], 0, 399)] = True
    drawn = cover > 0.3
    # A line is drawn antialiased: look for it within a pixel of each pixel on the true edge.
    on_visible = cv2.dilate(cover, np.ones((3, 3), np.uint8))[near_visible] > 0.3
    near_visible = cv2.dilate(near_visible.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    hidden_only = np.zeros(cover.shape, bool)
    for e in hidden:
        px = edge_pixels(cam, box.vertices[e[0]], box.vertices[e[1]])
        hidden_only[np.clip(px[:, 1], 0, 299), np.clip(px[:, 0], 0, 399)] = True
    hidden_only &= ~near_visible
    assert hidden_only.sum() > 100  # the hidden edges run through open picture area
    assert drawn[hidden_only].mean() < 0.01  # measured 0
    assert on_visible.mean() > 0.98  # measured 1.0
    assert (cover > 0.3).sum() < 4 * near_visible.sum()  # nothing else is drawn


def test_decimation_for_display_meets_the_budget_and_keeps_the_shape():
    mesh = trimesh.creation.icosphere(subdivisions=6, radius=30.0)  # 81 920 faces
    v, f = decimate_for_display(mesh.vertices, mesh.faces, 5000)
    assert 2500 <= len(f) <= 5000
    r = np.linalg.norm(v, axis=1)
    assert np.all(np.abs(r - 30.0) < 1.5)
    assert f.max() < len(v) and len(np.unique(f)) == len(v)
    _, small = decimate_for_display(mesh.vertices, mesh.faces[:4000], 5000)
    assert np.array_equal(small, mesh.faces[:4000])  # small enough already: drawn as it is


# -- points ------------------------------------------------------------------------------


def fibonacci_sphere(n: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = np.pi * (1 + 5**0.5) * k
    s = np.sqrt(1 - z * z)
    normals = np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)
    return radius * normals, normals


def test_point_spacing_matches_a_known_grid():
    x, y = np.meshgrid(np.arange(300) * 0.5, np.arange(300) * 0.5)
    grid = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    assert abs(point_spacing(grid) - 0.5) < 1e-9  # every point measured
    jitter = grid + np.random.default_rng(0).uniform(-0.05, 0.05, grid.shape) * [1, 1, 0]
    assert abs(point_spacing(jitter, sample=5_000) / 0.5 - 1) < 0.15  # a subset asks


def test_points_of_a_dense_sphere_cover_its_disc_without_holes():
    distance = 100.0
    cam = axis_camera(distance)
    r = sphere_radius_px(cam, 20.0, distance)
    for n in (20_000, 200_000):  # the disc radius follows the density
        p, normals = fibonacci_sphere(n, 20.0)
        radius = splat_radius(point_spacing(p), footprint_mm(cam, p), 1.5)
        image, depth = render_points(p, normals, np.ones(n), cam, radius, 1.0)
        drawn = np.isfinite(depth)
        assert drawn[disc_mask(cam, r - radius - 1)].all()  # no holes
        assert not drawn[~disc_mask(cam, r, radius + 1.5)].any()  # and nothing beyond the splats
        # Only the near half of the sphere is seen: depth at the centre is distance - R.
        assert abs(depth[int(cam.cy), int(cam.cx)] - 80.0) < 0.3
    assert radius == 1
    lum = image.mean(axis=2)
    j, i = np.mgrid[0 : cam.height, 0 : cam.width]
    inner = disc_mask(cam, r - 4)
    ul = inner & ((i - cam.cx) + (j - cam.cy) < 0)
    assert lum[ul].mean() > lum[inner & ~ul].mean() + 0.1  # lit from the upper left


# -- the stage ---------------------------------------------------------------------------

SMALL = ["render.width=240", "render.height=180", "render.tile_width=120"]
#: The mesh stage's quickest method (about 2 s of CPU on the sample; Poisson takes 30 s and more).
QUICK_MESH = ["mesh.method=ball_pivoting", "mesh.self_intersections=false"]


@pytest.fixture(scope="module")
def rendered(simplified_sample, tmp_path_factory):
    dst = copy_session(simplified_sample, tmp_path_factory.mktemp("render") / "s", with_work=True)
    actions.run(dst, ["mesh"], sets=QUICK_MESH)
    results = actions.run(dst, ["render"], sets=SMALL)
    return dst, results


def test_stage_writes_every_declared_picture(rendered):
    session, results = rendered
    assert [r.status for r in results] == ["computed"]
    out = session / "work" / "render"
    pictures = {}
    for name, file in OUTPUTS.items():
        image = cv2.imread(str(out / file), cv2.IMREAD_COLOR)
        assert image is not None, file
        if name == "contact_sheet":
            assert image.shape[1] > 6 * 120 and image.shape[0] > 3 * 90
            continue
        assert image.shape == (180, 240, 3)
        grey = image.astype(float).mean(axis=2)
        assert grey.std() > 15, file  # an object on the background, not a blank
        assert (grey > 90).mean() > 0.03, file  # lit parts
        pictures[name] = grey
    for mode in ALL_MODES:
        for a in ALL_VIEWS:
            for b in ALL_VIEWS:
                if a < b:
                    assert np.abs(pictures[f"{mode}-{a}"] - pictures[f"{mode}-{b}"]).mean() > 3, (mode, a, b)
    assert not list(out.glob("*.tmp-*"))
    stamp = json.loads((out / "stage.stamp.json").read_text())
    assert stamp["metrics"]["points"] == len(read_ply(session / "work" / "fuse" / "fused.ply")["points"])
    assert stamp["metrics"]["faces"] > 0
    assert 0 <= stamp["metrics"]["bridged_share"] < 0.5  # the mesh stage's support, read and used


def test_stage_is_fresh_on_a_second_run_and_follows_its_parameters(rendered, tmp_path):
    session, _ = rendered
    assert [r.status for r in actions.run(session, ["render"], sets=SMALL)] == ["fresh"]
    copy = copy_session(session, tmp_path / "s", with_work=True)
    for f in (copy / "work" / "render").glob("*.png"):
        f.unlink()
    sets = SMALL + ["render.modes=[surface]", "render.views=[front, top]", "render.captions=false"]
    assert [r.status for r in actions.run(copy, ["render"], sets=sets)] == ["computed"]
    written = sorted(p.name for p in (copy / "work" / "render").glob("*.png"))
    assert written == ["contact-sheet.png", "surface-front.png", "surface-top.png"]


def test_a_mesh_without_faces_is_a_clear_error_and_writes_nothing(rendered, tmp_path):
    session, _ = rendered
    copy = copy_session(session, tmp_path / "s", with_work=True)
    render_dir = copy / "work" / "render"
    before = {p.name: p.read_bytes() for p in render_dir.iterdir()}
    mesh = copy / "work" / "mesh" / "mesh.ply"
    write_ply(mesh, read_ply(mesh)["points"])  # vertices only
    restamp(mesh)
    with pytest.raises(StageError, match="no faces"):
        actions.run(copy, ["render"], sets=SMALL + ["render.width=250"], force=True)
    assert {p.name: p.read_bytes() for p in render_dir.iterdir()} == before
    result = CliRunner().invoke(app, ["render", str(copy), "--set", "render.width=250", "--force"])
    assert result.exit_code == StageError.exit_code
    assert "mesh.ply" in result.output and "no faces" in result.output


def test_bad_render_parameters_are_rejected():
    with pytest.raises(ValueError):
        RenderParams(modes=["surface", "surface"])
    with pytest.raises(ValueError):
        RenderParams(views=[])
    with pytest.raises(ValueError):
        RenderParams(modes=["shaded"])
