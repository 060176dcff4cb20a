"""The textured mesh (``pipeline.texture``, the export's ``texture`` format), against known truth."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.colour.carry import from_ply, unpremultiply
from pipeline.colour.space import delta_e00_linear, srgb8, srgb8_to_linear
from pipeline.texture.atlas import build_atlas
from pipeline.texture.fill import dilate, pull_push
from pipeline.texture.raster import interpolate, texels
from pipeline.texture.sample import bilinear_texture, texture_at


def _sphere(subdivisions: int = 3, radius: float = 50.0):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


# --- atlas and rasterisation ------------------------------------------------------------------
def test_atlas_covers_every_face_once_at_the_texel_asked_for():
    vertices, faces = _sphere(3)  # 1280 faces: one piece
    atlas = build_atlas(vertices, faces, texel_mm=1.0, max_side=4096)
    assert atlas.faces.shape == faces.shape
    assert atlas.uv.min() >= 0 and atlas.uv.max() <= 1
    # Each atlas face is its mesh face (same corners, same order).
    assert np.array_equal(atlas.source[atlas.faces], faces)
    assert atlas.texel_mm == pytest.approx(1.0)
    t = texels(atlas)
    # The charts hold the sphere's area at one texel per mm² (packing aside, not more than it).
    area = 4 * np.pi * 50.0**2
    assert 0.85 * area < np.count_nonzero(t.inside) < 1.05 * area
    # The texels' surface points lie on the sphere (flat faces: within the sagitta).
    points = interpolate(vertices[atlas.source], atlas.faces, t)
    radius = np.linalg.norm(points[t.inside], axis=1)
    assert radius.max() <= 50.0 + 1e-6 and radius.min() > 49.0
    # No two faces claim one texel: the faces' UV areas sum to the charts' covered area.
    uv_px = atlas.uv * [atlas.width, atlas.height]
    tri = uv_px[atlas.faces]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    uv_area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    assert np.count_nonzero(t.inside) == pytest.approx(uv_area, rel=0.02)


def test_atlas_of_many_pieces_and_a_size_bound():
    vertices, faces = _sphere(4)  # 5120 faces: four pieces
    atlas = build_atlas(vertices, faces, texel_mm=0.05, max_side=256)  # would need ~4000 texels a side
    assert max(atlas.width, atlas.height) <= 256
    assert atlas.texel_mm > 0.05  # coarser, as bounded
    assert np.array_equal(atlas.source[atlas.faces], faces)
    assert atlas.uv.min() >= 0 and atlas.uv.max() <= 1


def test_padding_keeps_charts_and_fills_the_rest_from_them():
    image = np.zeros((40, 60, 3), np.float32)
    filled = np.zeros((40, 60), bool)
    image[5:15, 5:20] = [0.2, 0.4, 0.6]
    filled[5:15, 5:20] = True
    image[25:35, 40:55] = [0.8, 0.1, 0.1]
    filled[25:35, 40:55] = True
    grown, mask = dilate(image, filled, 2)
    assert mask.sum() == (14 * 19) + (14 * 19)  # two rings around each
    assert np.allclose(grown[3, 3], [0.2, 0.4, 0.6]) and np.allclose(grown[36, 56], [0.8, 0.1, 0.1])
    out = pull_push(grown, mask)
    assert np.array_equal(out[mask], grown[mask])  # filled texels exactly kept
    assert np.all(np.isfinite(out)) and out.min() >= 0 and out.max() <= 0.8 + 1e-6
    # The empty corner nearest the first chart takes (mostly) its colour.
    assert np.abs(out[0, 0] - [0.2, 0.4, 0.6]).max() < 0.1


def test_bilinear_texture_reads_texel_centres_exactly():
    image = np.zeros((4, 4, 3), np.uint8)
    image[1, 2] = [200, 100, 50]
    lin = bilinear_texture(image, np.array([[2.5 / 4, 1.5 / 4], [2.0 / 4, 1.5 / 4]]))
    assert np.allclose(lin[0], srgb8_to_linear(np.array([200, 100, 50], np.uint8)))
    assert np.allclose(lin[1], lin[0] / 2)  # half-way to the black neighbour


# --- the files, read back by trimesh and pygltflib ---------------------------------------------
def test_textured_obj_and_glb_read_back(tmp_path):
    import pygltflib
    import trimesh

    from pipeline.formats.gltf import write_glb
    from pipeline.formats.obj_textured import encode_png, write_mtl, write_textured_obj

    vertices, faces = _sphere(2)
    atlas = build_atlas(vertices, faces, texel_mm=2.0, max_side=1024)
    v = vertices[atlas.source]
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (atlas.height, atlas.width, 3), dtype=np.uint8)
    write_textured_obj(tmp_path / "m.obj", v, atlas.faces, atlas.uv, n, mtl_name="m.mtl")
    write_mtl(tmp_path / "m.mtl", "m.png")
    (tmp_path / "m.png").write_bytes(encode_png(image, tmp_path / "m.png"))
    write_glb(tmp_path / "m.glb", v, atlas.faces, n, uv=atlas.uv, texture_png=encode_png(image, tmp_path / "m.glb"))

    for name in ("m.obj", "m.glb"):
        mesh = trimesh.load(tmp_path / name, force="mesh", process=False)
        assert len(mesh.faces) == len(faces), name
        assert mesh.visual.kind == "texture", name
        uv = np.asarray(mesh.visual.uv)
        assert uv.min() >= 0 and uv.max() <= 1, name
        # trimesh keeps OBJ's convention (origin at the image's lower left) for both files.
        tri_uv = uv[np.asarray(mesh.faces)]
        ours = np.column_stack([atlas.uv[:, 0], 1 - atlas.uv[:, 1]])[atlas.faces]
        assert np.abs(np.sort(tri_uv.reshape(-1, 6), axis=0) - np.sort(ours.reshape(-1, 6), axis=0)).max() < 1e-5
    mtl = (tmp_path / "m.mtl").read_text()
    assert "map_Kd m.png" in mtl
    assert (tmp_path / "m.obj").read_text().count("mtllib m.mtl") == 1
    gltf = pygltflib.GLTF2().load(str(tmp_path / "m.glb"))
    blob = gltf.binary_blob()
    view = gltf.bufferViews[gltf.images[0].bufferView]
    png = blob[view.byteOffset : view.byteOffset + view.byteLength]
    back = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)[:, :, ::-1]
    assert np.array_equal(back, image)
    assert gltf.materials[0].pbrMetallicRoughness.baseColorTexture.index == 0
    acc = gltf.accessors[gltf.meshes[0].primitives[0].attributes.TEXCOORD_0]
    bv = gltf.bufferViews[acc.bufferView]
    uv = np.frombuffer(blob[bv.byteOffset : bv.byteOffset + bv.byteLength], "<f4").reshape(-1, 2)
    assert np.allclose(uv, atlas.uv, atol=1e-7)


# --- a small virtual colour session: p3d capture --colour, p3d run ------------------------------
@pytest.fixture(scope="module")
def textured_session(tmp_path_factory):
    root = tmp_path_factory.mktemp("texture") / "t"
    runner = CliRunner()
    res = runner.invoke(
        app, ["capture", str(root), "--rig", "sim", "--colour", "--width", "320", "--views", "2", "--step", "25"]
    )
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["run", str(root), "--to", "export", "--set", 'export.formats=["ply","texture"]'])
    assert res.exit_code == 0, res.output
    return root


def _textured(root):
    import trimesh

    mesh = trimesh.load(root / "exports/t-textured.obj", force="mesh", process=False)
    image = cv2.imread(str(root / "exports/t-textured.png"), cv2.IMREAD_UNCHANGED)[:, :, ::-1]
    uv = np.asarray(mesh.visual.uv)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces), np.column_stack([uv[:, 0], 1 - uv[:, 1]]), image


def test_capture_colour_and_run_write_a_textured_mesh(textured_session):
    import trimesh

    stamp = json.loads((textured_session / "work/export/stage.stamp.json").read_text())
    tex = stamp["metrics"]["texture"]
    # The texel is no coarser than the camera's pixel on the surface.
    assert tex["texel_mm"] <= tex["camera_pixel_mm"] * (1 + 1e-6)
    w, h = tex["texture_size"]
    from pipeline.report_html.sections import texture_note

    assert f"{w} × {h} texels, {tex['texel_mm']:.3f} mm per texel" in texture_note(tex)  # the report says it
    image = cv2.imread(str(textured_session / "exports/t-textured.png"), cv2.IMREAD_UNCHANGED)
    assert image.shape == (h, w, 3)
    obj = trimesh.load(textured_session / "exports/t-textured.obj", force="mesh", process=False)
    glb = trimesh.load(textured_session / "exports/t-textured.glb", force="mesh", process=False)
    assert len(obj.vertices) == len(glb.vertices) and len(obj.faces) == len(glb.faces)
    for m in (obj, glb):
        assert m.visual.kind == "texture"
        assert np.asarray(m.visual.uv).min() >= 0 and np.asarray(m.visual.uv).max() <= 1
    # glTF is in metres (trimesh applies the node's translation that puts the box centre back).
    assert np.allclose(np.asarray(glb.vertices), np.asarray(obj.vertices) * 1e-3, atol=1e-7)
    mesh_ply = textured_session / "work/mesh/mesh.ply"
    from pipeline.formats.ply import read_ply

    assert len(obj.faces) == len(read_ply(mesh_ply)["faces"])


def test_texture_agrees_with_the_points_and_the_truth(textured_session):
    """The texture read where the fused points lie matches their colours, and the true albedo."""
    from capture.sim import load_truth
    from capture.sim.objects import make_object
    from pipeline.formats.ply import read_ply
    from pipeline.fuse.poses import load_poses
    from pipeline.geometry import object_from_camera
    from pipeline.session import Session

    vertices, faces, uv, image = _textured(textured_session)
    fused = read_ply(textured_session / "work/fuse/fused.ply")
    albedo, weight = unpremultiply(from_ply(fused))
    ok = weight > 0
    colour, hit = texture_at(fused["points"][ok], fused["normals"][ok], vertices, faces, uv, image, 1.0)
    assert hit.mean() > 0.99
    de = delta_e00_linear(colour[hit], albedo[ok][hit])
    assert np.median(de) < 2.0, np.median(de)
    # Against the paint itself (the registered frame of view 000 → the true object frame).
    truth = load_truth(textured_session)
    obj = make_object(truth.params)
    tt = truth.calibration.turntable
    sess = Session(textured_session)
    M0 = load_poses(sess.stage_dir("register") / "poses.json", sess.view_indices())[0].matrix
    to_true = object_from_camera(tt.origin_array, tt.axis_array, 0.0) @ np.linalg.inv(M0)
    p = fused["points"][ok][hit] @ to_true[:3, :3].T + to_true[:3, 3]
    de_true = delta_e00_linear(colour[hit], obj.albedo_rgb(p))
    assert np.median(de_true) < 2.5, np.median(de_true)  # 320 px: a few pixels per colour edge
    # Not one flat colour: the texture holds the paint's variation.
    assert srgb8(colour[hit]).std(axis=0).min() > 10


def test_texture_export_bad_input_names_the_file(textured_session, tmp_path):
    import shutil

    s = tmp_path / "t"
    shutil.copytree(textured_session, s)
    (s / "views/001/white-rgb.png").unlink()
    res = CliRunner().invoke(app, ["export", str(s), "--force"])
    assert res.exit_code != 0
    assert "views/001/white-rgb.png" in res.output


def test_texture_mesh_refuses_a_mesh_no_view_sees(textured_session):
    from pipeline.fuse.poses import load_poses
    from pipeline.session import Session
    from pipeline.texture.textured import texture_mesh

    sess = Session(textured_session)
    poses = {v: p.matrix for v, p in load_poses(sess.stage_dir("register") / "poses.json", [0, 1]).items()}
    vertices, faces = _sphere(1)
    far = vertices + [0.0, 0.0, 1e5]  # behind the camera of every view
    with pytest.raises(ValueError, match="no view faces the mesh"):
        texture_mesh(sess, poses, far, faces, far / np.linalg.norm(far, axis=1, keepdims=True), None, 1024)
    with pytest.raises(ValueError, match="no faces"):
        texture_mesh(sess, poses, vertices, faces[:0], vertices, None, 1024)


def test_texture_format_on_a_grey_session(meshed_sample, tmp_path):
    """A grey session: the default formats write no textured mesh; asking for it alone is an error."""
    import shutil

    from pipeline.export.outputs import OUTPUTS, active_outputs
    from pipeline.export.params import ExportParams
    from pipeline.registry import STAGES
    from pipeline.session import Session

    names = STAGES["export"].output_names(ExportParams(), Session(meshed_sample))
    assert not {n for n in names if n.startswith("texture")}
    assert "texture_obj" in active_outputs(ExportParams())
    s = tmp_path / "g"
    shutil.copytree(meshed_sample, s)
    res = CliRunner().invoke(app, ["export", str(s), "-f", "texture"])
    assert res.exit_code != 0
    assert "needs a colour session" in res.output
    assert not any(
        p.name.endswith(tuple(OUTPUTS[o].split("}")[1] for o in ("texture_obj",))) for p in s.glob("exports/*")
    )
