"""PLY writer and reader: exact round trips, an independent reader (trimesh), bad files."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pipeline.errors import SessionError
from pipeline.formats.ply import PlyError, read_ply, read_ply_header, write_ply


@pytest.fixture()
def mesh_arrays():
    rng = np.random.default_rng(1)
    points = rng.normal(size=(500, 3)) * 50.0 + [1.0e6, -2.5e5, 3.0e3]  # far from the origin
    points += rng.uniform(0, 1e-3, size=points.shape)  # sub-micrometre detail
    normals = rng.normal(size=(500, 3)).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    grey = rng.uniform(0, 1, 500).astype(np.float32)
    faces = rng.integers(0, 500, size=(300, 3))
    return points, normals, grey, faces


def test_round_trip_is_exact(tmp_path, mesh_arrays):
    points, normals, grey, faces = mesh_arrays
    row = np.arange(500, dtype=np.int32)
    quality = np.linspace(0, 1, 500, dtype=np.float32)
    path = write_ply(
        tmp_path / "sub" / "m.ply",
        points,
        normals,
        grey,
        faces,
        extra={"row": row, "quality": quality},
        comments=["p3d test", "units mm"],
    )
    data = read_ply(path)
    assert data["points"].dtype == np.float64 and np.array_equal(data["points"], points)
    assert data["normals"].dtype == np.float32 and np.array_equal(data["normals"], normals)
    assert np.array_equal(data["grey"], grey)
    assert np.array_equal(data["faces"], faces)
    assert data["row"].dtype == np.int32 and np.array_equal(data["row"], row)
    assert np.array_equal(data["quality"], quality)
    assert read_ply_header(path).comments == ["p3d test", "units mm"]
    assert [p.name for p in tmp_path.joinpath("sub").iterdir()] == ["m.ply"]  # no temporary left


def test_points_only_and_empty(tmp_path):
    pts = np.array([[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]])
    data = read_ply(write_ply(tmp_path / "p.ply", pts))
    assert set(data) == {"points"} and np.array_equal(data["points"], pts)
    data = read_ply(write_ply(tmp_path / "e.ply", np.zeros((0, 3)), faces=np.zeros((0, 3), int)))
    assert data["points"].shape == (0, 3) and data["faces"].shape == (0, 3)


def test_trimesh_reads_what_we_write(tmp_path, mesh_arrays):
    points, normals, grey, faces = mesh_arrays
    path = write_ply(tmp_path / "m.ply", points, normals, grey, faces)
    mesh = trimesh.load(path, process=False)
    assert len(mesh.faces) == len(faces)
    assert np.array_equal(np.asarray(mesh.vertices), points)
    assert np.array_equal(np.asarray(mesh.faces), faces)
    cloud = trimesh.load(write_ply(tmp_path / "c.ply", points, normals, grey), process=False)
    assert np.array_equal(np.asarray(cloud.vertices), points)


def test_we_read_what_trimesh_writes(tmp_path, mesh_arrays):
    points, _, _, faces = mesh_arrays
    mesh = trimesh.Trimesh(points, faces, process=False)
    for encoding in ("ascii", "binary"):
        path = tmp_path / f"t-{encoding}.ply"
        path.write_bytes(trimesh.exchange.ply.export_ply(mesh, encoding=encoding))
        data = read_ply(path)
        # trimesh stores float32: the reason write_ply stores doubles.
        assert np.allclose(data["points"], points.astype(np.float32), rtol=1e-7, atol=0)
        assert np.array_equal(data["faces"], faces)


def test_big_endian_and_mixed_polygons(tmp_path):
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], dtype=np.float32)
    header = (
        "ply\nformat binary_big_endian 1.0\nelement vertex 5\nproperty float x\n"
        "property float y\nproperty float z\nproperty uchar red\n"
        "element face 2\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()
    vert = np.empty(5, dtype=[("x", ">f4"), ("y", ">f4"), ("z", ">f4"), ("red", "u1")])
    vert["x"], vert["y"], vert["z"], vert["red"] = pts[:, 0], pts[:, 1], pts[:, 2], [10, 20, 30, 40, 50]
    body = vert.tobytes() + bytes([4]) + np.array([0, 1, 2, 3], ">i4").tobytes()
    body += bytes([3]) + np.array([1, 4, 2], ">i4").tobytes()
    path = tmp_path / "be.ply"
    path.write_bytes(header + body)
    data = read_ply(path)
    assert np.array_equal(data["points"], pts)
    assert data["red"].tolist() == [10, 20, 30, 40, 50]
    assert data["faces"].tolist() == [[0, 1, 2], [0, 2, 3], [1, 4, 2]]  # the quad as a fan


def test_ascii_with_comments_and_crlf(tmp_path):
    text = (
        "ply\r\nformat ascii 1.0\r\ncomment made by hand\r\nelement vertex 3\r\n"
        "property double x\r\nproperty double y\r\nproperty double z\r\nproperty float intensity\r\n"
        "element face 1\r\nproperty list uchar uint vertex_indices\r\nend_header\r\n"
        "0 0 0 0.5\r\n1.25 0 0 0.25\r\n0 1e-3 7 1\r\n3 0 1 2\r\n"
    )
    path = tmp_path / "a.ply"
    path.write_bytes(text.encode())
    data = read_ply(path)
    assert data["points"].tolist() == [[0, 0, 0], [1.25, 0, 0], [0, 1e-3, 7]]
    assert data["grey"].tolist() == [0.5, 0.25, 1.0]
    assert data["faces"].tolist() == [[0, 1, 2]]
    assert read_ply_header(path).comments == ["made by hand"]


def test_truncated_file_names_the_file(tmp_path, mesh_arrays):
    points, normals, grey, faces = mesh_arrays
    path = write_ply(tmp_path / "cut.ply", points, normals, grey, faces)
    raw = path.read_bytes()
    for keep in (len(raw) - 7, len(raw) // 2, 40):
        path.write_bytes(raw[:keep])
        with pytest.raises(PlyError) as info:
            read_ply(path)
        assert str(path) in str(info.value)
        assert isinstance(info.value, SessionError) and isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    "content, words",
    [
        (b"", "empty"),
        (b"solid not a ply\nend_header\n", "start with 'ply'"),
        (b"ply\nformat binary_middle_endian 1.0\nend_header\n", "format"),
        (b"ply\nformat ascii 1.0\nproperty float x\nend_header\n", "before any element"),
        (b"ply\nformat ascii 1.0\nelement vertex many\nend_header\n", "count"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n", "malformed property"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n", "end_header"),
        (
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
            b"property float z\nend_header\n1 2 abc\n",
            "malformed ASCII",
        ),
    ],
)
def test_malformed_files_name_the_file(tmp_path, content, words):
    path = tmp_path / "bad.ply"
    path.write_bytes(content)
    with pytest.raises(PlyError, match=words) as info:
        read_ply(path)
    assert str(info.value).startswith(str(path))


def test_missing_file(tmp_path):
    with pytest.raises(PlyError, match="cannot be read"):
        read_ply(tmp_path / "nope.ply")


def test_write_checks_its_input(tmp_path):
    pts = np.zeros((4, 3))
    with pytest.raises(ValueError, match="points"):
        write_ply(tmp_path / "x.ply", np.zeros((4, 2)))
    with pytest.raises(ValueError, match="normals"):
        write_ply(tmp_path / "x.ply", pts, normals=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="indices"):
        write_ply(tmp_path / "x.ply", pts, faces=np.array([[0, 1, 4]]))
    with pytest.raises(ValueError, match="line break"):
        write_ply(tmp_path / "x.ply", pts, comments=["two\nlines"])
    with pytest.raises(ValueError, match="range"):
        write_ply(tmp_path / "x.ply", pts, extra={"big": np.full(4, 2**40)})
    assert not any(tmp_path.iterdir())  # nothing written, no temporaries
