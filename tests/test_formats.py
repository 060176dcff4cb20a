"""The export formats, each read back by a reader that is not ours: numpy's loadtxt (XYZ),
trimesh (OBJ, PLY), numpy-stl (STL), ezdxf and assimp (DXF), gmsh's OpenCASCADE (IGES),
assimp (3DS). Counts and coordinates are compared with the tolerance of what was written:
6 decimals in text (5e-7 mm), float32 in binary STL and 3DS.
"""

from __future__ import annotations

import re

import ezdxf
import numpy as np
import pytest
import trimesh
from stl import mesh as stl_mesh
from support import TEXT_TOL, assert_same_triangles, assimp_mesh, f32_tol, gmsh_points

from pipeline.formats import text
from pipeline.formats.dxf import write_dxf
from pipeline.formats.iges import write_iges
from pipeline.formats.obj import write_obj
from pipeline.formats.ply import write_ply
from pipeline.formats.stl import write_stl
from pipeline.formats.tds import LIMIT, morton_order, split_faces, write_3ds
from pipeline.formats.xyz import write_xyz

# -- fixtures and independent-reader helpers --------------------------------------------------


def cloud(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n points near a 80 mm sphere off the origin, with sub-micrometre detail, and unit normals."""
    rng = np.random.default_rng(seed)
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    points = normals * 80.0 + [120.0, -35.5, 60.25] + rng.uniform(-1e-3, 1e-3, (n, 3))
    return points, normals


def sphere_mesh(subdivisions: int, shuffle: bool = False, seed: int = 0) -> trimesh.Trimesh:
    """An icosphere (radius 70 mm, centred off the origin); ``shuffle`` scrambles vertex and face order."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=70.0)
    v, f = m.vertices + [10.0, -20.0, 95.0], m.faces
    if shuffle:
        rng = np.random.default_rng(seed)
        perm = rng.permutation(len(v))
        inverse = np.argsort(perm)
        v, f = v[perm], inverse[f][rng.permutation(len(f))]
    return trimesh.Trimesh(v, f, process=False)


def grid_mesh(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A wavy n × n height field (0.5 mm spacing), 2 (n - 1)² triangles, vertices and faces in
    random order."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(n) * 0.5, np.arange(n) * 0.5)
    vertices = np.column_stack([x.ravel(), y.ravel(), 5.0 * np.sin(x.ravel() / 9.0) * np.cos(y.ravel() / 7.0)])
    corner = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)).ravel()
    faces = np.concatenate(
        [np.column_stack([corner, corner + 1, corner + n + 1]), np.column_stack([corner, corner + n + 1, corner + n])]
    )
    perm = rng.permutation(len(vertices))
    return vertices[perm], np.argsort(perm)[faces][rng.permutation(len(faces))]


# -- numbers as text ----------------------------------------------------------------------------


def test_fixed_matches_python_formatting():
    rng = np.random.default_rng(5)
    values = np.concatenate(
        [
            rng.normal(size=20_000) * 150.0,
            rng.normal(size=2_000) * 1e-4,
            [0.0, -0.0, -4e-7, -6e-7, 0.9999996, 123456.5, -1.0, 9.9999999, -99.9999996, 1e9 + 0.25],
        ]
    )
    got = text.squeeze(text.join(len(values), [text.fixed(values, 6), b"\n"])).decode().split("\n")[:-1]
    want = [f"{v:.6f}".replace("-0.000000", "0.000000") for v in values]
    assert got == want
    assert text.squeeze(text.join(4, [text.integers(np.array([0, -12, 345, 10**9])), b";"])) == b"0;-12;345;1000000000;"
    with pytest.raises(ValueError, match="non-finite"):
        text.fixed(np.array([1.0, np.nan]), 6)


def test_justified_fields():
    block = text.join(3, [b"116,", text.integers(np.array([1, 22, 333])), b";"])
    assert text.left_justify(block, 9).tobytes() == b"116,1;   116,22;  116,333; "
    assert text.right_justify(text.integers(np.array([7, 4321])), 6).tobytes() == b"     7  4321"
    with pytest.raises(ValueError):
        text.left_justify(block, 6)
    with pytest.raises(ValueError):
        text.right_justify(text.integers(np.array([123456])), 5)


# -- one format at a time -------------------------------------------------------------------------


@pytest.mark.parametrize("with_normals", [True, False])
def test_xyz_reads_back_with_loadtxt(tmp_path, with_normals):
    points, normals = cloud(5_000)
    path = write_xyz(tmp_path / "c.xyz", points, normals if with_normals else None)
    data = np.loadtxt(path)
    assert data.shape == (5_000, 6 if with_normals else 3)
    assert np.abs(data[:, :3] - points).max() <= TEXT_TOL
    if with_normals:
        assert np.abs(data[:, 3:] - normals).max() <= TEXT_TOL
    assert [p.name for p in tmp_path.iterdir()] == ["c.xyz"]


def test_obj_reads_back_with_trimesh(tmp_path):
    m = sphere_mesh(4)
    normals = np.asarray(m.vertex_normals)
    path = write_obj(tmp_path / "m.obj", m.vertices, m.faces, normals, comments=["test mesh"])
    read = trimesh.load(path, process=False)
    assert len(read.vertices) == len(m.vertices) and len(read.faces) == len(m.faces)
    assert np.abs(read.vertices - m.vertices).max() <= TEXT_TOL
    assert np.array_equal(read.faces, m.faces)
    assert np.abs(read.vertex_normals - normals).max() <= 2e-6  # trimesh renormalises 6-decimal normals
    assert path.read_text().startswith("# test mesh\n")


def test_obj_computes_vertex_normals_when_none_are_given(tmp_path):
    m = sphere_mesh(3)
    read = trimesh.load(write_obj(tmp_path / "m.obj", m.vertices, m.faces), process=False)
    radial = (m.vertices - [10.0, -20.0, 95.0]) / 70.0
    assert np.einsum("ij,ij->i", read.vertex_normals, radial).min() > 0.995  # outward, as on a sphere


@pytest.mark.parametrize("ascii", [False, True])
def test_stl_reads_back_with_numpy_stl(tmp_path, ascii):
    m = sphere_mesh(4, shuffle=True)
    path = write_stl(tmp_path / "m.stl", m.vertices, m.faces, ascii=ascii, name="bust")
    read = stl_mesh.Mesh.from_file(str(path))
    want = m.vertices[m.faces]
    assert read.vectors.shape == want.shape
    tol = f32_tol(want) + (TEXT_TOL if ascii else 0.0)  # numpy-stl parses ASCII into float32 too
    assert np.abs(read.vectors - want).max() <= tol
    assert (
        np.abs(read.normals / np.linalg.norm(read.normals, axis=1, keepdims=True) - m.face_normals).max() < 1e-5
    )  # facet normals by the right-hand rule
    assert path.read_bytes()[:5] == (b"solid" if ascii else b"p3d b")


def test_dxf_reads_back_with_ezdxf_and_assimp(tmp_path):
    points, _ = cloud(20_000)
    m = sphere_mesh(4, shuffle=True)
    path = write_dxf(tmp_path / "both.dxf", points=points, vertices=m.vertices, faces=m.faces)
    doc = ezdxf.readfile(path)
    assert doc.dxfversion == "AC1009" and not doc.audit().has_errors
    msp = doc.modelspace()
    read_points = np.array([e.dxf.location for e in msp.query("POINT")])
    assert read_points.shape == points.shape and np.abs(read_points - points).max() <= TEXT_TOL
    assert {e.dxf.layer for e in msp.query("POINT")} == {"CLOUD"}
    corners = np.array([[e.dxf.vtx0, e.dxf.vtx1, e.dxf.vtx2, e.dxf.vtx3] for e in msp.query("3DFACE")])
    assert corners.shape == (len(m.faces), 4, 3)
    assert np.array_equal(corners[:, 3], corners[:, 2])  # a triangle repeats its third corner
    assert np.abs(corners[:, :3] - m.vertices[m.faces]).max() <= TEXT_TOL
    # A second reader, for the mesh: assimp (it ignores points).
    mesh_only = write_dxf(tmp_path / "mesh.dxf", vertices=m.vertices, faces=m.faces)
    v, f, _ = assimp_mesh(mesh_only, tmp_path)
    assert_same_triangles(m.vertices, m.faces, v, f, TEXT_TOL + f32_tol(m.vertices))


def test_iges_points_read_back_with_opencascade(tmp_path):
    points, _ = cloud(30_000, seed=2)  # 60,000 directory records: six-digit sequence numbers
    path = write_iges(tmp_path / "c.igs", points, name="bust")
    read = gmsh_points(path)
    assert read.shape == points.shape
    assert np.abs(read - points).max() <= TEXT_TOL
    lines = path.read_bytes().split(b"\n")[:-1]
    assert {len(line) for line in lines} == {80}
    letters = bytes(line[72] for line in lines)
    assert re.fullmatch(rb"S+G+D{60000}P{30000}T", letters)
    assert lines[-1].startswith(b"S      1G      3D  60000P  30000")


def test_iges_refuses_what_it_cannot_hold(tmp_path):
    with pytest.raises(ValueError, match="64 columns"):
        write_iges(tmp_path / "far.igs", np.array([[-5e10, -5e10, -5e10]]))
    assert not any(tmp_path.iterdir())


def test_3ds_splits_at_the_format_limit_and_keeps_every_face(tmp_path):
    vertices, faces = grid_mesh(270)  # 72,900 vertices, 143,642 faces, in random order
    assert len(vertices) > LIMIT and len(faces) > LIMIT
    path = write_3ds(tmp_path / "m.3ds", vertices, faces)
    v, f, info = assimp_mesh(path, tmp_path)
    assert_same_triangles(vertices, faces, v, f, f32_tol(vertices))
    meshes = [tuple(map(int, x)) for x in re.findall(r"\[(\d+) / \d+ / (\d+) \|", info)]
    assert len(meshes) >= 3 and sum(n_faces for _, n_faces in meshes) == len(faces)
    assert max(max(pair) for pair in meshes) <= LIMIT
    # The Morton order keeps neighbours together: objects come near the face limit, and the
    # vertices shared between objects are few.
    assert len(meshes) <= len(faces) // LIMIT + 2
    assert sum(n_vertices for n_vertices, _ in meshes) < 1.1 * len(vertices)


def test_split_runs_respect_both_limits():
    m = sphere_mesh(4, shuffle=True)
    faces = np.asarray(m.faces)
    for limit in (500, 1500):  # vertices bind first at 500 (random order), faces at 1500 (sorted)
        ordered = faces[morton_order(m.vertices, faces)] if limit == 1500 else faces
        runs = split_faces(ordered, limit)
        assert runs[0][0] == 0 and runs[-1][1] == len(faces)
        assert all(b == c for (_, b), (c, _) in zip(runs, runs[1:]))
        for a, b in runs:
            assert b - a <= limit and np.unique(ordered[a:b]).size <= limit
            if b < len(faces):  # as long as the limits allow: one more face would break one
                assert b - a == limit or np.unique(ordered[a : b + 1]).size > limit
        assert max(b - a for a, b in runs) == limit if limit == 1500 else len(runs) > len(faces) // 500


def test_3ds_with_a_small_object_limit(tmp_path):
    m = sphere_mesh(3)
    path = write_3ds(tmp_path / "m.3ds", m.vertices, m.faces, limit=100)
    v, f, info = assimp_mesh(path, tmp_path)
    assert_same_triangles(m.vertices, m.faces, v, f, f32_tol(m.vertices))
    assert len(re.findall(r"\[\d+ / \d+ / \d+ \|", info)) >= len(m.faces) // 100


@pytest.mark.parametrize(
    "writer",
    [
        lambda p: write_xyz(p, np.array([[0.0, np.nan, 1.0]])),
        lambda p: write_obj(p, np.zeros((3, 3)), np.array([[0, 1, 3]])),
        lambda p: write_stl(p, np.zeros((3, 3)), np.array([[0, 1]])),
        lambda p: write_3ds(p, np.zeros((3, 3)), np.zeros((0, 3), dtype=int)),
        lambda p: write_dxf(p),
    ],
)
def test_bad_arrays_are_refused_before_anything_is_written(tmp_path, writer):
    with pytest.raises(ValueError, match=re.escape(str(tmp_path / "out"))):
        writer(tmp_path / "out")
    assert not any(tmp_path.iterdir())


# -- big-ish: no truncation -------------------------------------------------------------------------


def test_200k_points_and_100k_faces_export_whole(tmp_path):
    points, normals = cloud(200_000, seed=3)
    rng = np.random.default_rng(4)
    grid = sphere_mesh(6)  # 40,962 vertices, 81,920 faces …
    extra = sphere_mesh(5)  # … + 20,480 = 102,400 faces, vertices scrambled, faces shuffled
    vertices = np.concatenate([grid.vertices, extra.vertices + [300.0, 0.0, 0.0]])
    faces = np.concatenate([grid.faces, extra.faces + len(grid.vertices)])
    perm = rng.permutation(len(vertices))
    vertices, faces = vertices[perm], np.argsort(perm)[faces][rng.permutation(len(faces))]

    data = np.loadtxt(write_xyz(tmp_path / "c.xyz", points, normals))
    assert data.shape == (200_000, 6) and np.abs(data[:, :3] - points).max() <= TEXT_TOL

    read = trimesh.load(write_ply(tmp_path / "c.ply", points, normals), process=False)
    assert np.array_equal(np.asarray(read.vertices), points)

    read = stl_mesh.Mesh.from_file(str(write_stl(tmp_path / "m.stl", vertices, faces)))
    assert len(read.vectors) == len(faces)
    assert np.abs(read.vectors - vertices[faces]).max() <= f32_tol(vertices)

    read = trimesh.load(write_obj(tmp_path / "m.obj", vertices, faces), process=False)
    assert np.abs(read.vertices - vertices).max() <= TEXT_TOL and np.array_equal(read.faces, faces)

    v, f, _ = assimp_mesh(write_3ds(tmp_path / "m.3ds", vertices, faces), tmp_path)
    assert_same_triangles(vertices, faces, v, f, f32_tol(vertices))

    v, f, _ = assimp_mesh(write_dxf(tmp_path / "m.dxf", vertices=vertices, faces=faces), tmp_path)
    assert_same_triangles(vertices, faces, v, f, TEXT_TOL + f32_tol(vertices))

    # 200,000 POINT entities: too many for ezdxf in a unit test (about 10 s); the records are
    # counted here and read back in bench/export.py.
    body = write_dxf(tmp_path / "c.dxf", points=points).read_bytes()
    assert body.count(b"\nPOINT\n") == 200_000 and body.endswith(b"  0\nEOF\n")
    # IGES likewise (OpenCASCADE needs about 35 s): 400,000 directory and 200,000 parameter
    # records, the last ones numbered in full.
    lines = write_iges(tmp_path / "c.igs", points).read_bytes().split(b"\n")[:-1]
    assert {len(line) for line in lines} == {80}
    assert lines[-1].startswith(b"S      1G      3D 400000P 200000")
    assert lines[-2].endswith(b" 399999P 200000")  # the last point's record points at its entry
    assert lines[-2].split(b",")[1:4] == [b"%.6f" % v for v in points[-1]]
