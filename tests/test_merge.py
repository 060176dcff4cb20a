"""p3d merge: two passes of the bust (upright, upside down) aligned with no prior, against the rig's truth.

The upright pass is the checked-in sample (512 × 384, 8 views); the flipped pass is rendered once
here at the same size. Bounds are about twice what was measured at this resolution (its point
spacing is 0.5 mm, four times the full-resolution rig's), so a regression fails and noise does not.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from support import copy_session

from capture.sim.pass_truth import pose_error, true_pass_matrix, true_view_pose
from capture.sim.truth import load_truth
from pipeline import actions
from pipeline.errors import P3dError
from pipeline.merge.align import align_passes
from pipeline.merge.features import fpfh, voxel_thin
from pipeline.merge.params import AlignParams
from pipeline.merge.passes import PassData, load_pass
from pipeline.merge.run import merge, merge_status, write_manifest
from pipeline.register.rigid import rigid, rotation_from_vector
from pipeline.session import Session


@pytest.fixture(scope="module")
def passes(whole_passes) -> tuple[Path, Path]:
    """(upright, upside-down) passes of the bust, each processed through register (conftest)."""
    return whole_passes


def test_upside_down_pass_truth_records_its_pose(passes):
    _, flipped = passes
    pose = load_truth(flipped).object_pose
    # Half a turn about x, then back on the table: z flips, the top (152 mm) is the new bottom.
    assert np.allclose(pose[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-12)
    assert pose[2, 3] == pytest.approx(152.0, abs=0.5)
    # The truth's mesh stands on the table in that pose.
    assert float(load_truth(flipped).mesh().vertices[:, 2].min()) == pytest.approx(0.0, abs=1e-6)


def test_merge_end_to_end_against_the_truth(passes, whole_merge):
    upright, flipped = passes
    out, results = whole_merge
    manifest = json.loads((out / "merge.json").read_text())
    named = [p["session"] for p in manifest["passes"]]
    assert not any(Path(n).is_absolute() for n in named)
    assert [os.path.normpath(out / n) for n in named] == [str(upright), str(flipped)]
    assert {r.stage for r in results} == {"align", "fuse", "simplify", "mesh", "export"}
    doc = json.loads((out / "work" / "align" / "alignment.json").read_text())
    assert [p["status"] for p in doc["passes"]] == ["aligned", "aligned"]
    est = np.asarray(doc["passes"][1]["matrix"])
    points = load_pass(Session(flipped), "b").object_frame(stride=50)[0]
    angle, um = pose_error(est, true_pass_matrix(upright, flipped), points)
    # Measured at 512 x 384: 0.014°, 29 µm.
    assert angle < 0.04 and um < 70, (angle, um)
    # Every view of both passes, after the joint refinement, against its true pose.
    worst = 0.0
    for k, session in enumerate((upright, flipped)):
        for v in doc["passes"][k]["views"]:
            cloud = load_pass(Session(session), "x")
            pts = cloud.points[cloud.views.index(v["index"])][::20]
            worst = max(
                worst, pose_error(np.asarray(v["matrix"]), true_view_pose(upright, session, v["index"]), pts)[1]
            )
    assert worst < 120, worst
    # The seams across passes are as tight as the pairs within a pass.
    joint = doc["joint"]
    assert joint["pairs_across"] > 0
    assert joint["across_rms_mm"]["after"] < 1.25 * joint["within_rms_mm"]["after"], joint
    assert sorted(p.name for p in (out / "exports").iterdir())[:1] == ["whole-cloud.dxf"]
    rows = merge_status(out)
    assert {(r.stage, r.state) for r in rows if r.stage != "render"} == {
        (s, "fresh") for s in ("align", "fuse", "simplify", "mesh", "export")
    }
    # Rerun: everything fresh, nothing recomputed; --from fuse --to fuse recomputes nothing either.
    again = merge(out, start="align", stop="fuse")
    assert [r.status for r in again] == ["fresh", "fresh"]


def _rotated(p: PassData, T: np.ndarray) -> PassData:
    return PassData(
        p.name, p.views, p.points, p.normals, p.grey, np.stack([T @ x for x in p.poses]), p.residual_mm, p.skipped
    )


def test_coarse_alignment_from_random_orientations(passes):
    upright, flipped = passes
    a, b = load_pass(Session(upright), "a"), load_pass(Session(flipped), "b")
    true = true_pass_matrix(upright, flipped)
    points = b.object_frame(stride=50)[0]
    rng = np.random.default_rng(5)
    for _ in range(2):
        axis = rng.normal(size=3)
        start = rigid(
            rotation_from_vector(axis / np.linalg.norm(axis) * rng.uniform(0.5, np.pi)), rng.normal(size=3) * 30
        )
        result = align_passes([a, _rotated(b, start)], AlignParams(joint=False))
        est = result.passes[1].matrix
        assert est is not None, result.passes[1].reason
        angle, um = pose_error(est @ start, true, points)
        assert angle < 0.04 and um < 70, (angle, um)


def test_fpfh_does_not_change_with_the_pose(passes):
    upright, _ = passes
    p = load_pass(Session(upright), "a")
    P, N = p.object_frame(stride=10)
    thin = voxel_thin(P, N, 4.0)
    T = rigid(rotation_from_vector(np.array([0.3, -1.1, 0.7])), np.array([10.0, -40.0, 5.0]))
    f0 = fpfh(thin.points, thin.normals, 20.0)
    f1 = fpfh(thin.points @ T[:3, :3].T + T[:3, 3], thin.normals @ T[:3, :3].T, 20.0)
    assert np.allclose(f0, f1, atol=1e-6)
    assert np.allclose(f0.reshape(len(f0), 3, -1).sum(axis=2)[f0.sum(axis=1) > 0], 100.0)


def test_a_pass_that_does_not_overlap_is_left_out(passes):
    upright, _ = passes
    a = load_pass(Session(upright), "a")
    # A flat plate 200 mm away: no part of the bust looks like it.
    rng = np.random.default_rng(1)
    xy = rng.uniform(-40, 40, size=(40000, 2))
    plate = np.column_stack([xy, np.full(len(xy), 500.0)])
    normals = np.tile([0.0, 0.0, -1.0], (len(xy), 1))
    b = PassData("plate", [0], [plate], [normals], [None], np.eye(4)[None], 0.05, {})
    result = align_passes([a, b], AlignParams(joint=False))
    assert result.passes[1].matrix is None
    assert "overlap" in result.passes[1].reason or "feature matches" in result.passes[1].reason


def test_bad_input_names_the_manifest_and_the_pass(passes, tmp_path):
    upright, flipped = passes
    out = tmp_path / "m"
    with pytest.raises(P3dError) as exc:
        merge(out, [upright, tmp_path / "gone"])
    assert "merge.json" in str(exc.value) and "gone" in str(exc.value) and "does not exist" in str(exc.value)
    assert not out.exists()
    with pytest.raises(P3dError, match="same session"):
        merge(out, [upright, upright])
    assert not out.exists()
    # A pass whose calibration is in other units.
    other = copy_session(flipped, tmp_path / "inches")
    cal = json.loads((other / "calibration.json").read_text())
    cal["units"] = "in"
    (other / "calibration.json").write_text(json.dumps(cal))
    with pytest.raises(P3dError) as exc:
        merge(out, [upright, other])
    assert "merge.json" in str(exc.value) and "inches" in str(exc.value) and "units" in str(exc.value)
    assert not out.exists()
    # A merge whose pass was moved away afterwards.
    moved = copy_session(flipped, tmp_path / "moved", with_work=True)
    write_manifest(out, [upright, moved])
    shutil.move(moved, tmp_path / "elsewhere")
    with pytest.raises(P3dError, match=r"merge\.json \[passes\[1\]\.session\]: pass \.\./moved"):
        merge(out)
    with pytest.raises(P3dError, match="moved"):
        actions.status(out)


def test_object_pose_option_and_rest_poses():
    import trimesh

    from capture.run import object_pose_fields
    from capture.sim.poses import object_pose_matrix, posed_object
    from pipeline.errors import ConfigError

    assert object_pose_fields("on-side") == {"object_pose": "on-side"}
    assert object_pose_fields("random:7") == {"object_pose": "random", "object_pose_seed": 7}
    for bad in ("sideways", "random:x", "upright:3"):
        with pytest.raises(ConfigError, match="--object-pose"):
            object_pose_fields(bad)
    box = trimesh.creation.box(extents=(10.0, 20.0, 40.0))
    box.apply_translation((0.0, 0.0, 20.0))
    assert np.array_equal(object_pose_matrix("upright", 0, box), np.eye(4))
    for pose, seed in (("upside-down", 0), ("on-side", 0), ("random", 3), ("random", 4)):
        moved, albedo, T = posed_object(box, lambda p: p[:, 2] / 40.0, pose, seed)
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
        v = np.asarray(moved.vertices)
        assert v[:, 2].min() == pytest.approx(0.0, abs=1e-9)  # back on the table
        assert np.allclose((v.min(axis=0) + v.max(axis=0))[:2], 0.0, atol=1e-9)  # footprint on the axis
        # The paint moves with the object: a moved vertex has its original vertex's albedo.
        assert np.allclose(albedo(v), np.asarray(box.vertices)[:, 2] / 40.0)
    # A box rests on a face: its lowest four corners share z = 0.
    v = np.asarray(posed_object(box, lambda p: p[:, 0], "random", 3)[0].vertices)
    assert np.sum(np.abs(v[:, 2]) < 1e-6) == 4


def test_merge_command_reports_bad_input_in_one_line(tmp_path):
    import subprocess
    import sys

    from support import SAMPLE

    out = tmp_path / "m"
    run = subprocess.run(
        [sys.executable, "-m", "pipeline.cli", "merge", str(out), str(SAMPLE), str(tmp_path / "nope")],
        capture_output=True,
        text=True,
    )
    assert run.returncode != 0
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "merge.json [passes[1].session]" in lines[0], lines
    assert "nope" in lines[0] and not out.exists()


def test_coverage_of_a_sphere_by_two_caps():
    """Known truth (Archimedes): a zone of a sphere has the area 2πR × its height, so a cap above
    z = -10 on R = 50 is 60 % of the surface; a sample within r of the cap's rim counts too."""
    import trimesh

    from pipeline.report_html.coverage import coverage, mesh_samples

    R, r = 50.0, 1.0
    sphere = trimesh.creation.icosphere(subdivisions=6, radius=R)
    samples, area = mesh_samples(sphere.vertices, sphere.faces)
    dense, _ = trimesh.sample.sample_surface_even(sphere, 400_000, seed=1)
    a, b = dense[dense[:, 2] > -10.0], dense[dense[:, 2] < -20.0]
    c = coverage(samples, area, [a, b], r, "mesh")
    rim = lambda z: r * np.sqrt(1 - (z / R) ** 2)  # noqa: E731 - height the rim's reach adds at z
    assert c.alone[0] == pytest.approx((R + 10 + rim(-10)) / (2 * R), abs=0.004)
    assert c.alone[1] == pytest.approx((R - 20 + rim(-20)) / (2 * R), abs=0.004)
    assert c.merged == pytest.approx(1 - (10 - rim(-10) - rim(-20)) / (2 * R), abs=0.004)
    assert c.only[0] == pytest.approx(c.alone[0], abs=1e-12)  # the caps do not meet
    assert c.unmeasured == pytest.approx(1 - c.merged)


def test_merge_report_shows_the_passes_and_the_coverage(passes, whole_merge):
    import re

    import trimesh

    from pipeline.report_html import ReportOptions, build_report

    out, _ = whole_merge
    report = build_report(out, ReportOptions())
    layer = next(x for x in report.layers if x["name"] == "passes")
    named = [e["session"] for e in json.loads((out / "merge.json").read_text())["passes"]]
    assert layer["passes"] == named and [Path(n).name for n in named] == ["upright", "flipped"]
    assert sorted((r["pass"], r["view"]) for r in layer["ranges"]) == [(k, v) for k in (0, 1) for v in range(8)]
    c = report.coverage
    assert c.model == "mesh" and c.seen_by.shape[1] == 2
    # Merging adds what each pass alone missed; measured at 512 x 384: 78.5 / 70.1 % alone, 79.6 % merged.
    assert c.merged >= c.alone.max() + 0.005, (c.alone, c.merged)
    several = float(c.weights[c.seen_by.all(axis=1)].sum() / c.weights.sum())
    assert c.merged == pytest.approx(c.only.sum() + several)
    # The upright pass's cameras look down on the object, the flipped pass's on its underside: what one pass
    # alone measured faces up (measured: 99 %), what the other alone measured faces down (100 %).
    normals = trimesh.load(out / "work" / "mesh" / "mesh.ply", process=False).face_normals
    for k, sign in ((0, 1.0), (1, -1.0)):
        alone = c.seen_by[:, k] & ~c.seen_by[:, 1 - k]
        facing = alone & (sign * normals[:, 2] > 0)
        assert c.weights[facing].sum() > 0.9 * c.weights[alone].sum(), k
    # The page states the same figures, and the viewer has its "Per pass" colouring.
    shown = dict(re.findall(r'data-key="(coverage\.[a-z0-9.]+)" data-value="([^"]+)"', report.html))
    assert float(shown["coverage.merged"]) == pytest.approx(c.merged, abs=1e-6)
    assert float(shown["coverage.pass.1.only"]) == pytest.approx(c.only[1], abs=1e-6)
    assert named[1] in report.html and 'alt="coverage map"' in report.html
