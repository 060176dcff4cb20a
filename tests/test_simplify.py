"""The simplify stage: target counts, curvature-adaptive PCA clusters against a voxel grid, bad input.

Detail is measured against the virtual rig's truth (``pipeline.simplify.measure``): the
curved regions are the true vertices whose surface variation is in the top 10 %. Both
methods run on the sample session's fused cloud (true poses, so registration plays no
part) at the same point count. Measured values are in the comments; full-resolution
figures and the spread over seeds are in ``docs/fuse-and-simplify.md``
(``python -m bench.simplify_detail``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from support import copy_session, fuse_default, restamp, truth_surface, views_with_angles

from capture.sim.truth import load_truth
from pipeline import actions
from pipeline.errors import StageError
from pipeline.formats.ply import read_ply, write_ply
from pipeline.simplify import (
    PcaClustering,
    SimplifyParams,
    curved_regions,
    detail_report,
    simplify_cloud,
    smallest_eigenvalue_share,
    summarise,
    voxel_labels,
)


@pytest.fixture(scope="module")
def fused(processed_sample):
    """The sample session's fused cloud (true poses) and its curved regions."""
    cloud = fuse_default(views_with_angles(processed_sample, "true")).cloud
    mesh = load_truth(processed_sample).mesh()
    return cloud, curved_regions(np.asarray(mesh.vertices), cloud.points), truth_surface(processed_sample)


@pytest.fixture(scope="module")
def compared(fused):
    """PCA and voxel results at 10, 25 and 50 %, the voxel grid matched to PCA's count."""
    cloud, regions, surface = fused
    out = {}
    for ratio in (0.1, 0.25, 0.5):
        pca = simplify_cloud(cloud.points, cloud.normals, cloud.grey, SimplifyParams(target_ratio=ratio))
        voxel = simplify_cloud(
            cloud.points, cloud.normals, cloud.grey, SimplifyParams(method="voxel"), target=len(pca.cloud)
        )
        out[ratio] = (
            pca,
            voxel,
            detail_report(pca.cloud.points, surface, regions),
            detail_report(voxel.cloud.points, surface, regions),
        )
    return out


@pytest.fixture(scope="module")
def simplified(processed_sample, tmp_path_factory) -> Path:
    """The sample session with register, fuse and simplify run (read-only)."""
    dst = copy_session(processed_sample, tmp_path_factory.mktemp("simplify") / "s", with_work=True)
    actions.run(dst, ["register", "fuse", "simplify"])
    return dst


# -- clustering on synthetic surfaces ---------------------------------------------------------


def plane_with_bump(n: int = 120, spacing: float = 0.25, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A flat square with a 2 mm-radius spherical cap in the middle, normals +z-ish."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(n) * spacing, np.arange(n) * spacing)
    x, y = x.ravel() + rng.uniform(-0.05, 0.05, x.size), y.ravel() + rng.uniform(-0.05, 0.05, y.size)
    c = n * spacing / 2
    r2 = (x - c) ** 2 + (y - c) ** 2
    R = 2.0
    z = np.where(r2 < R * R, np.sqrt(np.maximum(R * R - r2, 0.0)), 0.0)
    p = np.stack([x, y, z], axis=1)
    normals = np.where((r2 < R * R)[:, None], np.stack([x - c, y - c, z], axis=1) / R, [0.0, 0.0, 1.0])
    return p, normals


def test_clusters_are_big_on_flat_ground_and_small_on_the_bump():
    # σ at 48 points is ~0.012 on the bump, 0 on the flat: a seed on the bump takes
    # 0.002 · 48 / 0.012 ≈ 8 points, one on the flat all 40. Measured medians: 11 on the bump
    # (its leftovers join the nearest clusters), 31 far out (fragments between 40s).
    p, normals = plane_with_bump()
    labels, _ = PcaClustering(p, 40).labels(0.002)
    size = np.bincount(labels)[labels]
    c = p[:, :2].mean(axis=0)
    on_bump = np.linalg.norm(p[:, :2] - c, axis=1) < 1.8
    far = np.linalg.norm(p[:, :2] - c, axis=1) > 6.0
    assert np.median(size[far]) > 2.5 * np.median(size[on_bump])


def test_cluster_size_is_the_largest_whose_scaled_variation_stays_below_the_threshold():
    # σ_k = σ_m · k / 48: with τ = 0.001, σ_m = 0.01 allows k = 4.8 → 4; a flat seed (σ_m = 0)
    # takes k_max; one already above τ alone stays a single point.
    p, _ = plane_with_bump(n=40)
    clustering = PcaClustering(p, 20)
    assert clustering.measure_points == 48
    sizes = clustering.cluster_sizes(np.array([0.01, 0.0, 0.5, 0.001]), 0.001)
    assert sizes.tolist() == [4, 20, 1, 20]


def test_smallest_eigenvalue_share_matches_eigvalsh():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(500, 16, 3)) * [1.0, 0.6, 0.02]
    cov = np.einsum("mki,mkj->mij", x, x) / 16
    lam = np.linalg.eigvalsh(cov)
    iu = np.triu_indices(3)
    np.testing.assert_allclose(smallest_eigenvalue_share(cov[:, iu[0], iu[1]]), lam[:, 0] / lam.sum(axis=1), atol=1e-12)
    assert smallest_eigenvalue_share(np.array([1.0, 0, 0, 1, 0, 1])) == pytest.approx(1 / 3)


def test_summarise_gives_centroids_plane_normals_facing_like_the_input():
    rng = np.random.default_rng(1)
    p = np.concatenate(
        [rng.uniform(-1, 1, (50, 3)) * [1, 1, 0.01] + [200.0, 0, 0], rng.uniform(-1, 1, (50, 3)) * [0.01, 1, 1]]
    )
    normals = np.concatenate([np.tile([0, 0, -1.0], (50, 1)), np.tile([1.0, 0, 0], (50, 1))])
    labels = np.repeat([1, 0], 50)
    s = summarise(p, normals, np.arange(100, dtype=float), labels)
    np.testing.assert_allclose(s.points[1], p[:50].mean(axis=0), atol=1e-12)
    assert s.normals[1] @ [0, 0, -1] > 0.999 and s.normals[0] @ [1, 0, 0] > 0.999
    assert s.size.tolist() == [50, 50] and s.grey.tolist() == [74.5, 24.5]


def test_voxel_labels_one_per_occupied_cube():
    p = np.array([[0.1, 0.1, 0.1], [0.9, 0.2, 0.3], [1.1, 0.1, 0.1], [5.0, 5.0, 5.0]])
    labels = voxel_labels(p, 1.0)
    assert labels[0] == labels[1] and len(set(labels.tolist())) == 3


# -- against the truth on the sample session ----------------------------------------------------


@pytest.mark.parametrize("ratio", [0.1, 0.25, 0.5])
def test_both_methods_meet_the_target(compared, fused, ratio):
    pca, voxel, _, _ = compared[ratio]
    n = len(fused[0])
    assert abs(len(pca.cloud) - ratio * n) <= 0.05 * ratio * n, pca.stats
    assert abs(len(voxel.cloud) - len(pca.cloud)) <= 0.01 * len(pca.cloud), voxel.stats


@pytest.mark.parametrize("ratio", [0.1, 0.25, 0.5])
def test_pca_keeps_curved_detail_better_than_voxel(compared, ratio):
    # Same point count; curved = top 10 % of the true surface variation. PCA puts more of its
    # points into the curved regions, samples them more finely (mean gap from a curved true
    # vertex to the nearest point) and its lifted centroids lie closer to the true surface there.
    # Measured, PCA against voxel (RMS in curved regions; gap there; share of points there), on
    # the sample's 75 k-point fused cloud:
    # 10 %: 66.8 against 83.2 µm; 0.79 against 0.94 mm; 16.7 against 10.6 %.
    # 25 %: 62.6 against 68.3 µm; 0.50 against 0.56 mm; 14.2 against 10.9 %.
    # 50 %: 61.5 against 61.3 µm; 0.373 against 0.387 mm; 12.0 against 10.2 %.
    # Over seed orders / grid offsets these spread by a few µm and under 1 % of share
    # (bench.simplify_detail): at 50 % the RMS in curved regions is only level, the gap and the
    # share are better at every level.
    _, _, p, v = compared[ratio]
    margin = {0.1: (0.88, 0.93, 1.25), 0.25: (0.96, 0.94, 1.15), 0.5: (1.03, 0.98, 1.1)}[ratio]
    assert p["rms_curved_um"] < margin[0] * v["rms_curved_um"], (p, v)
    assert p["gap_curved_um"] < margin[1] * v["gap_curved_um"], (p, v)
    assert p["curved_share"] > margin[2] * v["curved_share"], (p, v)


def test_both_stay_close_to_the_surface(compared, fused):
    # Overall PCA is about as close to the surface as the grid, though it puts more of its points
    # where the error is largest (the curved regions). Measured: 33.5 against 36.6 µm at 10 %,
    # 31.3 against 30.5 at 25 %, 30.7 against 29.1 at 50 % (spread over seeds 0.2–2 µm).
    for ratio, (_, _, p, v) in compared.items():
        assert p["rms_um"] < 1.08 * v["rms_um"] and p["rms_um"] < 45.0, (ratio, p, v)


def test_lifted_centroid_lies_on_a_sphere():
    # A cap of radius 0.6 mm on a sphere of radius 2 mm: its centroid lies the mean sagitta
    # (ρ²/4R ≈ 45 µm) inside; lifted by the normals' turn it is back on the sphere to ~1 µm.
    rng = np.random.default_rng(5)
    R = 2.0
    r = 0.6 * np.sqrt(rng.uniform(0, 1, 400))  # uniform over the cap's disc
    phi = rng.uniform(0, 2 * np.pi, 400)
    z = np.sqrt(R * R - r * r)
    p = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1) + [10.0, -5.0, 100.0]
    n = (p - [10.0, -5.0, 100.0]) / R
    labels = np.zeros(400, dtype=np.int64)
    plain = summarise(p, n, None, labels).points[0]
    lifted = summarise(p, n, None, labels, lift=True).points[0]
    centre = np.array([10.0, -5.0, 100.0])
    assert R - np.linalg.norm(plain - centre) > 0.04
    assert abs(np.linalg.norm(lifted - centre) - R) < 2e-3
    # A single point stays where it is.
    one = summarise(p[:1], n[:1], None, labels[:1], lift=True).points[0]
    np.testing.assert_allclose(one, p[0], atol=1e-12)


# -- the stage --------------------------------------------------------------------------------


def test_stage_writes_the_simplified_cloud(simplified):
    out = read_ply(simplified / "work" / "simplify" / "simplified.ply")
    stamp = json.loads((simplified / "work" / "simplify" / "stage.stamp.json").read_text())
    m = stamp["metrics"]
    assert m["method"] == "pca" and abs(m["ratio"] - 0.25) <= 0.05 * 0.25, m
    assert len(out["points"]) == m["points"]
    assert np.allclose(np.linalg.norm(out["normals"], axis=1), 1.0, atol=1e-5)
    assert out["cluster_size"].sum() == m["points_in"]


def test_voxel_method_through_the_config(simplified, tmp_path):
    s = copy_session(simplified, tmp_path / "s", with_work=True)
    res = actions.run(s, ["simplify"], sets=["simplify.method=voxel", "simplify.target_ratio=0.1"])
    m = res[-1].metrics
    assert m["method"] == "voxel" and abs(m["ratio"] - 0.1) < 0.001, m


def test_fused_cloud_without_normals_names_the_file(simplified, tmp_path):
    s = copy_session(simplified, tmp_path / "s", with_work=True)
    path = s / "work" / "fuse" / "fused.ply"
    write_ply(path, read_ply(path)["points"])
    restamp(path)
    with pytest.raises(StageError, match="no normals") as err:
        actions.run(s, ["simplify"], force=True)
    assert err.value.path == path


def test_empty_fused_cloud_is_a_clear_error(simplified, tmp_path):
    s = copy_session(simplified, tmp_path / "s", with_work=True)
    path = s / "work" / "fuse" / "fused.ply"
    write_ply(path, np.zeros((0, 3)), normals=np.zeros((0, 3)))
    restamp(path)
    with pytest.raises(StageError, match="no points") as err:
        actions.run(s, ["simplify"], force=True)
    assert err.value.path == path


def test_strip_and_tiny_clusters_keep_the_input_normal():
    # Four points along a scan line define no plane: their smallest eigenvector points anywhere
    # in the plane across the line; the cluster must keep the (neighbourhood-based) input normal.
    rng = np.random.default_rng(3)
    strip = np.column_stack([np.linspace(0, 0.4, 4), rng.normal(0, 1e-4, 4), rng.normal(0, 1e-3, 4)])
    normals = np.tile([0.0, 0.0, 1.0], (4, 1))
    s = summarise(strip, normals, None, np.zeros(4, dtype=np.int64))
    np.testing.assert_allclose(s.normals[0], [0, 0, 1], atol=1e-12)


def test_simplified_normals_follow_the_fused_surface(simplified_sample):
    from scipy.spatial import cKDTree

    from pipeline.formats.ply import read_ply

    fused = read_ply(simplified_sample / "work" / "fuse" / "fused.ply")
    simple = read_ply(simplified_sample / "work" / "simplify" / "simplified.ply")
    _, nearest = cKDTree(fused["points"]).query(simple["points"])
    cos = np.einsum("ij,ij->i", simple["normals"], fused["normals"][nearest])
    assert np.mean(cos < np.cos(np.radians(25))) < 0.01
