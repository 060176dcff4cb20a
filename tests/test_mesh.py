"""The mesh stage: Delaunay surfaces, Poisson and its trimming, the checks, the stage, bad input.

Synthetic shapes have exact truth (a sphere, a torus); the stage runs on the sample session
against the true bust. Measured values are in the comments; full-resolution figures for every
method are in ``docs/mesh.md`` (``python -m bench.mesh``).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from support import copy_session, restamp, truth_surface

from capture.sim.truth import load_truth
from pipeline import actions
from pipeline.errors import StageError
from pipeline.formats.ply import read_ply, write_ply
from pipeline.mesh.cocone import cocone_surface
from pipeline.mesh.crust import crust_surface
from pipeline.mesh.manifold import close_small_holes
from pipeline.mesh.measure import compare, seen_truth
from pipeline.mesh.params import MeshParams
from pipeline.mesh.quality import self_intersections, topology
from pipeline.mesh.reconstruct import reconstruct
from pipeline.metrics import SurfaceDistance

# -- synthetic shapes -------------------------------------------------------------------------


def sphere(n: int, radius: float = 10.0, noise: float = 0.005, seed: int = 0, upper_only: bool = False):
    """Points on a sphere (a Fibonacci lattice, radially jittered by ``noise`` mm) and their normals."""
    i = np.arange(n) + 0.5
    z = 1 - (1 if upper_only else 2) * i / n
    phi = np.pi * (1 + 5**0.5) * i
    r = np.sqrt(1 - z * z)
    normals = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    jitter = np.random.default_rng(seed).normal(0.0, noise, n)
    return normals * (radius + jitter)[:, None], normals


def torus(n: int, big: float = 10.0, small: float = 4.0, seed: int = 0):
    """Points spread uniformly by area on a torus around z, and their normals."""
    rng = np.random.default_rng(seed)
    u, v, w = rng.uniform(0, 2 * np.pi, 4 * n), rng.uniform(0, 2 * np.pi, 4 * n), rng.uniform(0, 1, 4 * n)
    keep = w < (big + small * np.cos(v)) / (big + small)  # area element grows with the distance to the axis
    u, v = u[keep][:n], v[keep][:n]
    normals = np.stack([np.cos(v) * np.cos(u), np.cos(v) * np.sin(u), np.sin(v)], axis=1)
    centre = np.stack([big * np.cos(u), big * np.sin(u), np.zeros_like(u)], axis=1)
    return centre + small * normals, normals


def torus_distance(x: np.ndarray, big: float = 10.0, small: float = 4.0) -> np.ndarray:
    return np.abs(np.hypot(np.hypot(x[:, 0], x[:, 1]) - big, x[:, 2]) - small)


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    p = vertices[faces]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)


SHAPES = {
    # name: (points, normals, distance to the true surface, genus-derived Euler number, volume)
    "sphere": (*sphere(2000), lambda x: np.abs(np.linalg.norm(x, axis=1) - 10.0), 2, 4 / 3 * np.pi * 1e3),
    "torus": (*torus(2500), torus_distance, 0, 2 * np.pi**2 * 10.0 * 16.0),
}


@pytest.mark.parametrize("method", [cocone_surface, crust_surface], ids=["cocone", "crust"])
@pytest.mark.parametrize("shape", list(SHAPES))
def test_delaunay_surfaces_close_a_sphere_and_a_torus(shape, method):
    points, normals, distance, euler, volume = SHAPES[shape]
    faces, stats = method(points, normals)
    top = topology(faces, len(points))
    assert top["watertight"] and top["manifold"] and top["oriented"], (top, stats)
    assert top["euler"] == euler and top["components"] == 1, top
    assert top["vertices"] == len(points)  # every sample is a vertex, and nothing else is
    # Faces lie on the surface: a triangle is off it by at most the sag of its circumcircle
    # under the smallest radius of curvature (4 mm on the torus), plus the samples' jitter.
    p = points[faces]
    a, b, c = (np.linalg.norm(p[:, i] - p[:, (i + 1) % 3], axis=1) for i in range(3))
    circumradius = a * b * c / (2 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1))
    sag = circumradius**2 / (2 * 4.0)
    off = distance(p.mean(axis=1))
    assert np.all(off <= sag + 0.02), np.max(off - sag)
    assert np.median(off) < 0.02, np.median(off)
    # Oriented outward: the enclosed volume is positive and close to the true one (chords cut in).
    assert 0.98 * volume < signed_volume(points, faces) < volume, (signed_volume(points, faces), volume)


def test_manifold_extraction_resolves_slivers_on_the_torus():
    # The exact torus samples make many flat tetrahedra: measured 590 edges with three or more
    # candidate triangles at 2500 points, all resolved (the closed-surface test above).
    points, normals, *_ = SHAPES["torus"]
    _, stats = cocone_surface(points, normals)
    assert stats["overfull_edges"] > 50 and stats["dropped"] > 0, stats


def test_small_holes_are_closed_with_the_right_orientation():
    points, normals, *_ = SHAPES["sphere"]
    faces, _ = cocone_surface(points, normals)
    # A single missing triangle, and far from it a missing pair sharing an edge (a four-edge hole).
    far = int(np.argmin(points[faces].mean(axis=1)[:, 2]))
    pair = int(np.flatnonzero(np.isin(faces, faces[far]).sum(axis=1) == 2)[0])
    opened = np.delete(faces, [int(np.argmax(points[faces].mean(axis=1)[:, 2])), far, pair], axis=0)
    assert topology(opened, len(points))["holes"] == 2
    closed, n = close_small_holes(points, opened)
    top = topology(closed, len(points))
    assert n == 2 and top["watertight"] and top["oriented"], top


# -- the checks ---------------------------------------------------------------------------------

TET = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
TET_POINTS = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])


def test_topology_of_known_meshes():
    closed = topology(TET, 4)
    assert closed["watertight"] and closed["manifold"] and closed["oriented"] and closed["euler"] == 2
    assert signed_volume(TET_POINTS, TET) > 0  # the fixture itself faces outward
    opened = topology(TET[1:], 4)
    assert opened["boundary_edges"] == 3 and opened["holes"] == 1 and not opened["watertight"]
    flipped = topology(np.concatenate([TET[:3], TET[3:, ::-1]]), 4)
    assert flipped["watertight"] and not flipped["oriented"]
    bow_tie = np.concatenate([TET, np.where(TET == 0, 0, TET + 3)])  # two tetrahedra sharing vertex 0
    top = topology(bow_tie, 7)
    assert top["nonmanifold_vertices"] == 1 and top["nonmanifold_edges"] == 0 and top["components"] == 2
    assert not top["manifold"]
    fin = topology(np.concatenate([TET, [[1, 2, 4]]]), 5)  # a third triangle on edge 1-2
    assert fin["nonmanifold_edges"] == 1 and not fin["watertight"]


def test_self_intersections_are_counted():
    shifted = np.concatenate([TET_POINTS, TET_POINTS + [0.2, 0.2, 0.2]])
    assert self_intersections(shifted, np.concatenate([TET, TET + 4])) > 0
    apart = np.concatenate([TET_POINTS, TET_POINTS + [5.0, 0, 0]])
    assert self_intersections(apart, np.concatenate([TET, TET + 4])) == 0


# -- Poisson and trimming ---------------------------------------------------------------------


def test_poisson_fits_a_sphere_and_is_watertight():
    points, normals = sphere(6000, noise=0.01)
    result = reconstruct(points, normals, None, MeshParams(depth=7))
    mesh, stats = result.mesh, result.stats
    radial = np.linalg.norm(mesh.vertices, axis=1) - 10.0
    # Measured: RMS 4 µm, worst 12 µm (the octree cell is 0.17 mm).
    assert np.sqrt(np.mean(radial**2)) < 0.015 and np.max(np.abs(radial)) < 0.05, radial
    assert stats["watertight"] and stats["manifold"] and stats["oriented"] and stats["euler"] == 2, stats
    assert stats["self_intersecting_faces"] == 0
    assert np.all(np.einsum("ij,ij->i", mesh.normals, mesh.vertices) > 0)  # outward normals
    # No vertex farther from a sample than the sample spacing (a point amid three samples is
    # about 0.6 spacings from them): nothing is invented on a closed, evenly sampled shape.
    assert np.max(mesh.support) < stats["spacing_mm"], (np.max(mesh.support), stats["spacing_mm"])


def test_trimming_removes_what_the_samples_never_showed():
    points, normals = sphere(3000, noise=0.01, upper_only=True)  # the upper half only
    result = reconstruct(points, normals, None, MeshParams(depth=7))
    # The watertight surface closes the bowl underneath; the trimmed one stops at its rim.
    assert result.stats["watertight"] and result.mesh.vertices[:, 2].min() < -3.0
    trimmed = result.trimmed
    limit = result.stats["trim_limit_mm"]
    assert trimmed.vertices[:, 2].min() > -limit, trimmed.vertices[:, 2].min()
    assert np.all(trimmed.support <= limit)
    # ... and still covers the half it saw: every sample within 50 µm of the trimmed mesh.
    d, _ = SurfaceDistance(trimmed.vertices, trimmed.faces)(points)
    assert np.max(d) < 0.05, np.max(d)
    assert result.stats["trimmed"]["holes"] == 1  # the rim


# -- the stage on the sample session ------------------------------------------------------------


@pytest.fixture(scope="module")
def meshed(meshed_sample):
    """The sample session meshed with the defaults (read-only)."""
    return meshed_sample


def test_stage_writes_a_watertight_mesh_and_a_trimmed_one(meshed):
    stamp = json.loads((meshed / "work" / "mesh" / "stage.stamp.json").read_text())
    m = stamp["metrics"]
    assert m["method"] == "poisson" and m["watertight"] and m["manifold"] and m["oriented"], m
    mesh = read_ply(meshed / "work" / "mesh" / "mesh.ply")
    trimmed = read_ply(meshed / "work" / "mesh" / "trimmed.ply")
    assert topology(mesh["faces"], len(mesh["points"]))["watertight"]
    assert len(mesh["faces"]) == m["faces"] and len(trimmed["faces"]) == m["trimmed"]["faces"] < m["faces"]
    assert np.allclose(np.linalg.norm(mesh["normals"], axis=1), 1.0, atol=1e-5)
    assert mesh["grey"].min() > 0 and "support" in mesh
    assert trimmed["support"].max() <= m["trim_limit_mm"] + 1e-6


def test_stage_mesh_lies_on_the_true_bust(meshed):
    # At the sample's resolution (512x384, samples 1 mm apart) measured: trimmed mesh to truth
    # RMS 76.5-81.2 µm, p95 96-97; 96 % of the seen surface within 0.25 mm of it (at full
    # resolution 17 µm and 99 % within 0.1 mm: docs/mesh.md). The RMS moves by ~5 µm with
    # decoder changes that leave every view's cloud within 0.1 µm of its accuracy (decode
    # versions 3 and 4: Poisson's surface where samples are sparse follows single points),
    # so the bound leaves room for that and still fails a mesh that is measurably worse.
    truth = load_truth(meshed)
    surface = truth_surface(meshed)
    # True surface points: a corner of every fifth true triangle (0.25 mm apart), plenty at
    # the sample's 1 mm spacing, without rebuilding the bust.
    corners = surface.tri[::5, 0]
    seen = seen_truth(corners, [v.points for v in truth.views if v is not None], seen_mm=0.5)
    trimmed = read_ply(meshed / "work" / "mesh" / "trimmed.ply")
    r = compare(trimmed["points"], trimmed["faces"], surface, seen, samples=50_000, cover_mm=0.25)
    assert r["mesh_rms_um"] < 95 and r["mesh_p95_um"] < 160, r
    assert r["covered"] > 0.9, r


def test_other_methods_interpolate_the_samples(meshed, tmp_path):
    s = copy_session(meshed, tmp_path / "s", with_work=True)
    samples = read_ply(s / "work" / "simplify" / "simplified.ply")["points"]
    for method in ("cocone", "ball_pivoting"):
        res = actions.run(s, ["mesh"], sets=[f"mesh.method={method}"])
        m = res[-1].metrics
        mesh = read_ply(s / "work" / "mesh" / "mesh.ply")
        # Vertices are samples: each at distance 0 from one.
        d = np.min(np.abs(mesh["points"][:200, None, :] - samples[None]).sum(axis=2), axis=1)
        assert np.all(d == 0), method
        # A closed surface has two triangles per vertex; measured 1.88 (cocone), 1.97 (ball pivoting).
        assert m["method"] == method and m["faces"] > 1.7 * len(samples), m
        assert m["nonmanifold_edges"] == 0, m


# -- bad input ---------------------------------------------------------------------------------


def _bad_cloud(kind: str) -> np.ndarray:
    rng = np.random.default_rng(0)
    if kind == "empty":
        return np.zeros((0, 3))
    if kind == "three points":
        return rng.uniform(size=(3, 3))
    t = rng.uniform(size=(500, 1))
    if kind == "collinear":
        return t * [1.0, 2.0, 3.0] + [5.0, 0, 0]
    uv = rng.uniform(size=(500, 2))
    return uv[:, :1] * [1.0, 0, 1.0] + uv[:, 1:] * [0, 1.0, 0]  # the plane x = z


@pytest.mark.parametrize(
    "kind, message",
    [("empty", "no points"), ("three points", "at least 4"), ("collinear", "one line"), ("coplanar", "one plane")],
)
def test_degenerate_cloud_is_a_clear_error_and_writes_nothing(simplified_sample, tmp_path, kind, message):
    s = copy_session(simplified_sample, tmp_path / "s", with_work=True)
    path = s / "work" / "simplify" / "simplified.ply"
    points = _bad_cloud(kind)
    write_ply(path, points, normals=np.tile([0.0, 0.0, 1.0], (len(points), 1)))
    restamp(path)
    with pytest.raises(StageError, match=message) as err:
        actions.run(s, ["mesh"])
    assert err.value.path == path
    folder = s / "work" / "mesh"
    assert not folder.exists() or not any(folder.iterdir()), list(folder.iterdir())


def test_cloud_without_normals_names_the_file(simplified_sample, tmp_path):
    s = copy_session(simplified_sample, tmp_path / "s", with_work=True)
    path = s / "work" / "simplify" / "simplified.ply"
    write_ply(path, read_ply(path)["points"])
    restamp(path)
    with pytest.raises(StageError, match="no normals"):
        actions.run(s, ["mesh"])
    assert not (s / "work" / "mesh" / "mesh.ply").exists()
