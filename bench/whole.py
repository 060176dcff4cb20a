"""Whole objects: two passes of the virtual rig (upright, then turned over) merged with no prior, against the truth.

``python -m bench.whole [--width W] [--object bust|vase] [--starts N] [--second-pose P] [--folder DIR]`` (``make bench-whole``):

1. renders the two passes (8 views each, ``W`` × ``3W/4``, upright and ``--second-pose``, default
   upside-down; reused when already in ``DIR``) and runs
   each through ``register`` on its own, and the first through ``fuse`` (the one-pass baseline);
2. aligns the second pass to the first (coarse + pass-level fine, no joint step) and times it; then
   again from ``N`` random orientations of the second pass (each a rotation by 30-180° about a
   random axis and a 50 mm shift): a start succeeds when it lands within 0.1° / 100 µm of the truth;
3. ``p3d merge`` of the two through export, timed (the passes fresh, so: align, fuse, simplify,
   mesh, export);
4. scores the merge: the second pass's placement and every view's pose against the truth
   (``capture.sim.pass_truth``); coverage (truth points within 0.5 mm of the fused cloud) of the
   surface some view of some pass sees lit (the union of the truth's samples) and of the whole
   surface of the object (area-weighted samples of its mesh, base included) for one pass and for
   the merge; the fused cloud's and the trimmed mesh's RMS distance to the true surface; the share
   of the watertight mesh's vertices farther than 3 point spacings from the fused cloud.

Prints the tables with the targets beside the figures (set for the full-resolution rig, 2048 px);
writes ``build/bench/results/whole.json``; exits 1 on a missed target.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from bench.results import ROOT, Results, Target
from capture.sim import capture_sim_session
from capture.sim.params import SimRigParams
from capture.sim.pass_truth import pose_error, true_pass_matrix, true_view_pose
from capture.sim.truth import load_truth
from pipeline import actions
from pipeline.formats.ply import read_ply
from pipeline.merge.align import align_passes
from pipeline.merge.params import AlignParams
from pipeline.merge.passes import PassData, load_pass
from pipeline.merge.run import merge
from pipeline.metrics import SurfaceDistance
from pipeline.register.rigid import rigid, rotation_from_vector
from pipeline.session import Session

COVERAGE_MM = 0.5


def table(title: str, header: list[str], rows: list[list], results: Results) -> None:
    rows = [[str(c) for c in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    print(f"\n{title}")
    print("  ".join(h.ljust(w) for h, w in zip(header, widths)))
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths)))
    results.table(title, header, rows)


def capture_passes(folder: Path, width: int, obj: str, second: str) -> list[Path]:
    out = []
    for k, pose in enumerate(("upright", second)):
        path = folder / f"{obj}-{width}-{pose}"
        if not (path / "views" / "007" / "view.json").is_file():
            import shutil

            shutil.rmtree(path, ignore_errors=True)
            t = time.perf_counter()
            params = SimRigParams.model_validate(
                {
                    "camera_width": width,
                    "camera_height": width * 3 // 4,
                    "views": 8,
                    "object": obj,
                    "object_pose": pose,
                    "seed": 2010 + k,
                }
            )
            capture_sim_session(path, params)
            print(f"rendered {path} in {time.perf_counter() - t:.0f} s", flush=True)
        out.append(path)
    return out


def _rotated(p: PassData, T: np.ndarray) -> PassData:
    return PassData(
        p.name, p.views, p.points, p.normals, p.grey, np.stack([T @ x for x in p.poses]), p.residual_mm, p.skipped
    )


def surface_samples(mesh, count: int, seed: int = 0) -> np.ndarray:
    """(count, 3) points spread evenly by area over the mesh (its whole surface, base included)."""
    import trimesh

    points, _ = trimesh.sample.sample_surface_even(mesh, count, seed=seed)
    return np.asarray(points, dtype=np.float64)


def covered(truth_points: np.ndarray, tree: cKDTree) -> float:
    d, _ = tree.query(truth_points, k=1, distance_upper_bound=COVERAGE_MM, workers=-1)
    return float(np.isfinite(d).mean())


BUNNY = (
    Path(os.environ.get("P3D_EXTERNAL_DATA", ROOT.parent / "shared" / "data" / "external"))
    / "stanford_bunny_range_scans"
)
BUNNY_EXTRA = ("chin", "ear_back", "top2", "top3")


def _scan_normals(points: np.ndarray) -> np.ndarray:
    """PCA normals of a range scan, turned toward its scanner (+z of the scan's own frame)."""
    from pipeline.register import estimate_normals_pca

    n = estimate_normals_pca(points, 12)
    return np.where((n[:, 2] < 0)[:, None], -n, n)


def _ring_residual(
    points: np.ndarray, T: np.ndarray, ring_tree: cKDTree, ring_normals: np.ndarray, within_mm: float
) -> float:
    """RMS point-to-plane distance (mm) of a scan placed by T to the ring, over pairs within ``within_mm``."""
    d, idx = ring_tree.query(points @ T[:3, :3].T + T[:3, 3], k=1, distance_upper_bound=within_mm, workers=-1)
    ok = np.isfinite(d)
    q = ring_tree.data[idx[ok]]
    r = np.einsum("ij,ij->i", points[ok] @ T[:3, :3].T + T[:3, 3] - q, ring_normals[idx[ok]])
    return float(np.sqrt(np.mean(r * r)))


def open3d_module():
    """Open3D when it imports (the ``bench`` extra: ``make bench-venv``), else None."""
    try:
        import open3d
    except ImportError:
        return None
    return open3d


def open3d_pose(
    o3d, scan: np.ndarray, scan_normals: np.ndarray, ring: np.ndarray, ring_normals: np.ndarray, scales, seed: int = 18
) -> np.ndarray:
    """An independent placement of ``scan`` (n, 3) mm onto ``ring`` (m, 3) mm from no prior, by Open3D alone:
    voxel thinning, Open3D's own FPFH, RANSAC on feature matches (mutual filter, edge-length and distance
    checkers), then Open3D's point-to-plane ICP on every point, the distance halving to the finest.

    scales : our alignment's :class:`~pipeline.merge.align.Scales` (the voxel, feature radius, inlier and
    finest distances, all measured on these scans), so both pipelines work at the same lengths.
    Returns the (4, 4) scan → ring matrix.
    """
    reg = o3d.pipelines.registration

    def cloud(points, normals):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
        pc.normals = o3d.utility.Vector3dVector(normals)
        return pc

    src, dst = cloud(scan, scan_normals), cloud(ring, ring_normals)
    voxel = scales.voxel_mm
    small = [c.voxel_down_sample(voxel) for c in (src, dst)]
    feature = [
        reg.compute_fpfh_feature(c, o3d.geometry.KDTreeSearchParamHybrid(radius=scales.feature_radius_mm, max_nn=100))
        for c in small
    ]
    o3d.utility.random.seed(seed)
    coarse = reg.registration_ransac_based_on_feature_matching(
        small[0],
        small[1],
        feature[0],
        feature[1],
        True,
        scales.inlier_mm,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(scales.inlier_mm)],
        reg.RANSACConvergenceCriteria(1_000_000, 0.9999),
    )
    T = np.asarray(coarse.transformation)
    for distance in scales.schedule():
        T = np.asarray(
            reg.registration_icp(
                src,
                dst,
                distance,
                T,
                reg.TransformationEstimationPointToPlane(),
                reg.ICPConvergenceCriteria(relative_fitness=1e-7, relative_rmse=1e-7, max_iteration=60),
            ).transformation
        )
    return T


def bunny_table(results: Results) -> None:
    """The Stanford bunny: the six ring scans (placed by bun.conf) as one pass; each other scan added
    from the identity; its pose against bun.conf's, and its residual against the ring with each; and,
    when Open3D is installed, an independent placement by Open3D (global + ICP) against both."""
    from pipeline.importers.stanford_bunny import RING, bunny_conf_poses, load_bunny_scan

    if not (BUNNY / "bun.conf").is_file():
        print(f"\nbunny: {BUNNY} is missing (set P3D_EXTERNAL_DATA); its table is left out")
        return
    conf = bunny_conf_poses(BUNNY)
    scans = {name: load_bunny_scan(name, BUNNY) for name in (*RING, *BUNNY_EXTRA)}
    normals = {name: _scan_normals(p) for name, p in scans.items()}
    ring = PassData(
        "ring",
        list(range(len(RING))),
        [scans[n] for n in RING],
        [normals[n] for n in RING],
        [None] * len(RING),
        np.stack([conf[n] for n in RING]),
        float("nan"),
        {},
    )
    ring_pts, ring_nrm = ring.object_frame()
    ring_tree = cKDTree(ring_pts)
    o3d = open3d_module()
    if o3d is None:
        print("\nbunny: Open3D is not installed (make bench-venv), so its column is left out", flush=True)
    rows, worst, worst_o3d = [], (0.0, 0.0), (0.0, 0.0)
    for name in BUNNY_EXTRA:
        extra = PassData(name, [0], [scans[name]], [normals[name]], [None], np.eye(4)[None], float("nan"), {})
        t = time.perf_counter()
        r = align_passes([ring, extra], AlignParams(joint=False))
        s = time.perf_counter() - t
        m = r.passes[1].matrix
        if m is None:
            rows.append([name, "left out", r.passes[1].reason, "", "", "", "", "", f"{s:.1f}", ""])
            worst = (float("inf"), float("inf"))
            continue
        deg, um = pose_error(m, conf[name], scans[name])
        worst = (max(worst[0], deg), max(worst[1], um / 1e3))
        within = r.scales.fine_mm
        ours, theirs = (_ring_residual(scans[name], T, ring_tree, ring_nrm, within) for T in (m, conf[name]))
        o3d_cols = ["not installed", "", ""]
        if o3d is not None:
            t = time.perf_counter()
            T3 = open3d_pose(o3d, scans[name], normals[name], ring_pts, ring_nrm, r.scales)
            s3 = time.perf_counter() - t
            vs_ours, vs_conf = pose_error(T3, m, scans[name]), pose_error(T3, conf[name], scans[name])
            worst_o3d = (max(worst_o3d[0], vs_ours[0]), max(worst_o3d[1], vs_ours[1] / 1e3))
            o3d_cols = [
                f"{vs_ours[0]:.3f} / {vs_ours[1] / 1e3:.3f}",
                f"{vs_conf[0]:.3f} / {vs_conf[1] / 1e3:.3f}",
                f"{s3:.1f}",
            ]
        rows.append(
            [
                name,
                f"{len(scans[name]):,}",
                f"{deg:.3f}",
                f"{um / 1e3:.3f}",
                *o3d_cols[:2],
                f"{ours * 1e3:.1f}",
                f"{theirs * 1e3:.1f}",
                f"{s:.1f}",
                o3d_cols[2],
            ]
        )
    rows.append(["target", "", "≤ 0.5", "≤ 0.5", "≤ 0.5 / 0.5", "", "≤ bun.conf's", "", "", ""])
    results.figure("bunny_worst_deg", worst[0])
    results.figure("bunny_worst_mm", worst[1])
    if o3d is not None:
        results.figure("bunny_open3d_vs_ours_worst_deg", worst_o3d[0])
        results.figure("bunny_open3d_vs_ours_worst_mm", worst_o3d[1])
        results.figure("open3d_version", o3d.__version__)
        results.targets += [
            Target("bunny_open3d_vs_ours_worst_deg", "<=", 0.5),
            Target("bunny_open3d_vs_ours_worst_mm", "<=", 0.5),
        ]
    table(
        "Stanford bunny: the ring (bun000 … bun315, bun.conf poses) as one pass, each scan added from the identity",
        [
            "scan",
            "points",
            "vs bun.conf °",
            "vs bun.conf mm",
            "Open3D vs ours ° / mm",
            "Open3D vs bun.conf ° / mm",
            "residual to the ring, ours µm",
            "with bun.conf µm",
            "s",
            "Open3D s",
        ],
        rows,
        results,
    )


def facing_lit(fixed: Path, sessions: list[Path], max_incidence_deg: float = 75.0) -> np.ndarray:
    """The union of the passes' lit-and-visible truth samples that face both devices within
    ``max_incidence_deg`` (as the README's completeness counts), in the fixed pass's frame, (n, 3) mm."""
    from pipeline.geometry import incidence_cosine

    cos_min = np.cos(np.deg2rad(max_incidence_deg))
    out = []
    for path in sessions:
        truth = load_truth(path)
        M = true_pass_matrix(fixed, path)
        pose = truth.calibration.projector_from_camera
        projector_in_camera = -pose.R_array.T @ pose.t_array
        for i, v in enumerate(truth.views):
            if v is None:
                continue
            T = true_view_pose(fixed, path, i)
            pts = v.points.astype(np.float64) @ M[:3, :3].T + M[:3, 3]
            nrm = v.normals.astype(np.float64) @ M[:3, :3].T
            cam, proj = T[:3, 3], T[:3, :3] @ projector_in_camera + T[:3, 3]
            ok = (incidence_cosine(pts, nrm, cam) >= cos_min) & (incidence_cosine(pts, nrm, proj) >= cos_min)
            out.append(pts[ok])
    return np.concatenate(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=1024)
    ap.add_argument("--object", default="bust")
    ap.add_argument("--starts", type=int, default=20)
    ap.add_argument("--second-pose", default="upside-down", help="the second pass's object pose (capture.sim.poses)")
    ap.add_argument("--folder", type=Path, default=ROOT / "build" / "bench" / "whole")
    ap.add_argument("--only-bunny", action="store_true", help="only the Stanford bunny's table")
    args = ap.parse_args(argv)
    res_text = f"{args.width}x{args.width * 3 // 4}"
    results = Results(
        "whole",
        "make bench-whole",
        [
            Target("pass_rotation_deg", "<=", 0.01),
            Target("pass_translation_um", "<=", 10.0),
            Target("starts_failed", "<=", 0),
            Target("coverage_lit_pct", ">=", 99.0),
            Target("fused_rms_um", "<=", 15.0),
            Target("mesh_rms_um", "<=", 30.0),
            Target("mesh_far_pct", "<=", 0.5),
            Target("align_s", "<=", 10.0),
            Target("merge_s", "<=", 90.0),
        ],
    )
    results.figure("resolution", res_text)
    if args.only_bunny:
        results.targets = [Target("bunny_worst_deg", "<=", 0.5), Target("bunny_worst_mm", "<=", 0.5)]
        bunny_table(results)
        return results.finish()
    results.targets += [Target("bunny_worst_deg", "<=", 0.5), Target("bunny_worst_mm", "<=", 0.5)]
    bunny_table(results)
    args.folder.mkdir(parents=True, exist_ok=True)
    a_path, b_path = capture_passes(args.folder, args.width, args.object, args.second_pose)
    t = time.perf_counter()
    for p in (a_path, b_path):
        actions.run(p, ["decode", "cloud", "register"])
    actions.run(a_path, ["fuse"])
    print(f"passes processed through register in {time.perf_counter() - t:.1f} s", flush=True)

    a, b = load_pass(Session(a_path), "a"), load_pass(Session(b_path), "b")
    true = true_pass_matrix(a_path, b_path)
    b_points = b.object_frame(stride=20)[0]

    # -- alignment alone, then from random starts ------------------------------------------
    t = time.perf_counter()
    alone = align_passes([a, b], AlignParams(joint=False))
    align_s = time.perf_counter() - t
    assert alone.passes[1].matrix is not None, alone.passes[1].reason
    rot0, um0 = pose_error(alone.passes[1].matrix, true, b_points)
    rng = np.random.default_rng(18)
    start_rows, failed, worst = [], 0, (0.0, 0.0)
    for n in range(args.starts):
        axis = rng.normal(size=3)
        shift = rng.normal(size=3)
        start = rigid(
            rotation_from_vector(axis / np.linalg.norm(axis) * np.deg2rad(rng.uniform(30, 180))),
            shift / np.linalg.norm(shift) * 50.0,
        )
        t = time.perf_counter()
        r = align_passes([a, _rotated(b, start)], AlignParams(joint=False))
        s = time.perf_counter() - t
        m = r.passes[1].matrix
        if m is None:
            failed += 1
            start_rows.append([n, "left out", r.passes[1].reason, "", f"{s:.1f}"])
            continue
        deg, um = pose_error(m @ start, true, b_points)
        ok = deg <= 0.1 and um <= 100.0
        failed += not ok
        if ok:
            worst = (max(worst[0], deg), max(worst[1], um))
        start_rows.append([n, "ok" if ok else "WRONG", f"{deg:.4f}", f"{um:.1f}", f"{s:.1f}"])
    results.figure("starts", args.starts)
    results.figure("starts_failed", failed)
    results.figure("align_s", align_s)
    table(
        f"Second pass from {args.starts} random orientations ({res_text}; success: within 0.1° / 100 µm of the truth)",
        ["start", "result", "rotation °", "translation µm", "s"],
        start_rows,
        results,
    )

    # -- the whole merge ----------------------------------------------------------------------
    out = args.folder / f"{args.object}-{args.width}-merge-{args.second_pose}"
    t = time.perf_counter()
    merge(out, [a_path, b_path], stop="export", force=True)
    merge_s = time.perf_counter() - t
    results.figure("merge_s", merge_s)
    doc = json.loads((out / "work" / "align" / "alignment.json").read_text())
    rot, um = pose_error(np.asarray(doc["passes"][1]["matrix"]), true, b_points)
    results.figure("pass_rotation_deg", rot)
    results.figure("pass_translation_um", um)
    view_worst = (0.0, 0.0)
    for k, (path, data) in enumerate(((a_path, a), (b_path, b))):
        for v in doc["passes"][k]["views"]:
            pts = data.points[data.views.index(v["index"])][::20]
            deg, vum = pose_error(np.asarray(v["matrix"]), true_view_pose(a_path, path, v["index"]), pts)
            view_worst = (max(view_worst[0], deg), max(view_worst[1], vum))
    results.figure("view_rotation_deg_worst", view_worst[0])
    results.figure("view_translation_um_worst", view_worst[1])
    joint = doc["joint"]
    table(
        f"Pass alignment against the truth ({res_text}, {args.object}, upright + {args.second_pose}, 8 views each)",
        ["what", "rotation °", "translation µm", "target"],
        [
            ["coarse + pass-level fine (no joint step)", f"{rot0:.4f}", f"{um0:.1f}", ""],
            ["after the joint refinement: the second pass", f"{rot:.4f}", f"{um:.1f}", "≤ 0.01° / ≤ 10 µm"],
            [
                "after the joint refinement: worst view of both passes",
                f"{view_worst[0]:.4f}",
                f"{view_worst[1]:.1f}",
                "",
            ],
            [
                "seam RMS: pairs within passes / across passes (µm)",
                f"{joint['within_rms_mm']['after'] * 1e3:.1f}",
                f"{joint['across_rms_mm']['after'] * 1e3:.1f}",
                "across ≈ within",
            ],
            ["time: coarse + fine of two passes (s)", f"{align_s:.1f}", "", "≤ 10 s"],
            ["time: whole merge, align → exports (s)", f"{merge_s:.1f}", "", "≤ 90 s"],
            [
                "starts that failed",
                f"{failed} of {args.starts}",
                f"worst success {worst[0]:.4f}° / {worst[1]:.1f} µm",
                "0",
            ],
        ],
        results,
    )

    # -- coverage and accuracy --------------------------------------------------------------
    truth_a = load_truth(a_path)
    mesh = truth_a.mesh()
    lit = []
    for path in (a_path, b_path):
        M = true_pass_matrix(a_path, path)
        for v in load_truth(path).views:
            if v is not None:
                lit.append(v.points.astype(np.float64) @ M[:3, :3].T + M[:3, 3])
    lit_all = np.concatenate(lit)
    lit_a = np.concatenate(lit[:8])
    whole = surface_samples(mesh, 200_000)
    fused = read_ply(out / "work" / "fuse" / "fused.ply")["points"]
    one = read_ply(a_path / "work" / "fuse" / "fused.ply")["points"]
    tree_m, tree_1 = cKDTree(fused), cKDTree(one)
    seen_tree = cKDTree(lit_all)
    seeable = covered(whole, seen_tree)
    cov = {
        "merge_lit": covered(lit_all, tree_m),
        "one_lit": covered(lit_all, tree_1),
        "merge_whole": covered(whole, tree_m),
        "one_whole": covered(whole, tree_1),
        "one_own_lit": covered(lit_a, tree_1),
    }
    facing = facing_lit(a_path, [a_path, b_path])
    cov["merge_facing"], cov["one_facing"] = covered(facing, tree_m), covered(facing, tree_1)
    results.figure("coverage_lit_pct", 100 * cov["merge_lit"])
    results.figure("coverage_lit_facing_pct", 100 * cov["merge_facing"])
    results.figure("coverage_whole_merge_pct", 100 * cov["merge_whole"])
    results.figure("coverage_whole_one_pct", 100 * cov["one_whole"])
    results.figure("coverage_whole_seeable_pct", 100 * seeable)
    surface = SurfaceDistance(mesh.vertices, mesh.faces)
    d_fused, _ = surface(fused)
    d_one, _ = surface(one)
    trimmed = read_ply(out / "work" / "mesh" / "trimmed.ply")["points"]
    d_mesh, _ = surface(trimmed)
    closed = read_ply(out / "work" / "mesh" / "mesh.ply")["points"]
    spacing = json.loads((out / "work" / "fuse" / "stage.stamp.json").read_text())["metrics"]["spacing_mm"]
    far, _ = tree_m.query(closed, k=1, workers=-1)
    far_pct = 100 * float(np.mean(far > 3 * spacing))
    rms = lambda d: float(np.sqrt(np.mean(d * d)) * 1e3)  # noqa: E731
    results.figure("fused_rms_um", rms(d_fused))
    results.figure("fused_rms_one_um", rms(d_one))
    results.figure("mesh_rms_um", rms(d_mesh))
    results.figure("mesh_far_pct", far_pct)
    # The merge's report (OUT/report.html) measures its coverage with no truth: the merged mesh's surface
    # within 3 spacings of each pass's points, and of any pass's.
    from pipeline.report_html import ReportOptions, write_report

    t = time.perf_counter()
    _, page = write_report(out, options=ReportOptions())
    report_s = time.perf_counter() - t
    rc = page.coverage
    results.figure("report_coverage_alone_pct", " / ".join(f"{100 * a:.2f}" for a in rc.alone))
    results.figure("report_coverage_merged_pct", round(100 * rc.merged, 2))
    results.figure("report_s", report_s)
    table(
        f"Coverage and accuracy ({res_text}; covered: truth points within {COVERAGE_MM} mm of the fused cloud)",
        ["what", "one pass (upright)", "merge", "target"],
        [
            [
                "lit-and-visible surface of both passes' views (%)",
                f"{100 * cov['one_lit']:.1f}",
                f"{100 * cov['merge_lit']:.2f}",
                "≥ 99 %",
            ],
            [
                "… of it, the part within 75° of both devices (%)",
                f"{100 * cov['one_facing']:.1f}",
                f"{100 * cov['merge_facing']:.2f}",
                "",
            ],
            [
                "the whole outer surface, base included (%)",
                f"{100 * cov['one_whole']:.1f}",
                f"{100 * cov['merge_whole']:.1f}",
                f"(the views can see {100 * seeable:.1f} %)",
            ],
            ["fused cloud: RMS to the true surface (µm)", f"{rms(d_one):.1f}", f"{rms(d_fused):.1f}", "≤ 15 µm"],
            ["trimmed mesh: RMS to the true surface (µm)", "", f"{rms(d_mesh):.1f}", "≤ 30 µm"],
            [
                f"watertight mesh: vertices > 3 spacings ({3 * spacing:.2f} mm) from data (%)",
                "",
                f"{far_pct:.2f}",
                "≤ 0.5 %",
            ],
            [
                f"the report (no truth): the merged mesh's area within {rc.radius_mm:.2f} mm of the pass(es) (%)",
                " / ".join(f"{100 * a:.1f}" for a in rc.alone),
                f"{100 * rc.merged:.1f}",
                f"(per pass alone; report in {report_s:.1f} s)",
            ],
        ],
        results,
    )
    return results.finish()


if __name__ == "__main__":
    sys.exit(main())
