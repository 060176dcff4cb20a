"""The mesh stage's finishing controls: each does what it says, on meshes with known truth."""

from __future__ import annotations

import numpy as np
import trimesh

from pipeline.mesh.finish import _boundary_loops, finish, is_active
from pipeline.mesh.params import MeshParams
from pipeline.mesh.reconstruct import Surface


def surface(mesh: trimesh.Trimesh) -> Surface:
    v = np.asarray(mesh.vertices, np.float64)
    return Surface(
        v,
        np.asarray(mesh.faces, np.int64),
        np.asarray(mesh.vertex_normals),
        np.linspace(0, 1, len(v)),
        np.zeros(len(v)),
    )


def sphere(radius=20.0, subdivisions=5, centre=(0, 0, 0)) -> trimesh.Trimesh:
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    s.apply_translation(centre)
    return s


def test_defaults_change_nothing():
    assert not is_active(MeshParams())


def test_remove_pieces_drops_only_small_islands():
    big, small = sphere(20.0), sphere(0.8, 3, centre=(40, 0, 0))
    s = surface(trimesh.util.concatenate([big, small]))
    out, stats = finish(s, MeshParams(remove_pieces_mm=5.0))
    assert len(out.faces) == len(big.faces)
    assert stats["piece_faces_removed"] == len(small.faces)
    assert np.linalg.norm(out.vertices, axis=1).max() < 20.001  # what is left is the big sphere


def test_fill_holes_closes_holes_up_to_the_size():
    m = sphere(20.0, 5)  # edges about 1.2 mm
    cap = m.triangles_center[:, 2] > 20.0 * np.cos(np.radians(6))  # a hole about 4 mm across
    m.update_faces(~cap)
    m.remove_unreferenced_vertices()
    s = surface(m)
    assert _boundary_loops(s.faces) > 0
    closed, stats = finish(s, MeshParams(fill_holes_mm=6.0))
    assert stats["boundary_edges_after"] == 0 and stats["hole_faces_added"] > 0
    # The patch lies near the sphere it closes (a flat patch over a 4 mm cap: < 0.15 mm).
    assert np.abs(np.linalg.norm(closed.vertices, axis=1) - 20.0).max() < 0.15
    _, stats = finish(s, MeshParams(fill_holes_mm=1.0))  # smaller than the hole: left open
    assert stats["boundary_edges_after"] == stats["boundary_edges_before"]


def test_taubin_smoothing_removes_noise_without_shrinking():
    m = sphere(20.0, 6)
    rng = np.random.default_rng(0)
    noisy = m.vertices + m.vertex_normals * rng.normal(scale=0.02, size=(len(m.vertices), 1))
    s = surface(trimesh.Trimesh(noisy, m.faces, process=False))
    out, _ = finish(s, MeshParams(taubin_steps=10))
    before = np.linalg.norm(s.vertices, axis=1) - 20.0
    after = np.linalg.norm(out.vertices, axis=1) - 20.0
    assert np.std(after) < 0.5 * np.std(before)
    assert abs(after.mean()) < 0.005  # Taubin's inflate step: no shrinkage beyond 5 µm


def test_target_faces_decimates_and_keeps_the_shape():
    s = surface(sphere(20.0, 6))  # 81,920 faces
    out, stats = finish(s, MeshParams(target_faces=5000))
    assert 4900 <= stats["faces_after"] <= 5000
    assert np.abs(np.linalg.norm(out.vertices, axis=1) - 20.0).max() < 0.05
    assert len(out.support) == len(out.vertices) and len(out.grey) == len(out.vertices)


def test_mesh_stage_applies_finishing(simplified_sample, tmp_path):
    from pipeline import actions
    from pipeline.formats.ply import read_ply
    from tests.conftest import copy_session

    s = copy_session(simplified_sample, tmp_path / "s", with_work=True)
    results = actions.run(s, ["mesh"], sets=["mesh.target_faces=20000", "mesh.remove_pieces_mm=2"])
    mesh = read_ply(s / "work" / "mesh" / "mesh.ply")
    trimmed = read_ply(s / "work" / "mesh" / "trimmed.ply")
    assert len(mesh["faces"]) <= 20000 and len(trimmed["faces"]) <= 20000
    assert results[-1].metrics["finish"]["mesh"]["faces_before"] > 20000
    assert "support" in mesh
