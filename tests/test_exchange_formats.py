"""E57, glTF binary and 3MF: written by p3d, read back by readers that are not ours."""

from __future__ import annotations

import re
import struct
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline.formats.e57 import read_e57, write_e57
from pipeline.formats.gltf import write_glb
from pipeline.formats.tmf import write_3mf

TOL_MM = 1e-5  # 0.01 µm


@pytest.fixture(scope="module")
def mesh():
    from capture.sim.bust import make_bust_mesh

    m = make_bust_mesh(2.0)
    v = np.asarray(m.vertices) + [120.0, -80.0, 40.0]  # off the origin, like an object frame far from it
    return v, np.asarray(m.faces), np.asarray(m.vertex_normals)


@pytest.fixture(scope="module")
def cloud():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(50_000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return n * 80 + [100.0, -40.0, 90.0] + rng.normal(scale=0.01, size=(50_000, 3)), n, rng.uniform(0, 1, 50_000)


def test_e57_read_by_libe57format_through_pye57(tmp_path, cloud):
    import pye57

    points, normals, grey = cloud
    path = write_e57(tmp_path / "c.e57", points, normals, grey)
    e = pye57.E57(str(path))
    assert e.scan_count == 1
    header = e.get_header(0)
    assert header.point_count == len(points)
    assert {"nor:normalX", "nor:normalY", "nor:normalZ", "intensity"} <= set(header.point_fields)
    raw = e.read_scan_raw(0, ignore_unsupported_fields=True)  # pye57's own reader: xyz and intensity
    xyz = np.column_stack([raw["cartesianX"], raw["cartesianY"], raw["cartesianZ"]]) * 1e3  # metres → mm
    assert np.abs(xyz - points).max() < TOL_MM
    assert np.abs(raw["intensity"] - grey).max() < 1e-6
    e.close()
    back = read_e57(path)  # the normals through libE57Format's nodes
    assert np.abs(back["normals"] - normals).max() < 1e-6


def test_e57_file_structure_is_the_standards(tmp_path, cloud):
    """The header (ASTM E2807 §8) read by hand: signature, version, page size, XML section."""
    path = write_e57(tmp_path / "c.e57", *cloud)
    data = path.read_bytes()
    assert data[:8] == b"ASTM-E57"
    major, minor, length, xml_offset, xml_length, page = struct.unpack("<IIQQQQ", data[8:48])
    assert (major, minor, page) == (1, 0, 1024) and length == len(data)
    # Pages carry 1020 logical bytes and a 4-byte CRC each.
    logical = b"".join(data[k : k + 1020] for k in range(0, len(data), 1024))
    start = xml_offset // 1024 * 1020 + xml_offset % 1024
    xml = logical[start : start + xml_length].decode("utf-8")
    assert 'xmlns:nor="http://www.libe57.org/E57_NOR_surface_normals.txt"' in xml
    # Coordinates are 64-bit (the default precision, so no precision attribute), intensity 32-bit.
    assert re.search(r'<cartesianX type="Float" minimum=', xml)
    assert re.search(r'<intensity type="Float" precision="single"', xml)


def test_e57_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match="needs at least one point"):
        write_e57(tmp_path / "e.e57", np.zeros((0, 3)))
    with pytest.raises(ValueError, match="NaN"):
        write_e57(tmp_path / "e.e57", np.full((3, 3), np.nan))
    assert not list(tmp_path.iterdir())


def test_glb_read_by_pygltflib_and_trimesh(tmp_path, mesh):
    import pygltflib
    import trimesh

    v, f, n = mesh
    path = write_glb(tmp_path / "m.glb", v, f, n)
    g = pygltflib.GLTF2().load(str(path))
    prim = g.meshes[0].primitives[0]
    blob = g.binary_blob()

    def accessor(i, dtype, width):
        a = g.accessors[i]
        view = g.bufferViews[a.bufferView]
        return np.frombuffer(blob, dtype, a.count * width, view.byteOffset + (a.byteOffset or 0)).reshape(
            a.count, width
        )

    pos = accessor(prim.attributes.POSITION, "<f4", 3).astype(np.float64) + g.nodes[0].translation
    idx = accessor(prim.indices, "<u4", 1).reshape(-1, 3)
    assert len(pos) == len(v) and len(idx) == len(f)
    assert np.abs(pos * 1e3 - v).max() < TOL_MM  # glTF is in metres
    assert np.array_equal(idx, f)
    nor = accessor(prim.attributes.NORMAL, "<f4", 3)
    assert np.abs(nor - n / np.linalg.norm(n, axis=1, keepdims=True)).max() < 1e-6
    tm = trimesh.load(path, force="mesh", process=False)
    assert len(tm.faces) == len(f) and np.abs(np.asarray(tm.vertices) * 1e3 - v).max() < TOL_MM


def test_3mf_read_by_lib3mf_and_an_xml_parser(tmp_path, mesh):
    import lib3mf

    v, f, _ = mesh
    path = write_3mf(tmp_path / "m.3mf", v, f)
    w = lib3mf.get_wrapper()
    model = w.CreateModel()
    model.QueryReader("3mf").ReadFromFile(str(path))
    assert model.GetUnit() == lib3mf.ModelUnit.MilliMeter
    objects = model.GetMeshObjects()
    assert objects.MoveNext()
    obj = objects.GetCurrentMeshObject()
    assert obj.GetVertexCount() == len(v) and obj.GetTriangleCount() == len(f)
    tri = np.array([t.Indices[0:3] for t in obj.GetTriangleIndices()])
    assert np.array_equal(tri, f)
    got = np.array([p.Coordinates[0:3] for p in obj.GetVertices()])
    assert np.abs(got - v).max() < 1.1e-5  # lib3mf keeps float32: its own rounding, not ours
    # The text itself holds the coordinates to 1 nm (read with the standard library's XML parser).
    with zipfile.ZipFile(path) as z:
        root = ET.fromstring(z.read("3D/3dmodel.model"))
    ns = {"m": "http://schemas.microsoft.com/3dmanufacturing/core/2015/02"}
    xyz = np.array([[float(e.get(k)) for k in "xyz"] for e in root.iterfind(".//m:vertex", ns)])
    assert np.abs(xyz - v).max() < TOL_MM


def test_export_stage_writes_the_exchange_formats(meshed_sample, tmp_path):
    import pye57

    from pipeline.cli import app
    from tests.conftest import copy_session

    s = copy_session(meshed_sample, tmp_path / "bust", with_work=True)
    result = CliRunner().invoke(app, ["export", str(s), "-f", "e57", "-f", "glb", "-f", "3mf"])
    assert result.exit_code == 0, result.output
    names = sorted(p.name for p in (s / "exports").iterdir())
    assert names == ["bust-cloud.e57", "bust-mesh.3mf", "bust-mesh.glb"]
    from pipeline.formats.ply import read_ply

    cloud = read_ply(s / "work" / "simplify" / "simplified.ply")
    e = pye57.E57(str(s / "exports" / "bust-cloud.e57"))
    assert e.get_header(0).point_count == len(cloud["points"])
    e.close()
