"""The fuse stage: one layer where views overlap, no worse than the views, and bad input.

Accuracy is measured against the virtual rig's truth on the checked-in 512x384 sample
session (``pipeline.fuse.measure``): true poses where the fusion itself is measured, the
register stage's poses where the stage is. The bounds are those measured on this data with
some room (measured values in the comments); full-resolution figures are in
``docs/fuse-and-simplify.md``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree
from support import copy_session, fuse_default, restamp, truth_surface, views_with_angles

from pipeline import actions
from pipeline.errors import StageError
from pipeline.formats.ply import read_ply, write_ply
from pipeline.fuse import (
    FusionSettings,
    WeightedCloud,
    find_pairs,
    fuse_into,
    fuse_views,
    load_poses,
    median_spacing,
    meet_in_the_middle,
    overlap_report,
)
from pipeline.fuse.fusion import Accumulator, radius_neighbourhoods
from pipeline.fuse.gravity import weighted_median

# -- helpers ---------------------------------------------------------------------------


def measure(session: Path, views: list[WeightedCloud], fused: np.ndarray) -> dict:
    surface = truth_surface(session)
    spacing = median_spacing(views[0].points)
    return overlap_report(
        [c.points for c in views],
        [surface(c.points)[1] for c in views],
        fused,
        surface(fused)[1],
        region_mm=2 * spacing,
        thickness_mm=4 * spacing,
    )


@pytest.fixture(scope="module")
def registered(processed_sample, tmp_path_factory) -> Path:
    """The sample session with register and fuse run (read-only: copy before changing)."""
    dst = copy_session(processed_sample, tmp_path_factory.mktemp("fuse") / "s", with_work=True, with_truth=True)
    actions.run(dst, ["register", "fuse"])
    return dst


@pytest.fixture
def registered_copy(registered, tmp_path) -> Path:
    return copy_session(registered, tmp_path / "s", with_work=True)


def poses_path(session: Path) -> Path:
    return session / "work" / "register" / "poses.json"


def edit_poses(session: Path, change) -> None:
    doc = json.loads(poses_path(session).read_text())
    change(doc)
    poses_path(session).write_text(json.dumps(doc))
    restamp(poses_path(session))


# -- the method on synthetic surfaces ------------------------------------------------------


def grid_plane(z: float, spacing: float = 0.1, n: int = 60, normal_z: float = 1.0, seed: int = 0) -> WeightedCloud:
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(n) * spacing, np.arange(n) * spacing)
    p = np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1) + rng.uniform(-0.02, 0.02, (x.size, 3)) * [1, 1, 0]
    normals = np.tile([0.0, 0.0, normal_z], (len(p), 1))
    return WeightedCloud(p, normals, np.ones(len(p)))


def test_pairs_meet_in_the_middle():
    a, b = grid_plane(0.0, seed=1), grid_plane(0.1, seed=2)
    pairs = find_pairs(a.points, a.normals, b.points, b.normals, 0.5, 0.15, 0.5)
    assert len(pairs) == len(b)  # every point of the new plane overlaps the old one
    old_index, old_moved, new_moved = meet_in_the_middle(a.points, b.points, pairs)
    np.testing.assert_allclose(old_moved[:, 2], 0.05, atol=1e-12)
    np.testing.assert_allclose(new_moved[:, 2], 0.05, atol=1e-12)
    np.testing.assert_allclose(new_moved[:, :2], b.points[pairs.new, :2], atol=1e-12)  # only along the normal


def test_two_offset_layers_fuse_into_one():
    # Two views of one plane, 0.1 mm apart along the normal: one layer between them. Each
    # fused point is its neighbourhood's centre of gravity, so it leans toward the layer
    # with more points nearby; on average it is the middle.
    a, b = grid_plane(0.0, seed=1), grid_plane(0.1, seed=2)
    result = fuse_views([a, b], FusionSettings(max_gap_mm=0.5, radius_mm=0.15, clean=False))
    z = result.cloud.points[:, 2]
    inner = np.all((result.cloud.points[:, :2] > 0.5) & (result.cloud.points[:, :2] < 5.4), axis=1)
    assert abs(z[inner].mean() - 0.05) < 0.002
    assert np.abs(z[inner] - 0.05).max() < 0.02  # no point left on either layer
    assert len(result.cloud) < 1.05 * len(a)  # the new view's overlapping points are gone
    np.testing.assert_allclose(result.cloud.normals[inner], [[0, 0, 1]] * int(inner.sum()), atol=1e-12)


def test_opposite_sides_of_a_thin_part_are_not_fused():
    # A 0.3 mm thin sheet seen from both sides: normals opposite, both sides kept apart.
    front, back = grid_plane(0.0, seed=1), grid_plane(0.3, normal_z=-1.0, seed=2)
    result = fuse_views([front, back], FusionSettings(max_gap_mm=1.0, radius_mm=0.15))
    assert len(result.cloud) == len(front) + len(back)
    assert not result.fused.any()
    assert set(np.round(result.cloud.points[:, 2], 9)) == {0.0, 0.3}


def test_pairs_need_a_small_sideways_offset():
    # A new point beyond the edge of the old cloud extends it: it is no overlap.
    old = grid_plane(0.0, n=10)
    new = WeightedCloud(np.array([[0.45, 0.45, 0.02], [2.0, 0.45, 0.0]]), np.array([[0, 0, 1.0]] * 2), np.ones(2))
    pairs = find_pairs(old.points, old.normals, new.points, new.normals, 0.5, 0.15, 0.5)
    assert pairs.new.tolist() == [0]
    assert abs(pairs.gap[0] + 0.02) < 1e-12  # P_old − P_new along the normal


def test_a_fused_point_outweighs_a_single_view():
    # Evidence adds up: after two agreeing views, a third one moves the layer by a third.
    views = [grid_plane(z, seed=s) for z, s in ((0.0, 1), (0.0, 2), (0.09, 3))]
    settings = FusionSettings(max_gap_mm=0.5, radius_mm=0.15, clean=False, outlier_sigmas=1e6)
    acc = Accumulator(views[0], sum(len(v) for v in views))
    fuse_into(acc, views[1], settings)
    fuse_into(acc, views[2], settings)
    cloud = acc.cloud()
    inner = np.all((cloud.points[:, :2] > 0.5) & (cloud.points[:, :2] < 5.4), axis=1) & acc.fused[: acc.size]
    assert abs(np.median(cloud.points[inner, 2]) - 0.03) < 0.004


def test_radius_neighbourhoods_hold_every_point_within_the_radius():
    # Clumps denser than the first search's width: the rows that fill it are searched again.
    rng = np.random.default_rng(3)
    points = np.concatenate([rng.uniform(0, 1, (400, 3)), rng.normal(0.5, 0.01, (40, 3))])
    queries = points[::7]
    dist, idx = radius_neighbourhoods(cKDTree(points), queries, 0.2, start=4)
    d = np.linalg.norm(queries[:, None] - points[None], axis=2)
    for i in range(len(queries)):
        got = idx[i][idx[i] < len(points)]
        assert set(got.tolist()) == set(np.flatnonzero(d[i] < 0.2).tolist())
        assert np.all(np.diff(dist[i][: len(got)]) >= 0)  # nearest first
    assert idx.shape[1] == max(int((d < 0.2).sum(axis=1).max()), 1) > 4


def test_unpaired_points_beside_the_overlap_are_fused_too():
    # The old view samples the plane twice as finely as the new one: most of its points are
    # nobody's nearest neighbour. Without absorbing they stay where they were, one view's raw
    # points among the fused ones; absorbed, they are fused like the pairs: one thin layer
    # between the two (nearer the finer one: the centre of gravity counts points, and the
    # old layer now brings all of its own; measured z = 0.023 ± 0.002 mm).
    old, new = grid_plane(0.0, spacing=0.05, n=120, seed=1), grid_plane(0.1, seed=2)

    def inner(c):
        return np.all((c.points[:, :2] > 0.5) & (c.points[:, :2] < 5.4), axis=1)

    kept = fuse_views([old, new], FusionSettings(max_gap_mm=0.5, radius_mm=0.15, clean=False, absorb=False))
    z = kept.cloud.points[inner(kept.cloud), 2]
    assert np.mean(np.abs(z) < 0.01) > 0.5  # most of the old layer left as it was
    absorbed = fuse_views([old, new], FusionSettings(max_gap_mm=0.5, radius_mm=0.15, clean=False, absorb=True))
    c = absorbed.cloud
    z = c.points[inner(c), 2]
    assert absorbed.fused[inner(c)].all()
    assert 0.01 < z.min() and z.max() < 0.04 and z.std() < 0.005  # one layer, between the two
    assert len(c) > 0.95 * len(old)  # the sampling of the finer view is kept
    assert sum(st.absorbed for st in absorbed.steps) > 0.6 * len(old)


def test_weighted_median_per_row():
    # Rows padded with weight 0: padding is never the median, whatever its value.
    values = np.array([[3.0, 1.0, 2.0], [5.0, -1.0, -9.0], [7.0, -5.0, 0.0]])
    weights = np.array([[1.0, 1.0, 1.0], [1.0, 3.0, 0.0], [2.0, 0.0, 0.0]])
    assert weighted_median(values, weights).tolist() == [2.0, -1.0, 7.0]


# -- accuracy on the sample session (true poses) --------------------------------------------


@pytest.fixture(scope="module")
def true_pose_fusion(processed_sample):
    views = views_with_angles(processed_sample, "true")
    result = fuse_default(views)
    return views, result, measure(processed_sample, views, result.cloud.points)


def test_fused_cloud_beats_every_single_view_in_the_overlaps(true_pose_fusion):
    _, result, m = true_pose_fusion
    # Measured: 30.1 µm fused against 35.6 µm for the best view (35.6 - 52.2 per view).
    assert m["rms_fused_um"] < 0.9 * m["rms_best_view_um"], m
    assert m["overlap_points_fused"] > 0.9 * len(result.cloud)


def test_fused_cloud_is_no_worse_than_the_best_view_patch_by_patch(true_pose_fusion):
    _, _, m = true_pose_fusion
    # 10 mm patches, matched locations: the fused RMS against each covering view's. Measured:
    # median 0.80, 95th percentile 1.12, worst 2.62, worse than some view in 11 % of patches
    # (where one view is locally much better than the others it is averaged with), worse by
    # more than the ratio's own noise (2σ, σ from two interleaved halves of each patch) in 5 %.
    # Since decode version 6 each view's centres are fitted along the lines (their noise is
    # lower and correlated over ±5 rows), so averaging views gains less: 95th percentile 1.41,
    # worse than some view in 27 % of patches, beyond the noise in 13.6 %. With the warp
    # correction (decode, pipeline/decode/warp.py) every view and the fused cloud are closer
    # to the truth (now best view 32.0 µm, fused 27.1 µm), the views' errors more
    # alike, and the patch ratios a little higher: median 0.86, 95th percentile 1.50, worst
    # 3.17, worse than some view in 30 % of patches, beyond the noise in 19 %.
    assert m["patches_measured"] > 300
    assert m["patch_ratio_median"] < 0.9, m
    assert m["patch_ratio_p95"] < 1.6, m
    assert m["patch_ratio_max"] < 3.5, m
    assert m["patch_share_worse"] < 0.34, m
    assert 0.01 < m["patch_ratio_noise"] < 0.2, m
    assert m["patch_share_worse_beyond_noise"] < 0.22, m


def test_layers_get_thinner(true_pose_fusion):
    _, _, m = true_pose_fusion
    # With true poses the views' layers coincide: the thickness is the noise. Measured 38.4 → 24.2 µm.
    assert m["thickness_after_um"] < 0.75 * m["thickness_before_um"], m


def test_seams_of_misplaced_views_are_gone(processed_sample):
    # Placed by the rounded reported angles (0.3-0.6° off), neighbouring views lie up to
    # 0.5 mm apart: double layers. Fusion leaves one. Measured: thickness 82 → 34 µm,
    # 95th percentile 187 → 62 µm.
    views = views_with_angles(processed_sample, "reported")
    m = measure(processed_sample, views, fuse_default(views).cloud.points)
    assert m["thickness_after_um"] < 0.6 * m["thickness_before_um"], m
    assert m["thickness_after_p95_um"] < 0.5 * m["thickness_before_p95_um"], m


# -- the stage ------------------------------------------------------------------------------


def test_stage_fuses_registered_views(registered, true_pose_fusion):
    fused = read_ply(registered / "work" / "fuse" / "fused.ply")
    stamp = json.loads((registered / "work" / "fuse" / "stage.stamp.json").read_text())
    metrics = stamp["metrics"]
    assert metrics["views"] == list(range(8)) and metrics["skipped"] == []
    assert len(fused["points"]) == metrics["points"] < metrics["points_in"]
    assert np.allclose(np.linalg.norm(fused["normals"], axis=1), 1.0, atol=1e-5)
    assert {"fused", "weight", "grey"} <= fused.keys()
    views = views_with_angles(registered, "true")
    m = measure(registered, views, fused["points"])
    # Measured against views placed by the true poses: within a few µm of the fusion with true
    # poses (30.1 µm) — the register stage's poses fit the clouds' own errors, a few µm off the truth.
    # The fused RMS follows small changes of the registration: 30.2 µm before the decoder's walk
    # and the axis share of the samples, 30.8 after (the views' own RMS the same to 0.01 µm;
    # the best view 32.0 µm), so the bound leaves 3 % rather than 5 %.
    assert m["rms_fused_um"] < 0.97 * m["rms_best_view_um"], m
    assert m["thickness_after_um"] < 0.75 * m["thickness_before_um"], m
    assert abs(m["rms_fused_um"] - true_pose_fusion[2]["rms_fused_um"]) < 5.0


def test_an_empty_view_is_skipped_with_its_reason(registered_copy):
    write_ply(registered_copy / "work" / "cloud" / "view-003.ply", np.zeros((0, 3)), normals=np.zeros((0, 3)))
    restamp(registered_copy / "work" / "cloud" / "view-003.ply")
    res = actions.run(registered_copy, ["fuse"], force=True)
    assert res[-1].metrics["skipped"] == [{"view": 3, "reason": "empty cloud"}]
    assert res[-1].metrics["views"] == [0, 1, 2, 4, 5, 6, 7]


def test_no_view_left_is_a_clear_error(registered_copy):
    for v in range(8):
        write_ply(registered_copy / "work" / "cloud" / f"view-{v:03d}.ply", np.zeros((0, 3)))
        restamp(registered_copy / "work" / "cloud" / f"view-{v:03d}.ply")
    with pytest.raises(StageError, match="no view is left to fuse.*view 000: empty cloud"):
        actions.run(registered_copy, ["fuse"], force=True)


def test_excluded_views_are_skipped(registered_copy):
    def exclude(doc):
        doc["views"][5].update(
            status="excluded", excluded=True, matrix=None, reason="it overlaps no neighbouring view enough"
        )

    edit_poses(registered_copy, exclude)
    res = actions.run(registered_copy, ["fuse"], force=True)
    assert res[-1].metrics["skipped"][0]["view"] == 5
    assert "overlaps no neighbouring view" in res[-1].metrics["skipped"][0]["reason"]


def test_a_cloud_without_normals_names_the_file(registered_copy):
    path = registered_copy / "work" / "cloud" / "view-002.ply"
    write_ply(path, read_ply(path)["points"])
    restamp(path)
    with pytest.raises(StageError, match="no normals") as err:
        actions.run(registered_copy, ["fuse"], force=True)
    assert err.value.path == path


@pytest.mark.parametrize(
    "change, key, message",
    [
        (lambda d: d["views"][2]["matrix"][0].__setitem__(3, float("nan")), "views[2].matrix", "non-finite"),
        (lambda d: d["views"][2]["matrix"][0].__setitem__(0, 2.0), "views[2].matrix", "not a rotation"),
        (lambda d: d["views"][2].__setitem__("matrix", [[1, 0, 0], [0, 1, 0]]), "views[2].matrix", "4x4"),
        (lambda d: d["views"][2].__setitem__("matrix", "identity"), "views[2].matrix", "4x4"),
        (lambda d: d["views"][2]["matrix"].__setitem__(3, [0, 0, 1, 1]), "views[2].matrix", "last row"),
        (lambda d: d["views"].pop(4), "views", "no entry for view 004"),
        (lambda d: d["views"][1].__setitem__("status", "maybe"), "views[1].status", "registered"),
        (lambda d: d["views"][1].pop("index"), "views[1].index", "lacks 'index'"),
        (lambda d: d["views"][1].__setitem__("index", 0), "views[1].index", "appears twice"),
        (lambda d: d.pop("views"), "views", "list"),
        (lambda d: d["views"][3].update(excluded=True), "views[3].excluded", "status is 'registered'"),
        (lambda d: d["views"][3].pop("matrix"), "views[3].matrix", "lacks 'matrix'"),
    ],
)
def test_nonsense_poses_name_the_file_and_key(registered_copy, change, key, message):
    edit_poses(registered_copy, change)
    with pytest.raises(StageError, match=message) as err:
        actions.run(registered_copy, ["fuse"], force=True)
    assert err.value.path == poses_path(registered_copy)
    assert err.value.key == key


def test_poses_that_are_not_json(tmp_path):
    path = tmp_path / "poses.json"
    path.write_text("{not json")
    with pytest.raises(StageError, match="not readable JSON") as err:
        load_poses(path, [0])
    assert err.value.path == path
    with pytest.raises(StageError, match="run `p3d register` first"):
        load_poses(tmp_path / "missing.json", [0])
