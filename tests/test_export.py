"""The export stage and ``p3d export``: every file in exports/, read back by independent readers
and compared with the stage's inputs; freshness; bad formats; an unwritable exports folder;
nothing half-written when a format fails. The writers themselves: tests/test_formats.py.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import ezdxf
import numpy as np
import pytest
import trimesh
from stl import mesh as stl_mesh
from support import TEXT_TOL, assert_same_triangles, assimp_mesh, copy_session, f32_tol, gmsh_points, restamp
from typer.testing import CliRunner

from pipeline import actions
from pipeline.cli import app
from pipeline.config import resolve_config
from pipeline.errors import StageError
from pipeline.export.outputs import OUTPUTS, active_outputs, session_outputs
from pipeline.export.params import ALL_FORMATS, ExportParams
from pipeline.formats.ply import read_ply, write_ply
from pipeline.registry import STAGES
from pipeline.session import Session
from pipeline.stages import run_unit

NAME = "bust"
#: The default formats' files (e57, glb, 3mf are written on request: tests/test_exchange_formats.py).
# The sample is a grey session: the default formats write no textured mesh there.
EXPECTED = sorted(OUTPUTS[o].format(session=NAME) for o in session_outputs(active_outputs(ExportParams()), None))


@pytest.fixture(scope="module")
def meshed(meshed_sample) -> Path:
    """The sample session through the mesh stage, in a folder named NAME (read-only)."""
    assert meshed_sample.name == NAME
    return meshed_sample


@pytest.fixture(scope="module")
def exported(meshed, tmp_path_factory):
    """The sample session with every format exported (read-only), and the run's results."""
    s = copy_session(meshed, tmp_path_factory.mktemp("exported") / NAME, with_work=True)
    return s, actions.run(s, ["export"])


def listing(folder: Path) -> dict[str, str]:
    """File name → sha256 of every file in ``folder``."""
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def no_temporaries(session: Path) -> bool:
    return not [p for p in session.rglob("*") if ".tmp-" in p.name]


# -- what the stage writes --------------------------------------------------------------------------


def test_every_format_is_written_named_after_the_session(exported):
    s, results = exported
    assert sorted(p.name for p in (s / "exports").iterdir()) == EXPECTED
    assert no_temporaries(s)
    m = results[-1].metrics
    cloud = read_ply(s / "work" / "simplify" / "simplified.ply")
    mesh = read_ply(s / "work" / "mesh" / "mesh.ply")
    assert m["points"] == len(cloud["points"]) and m["faces"] == len(mesh["faces"])
    assert sorted(m["files"]) == EXPECTED
    assert actions.run(s, ["export"])[-1].status == "fresh"
    assert [r.state for r in actions.status(s) if r.stage == "export"] == ["fresh"]


def test_cloud_files_hold_the_simplified_cloud(exported):
    s, _ = exported
    cloud = read_ply(s / "work" / "simplify" / "simplified.ply")
    points, normals = cloud["points"], cloud["normals"]
    out = s / "exports"

    xyz = np.loadtxt(out / f"{NAME}-cloud.xyz")
    assert xyz.shape == (len(points), 6)
    assert np.abs(xyz[:, :3] - points).max() <= TEXT_TOL and np.abs(xyz[:, 3:] - normals).max() <= TEXT_TOL

    ply = trimesh.load(out / f"{NAME}-cloud.ply", process=False)
    assert np.array_equal(np.asarray(ply.vertices), points)
    again = read_ply(out / f"{NAME}-cloud.ply")
    assert np.array_equal(again["normals"], normals) and np.array_equal(again["grey"], cloud["grey"])

    dxf = np.array([e.dxf.location for e in ezdxf.readfile(out / f"{NAME}-cloud.dxf").modelspace().query("POINT")])
    assert dxf.shape == points.shape and np.abs(dxf - points).max() <= TEXT_TOL

    iges = gmsh_points(out / f"{NAME}-cloud.igs")
    assert iges.shape == points.shape and np.abs(iges - points).max() <= TEXT_TOL


def test_mesh_files_hold_the_mesh(exported, tmp_path):
    s, _ = exported
    mesh = read_ply(s / "work" / "mesh" / "mesh.ply")
    v, f = mesh["points"], mesh["faces"]
    assert len(f) > 1000  # a real surface of the bust
    out = s / "exports"

    stl = stl_mesh.Mesh.from_file(str(out / f"{NAME}-mesh.stl"))
    assert len(stl.vectors) == len(f) and np.abs(stl.vectors - v[f]).max() <= f32_tol(v)

    obj = trimesh.load(out / f"{NAME}-mesh.obj", process=False)
    assert np.abs(obj.vertices - v).max() <= TEXT_TOL and np.array_equal(obj.faces, f)
    assert np.abs(obj.vertex_normals - mesh["normals"]).max() <= 2e-6

    ply = trimesh.load(out / f"{NAME}-mesh.ply", process=False)
    assert np.array_equal(np.asarray(ply.vertices), v) and np.array_equal(ply.faces, f)

    rv, rf, _ = assimp_mesh(out / f"{NAME}-mesh.3ds", tmp_path)
    assert_same_triangles(v, f, rv, rf, f32_tol(v))

    # assimp rather than ezdxf here: ezdxf needs about 8 s for these 80,000 3DFACEs (it reads
    # them in tests/test_formats.py).
    rv, rf, _ = assimp_mesh(out / f"{NAME}-mesh.dxf", tmp_path)
    assert_same_triangles(v, f, rv, rf, TEXT_TOL + f32_tol(v))


def test_export_is_keyed_on_the_clouds_and_the_mesh(exported):
    # The digests of every file it reads are in its key (from the upstream stamps), so a new
    # cloud or mesh makes the exports stale.
    s, _ = exported
    stamp = json.loads((s / "work" / "export" / "stage.stamp.json").read_text())
    for path in ("work/fuse/fused.ply", "work/simplify/simplified.ply", "work/mesh/mesh.ply"):
        assert (
            stamp["inputs"][path] == json.loads((s / path).with_name("stage.stamp.json").read_text())["outputs"][path]
        )


# -- options ------------------------------------------------------------------------------------------


def test_cli_formats_write_only_those(meshed, tmp_path):
    s = copy_session(meshed, tmp_path / NAME, with_work=True)
    result = CliRunner().invoke(app, ["export", str(s), "--format", "stl", "-f", "OBJ", "--ascii-stl"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (s / "exports").iterdir()) == [f"{NAME}-mesh.obj", f"{NAME}-mesh.stl"]
    assert str(s / "exports" / f"{NAME}-mesh.stl") in result.output  # the command names what it wrote
    stl = (s / "exports" / f"{NAME}-mesh.stl").read_bytes()
    assert stl.startswith(b"solid bust\n") and stl.rstrip().endswith(b"endsolid bust")
    n_faces = len(read_ply(s / "work" / "mesh" / "mesh.ply")["faces"])
    assert len(stl_mesh.Mesh.from_file(str(s / "exports" / f"{NAME}-mesh.stl")).vectors) == n_faces
    # Another choice of formats is a parameter change: the stage runs again and writes them.
    result = CliRunner().invoke(app, ["export", str(s), "-f", "xyz"])
    assert result.exit_code == 0, result.output
    assert (s / "exports" / f"{NAME}-cloud.xyz").is_file()


def test_fused_cloud_on_request(meshed, tmp_path):
    s = copy_session(meshed, tmp_path / NAME, with_work=True)
    actions.run(s, ["export"], sets=["export.cloud=fused", "export.formats=[xyz]"])
    fused = read_ply(s / "work" / "fuse" / "fused.ply")["points"]
    xyz = np.loadtxt(s / "exports" / f"{NAME}-cloud.xyz")
    assert len(xyz) == len(fused) > len(read_ply(s / "work" / "simplify" / "simplified.ply")["points"])


def test_trimmed_mesh_on_request(meshed, tmp_path):
    s = copy_session(meshed, tmp_path / NAME, with_work=True)
    actions.run(s, ["export"], sets=["export.mesh=trimmed", "export.formats=[obj]"])
    trimmed = read_ply(s / "work" / "mesh" / "trimmed.ply")
    assert len(trimmed["faces"]) < len(read_ply(s / "work" / "mesh" / "mesh.ply")["faces"])
    obj = trimesh.load(s / "exports" / f"{NAME}-mesh.obj", process=False)
    assert np.array_equal(obj.faces, trimmed["faces"])
    assert np.abs(obj.vertices - trimmed["points"]).max() <= TEXT_TOL


def test_no_format_is_a_clear_error(meshed, tmp_path):
    s = copy_session(meshed, tmp_path / NAME, with_work=True)
    with pytest.raises(StageError, match="no export format"):
        actions.run(s, ["export"], sets=["export.formats=[]"])


# -- bad input ----------------------------------------------------------------------------------------


def test_unknown_format_names_the_known_ones(meshed, tmp_path):
    s = copy_session(meshed, tmp_path / NAME, with_work=True)
    result = CliRunner().invoke(app, ["export", str(s), "-f", "stl", "-f", "step"])
    assert result.exit_code == 2
    assert f"unknown export format 'step'; known formats: {', '.join(ALL_FORMATS)}" in result.output
    assert len(result.output.strip().splitlines()) == 1
    assert not (s / "exports").exists()


def test_exports_folder_that_is_a_file(meshed, tmp_path):
    # A file where the folder should be cannot be written even by root (chmod would not stop root).
    s = copy_session(meshed, tmp_path / NAME, with_work=True)
    (s / "exports").write_text("not a folder")
    result = CliRunner().invoke(app, ["export", str(s)])
    assert result.exit_code == StageError.exit_code
    assert f"{s / 'exports'}: cannot write the exports: this is a file, not a folder" in result.output
    assert (s / "exports").read_text() == "not a folder" and no_temporaries(s)
    assert not (s / "work" / "export" / "stage.stamp.json").exists()
    # Past the pre-flight (the folder turned into a file while other stages ran): the same kind of error.
    session = Session(s)
    with pytest.raises(StageError, match="cannot write the exports") as err:
        run_unit(STAGES["export"], session, resolve_config(), None, session.view_indices())
    assert err.value.path == s / "exports" and no_temporaries(s)


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes a read-only folder anyway")
def test_read_only_exports_folder(meshed, tmp_path):
    s = copy_session(meshed, tmp_path / NAME, with_work=True)
    (s / "exports").mkdir()
    (s / "exports").chmod(0o500)
    try:
        result = CliRunner().invoke(app, ["export", str(s)])
        assert result.exit_code == StageError.exit_code
        assert "cannot write the exports (permission denied)" in result.output
        assert not any((s / "exports").iterdir())
    finally:
        (s / "exports").chmod(0o700)


def test_a_failing_format_leaves_the_previous_exports_as_they_were(exported, tmp_path):
    s = copy_session(exported[0], tmp_path / NAME, with_work=True)
    before = listing(s / "exports")
    stamp = (s / "work" / "export" / "stage.stamp.json").read_text()
    # A point 5e10 mm out fits DXF's free text but not IGES's 64-column parameter record; IGES is
    # written after DXF and STL, so their temporaries exist when it fails.
    path = s / "work" / "simplify" / "simplified.ply"
    cloud = read_ply(path)
    cloud["points"][0] = -5e10
    write_ply(path, cloud["points"], normals=cloud["normals"], grey=cloud["grey"])
    restamp(path)
    with pytest.raises(StageError, match="64 columns") as err:
        actions.run(s, ["export"], force=True)
    assert err.value.path == s / "exports" / f"{NAME}-cloud.igs"
    assert listing(s / "exports") == before and no_temporaries(s)
    assert (s / "work" / "export" / "stage.stamp.json").read_text() == stamp
