"""Registration accuracy: the virtual rig against its truth, and the Stanford bunny against bun.conf.

``python -m bench.registration SESSION``: per view rotation and translation error of the register
stage against the virtual rig's true poses.

``python -m bench.registration --bunny [STARTS]``: the six ring scans of the Stanford bunny
registered (free mode) from STARTS (default 8) starts, each the bun.conf poses perturbed by 5°
and 5 mm in random directions. Prints per scan: the distance of the solution to bun.conf, its
spread over the starts (repeatability), and the mean pair residual of our poses and of
bun.conf's; then, per scan, the direction in which ours and bun.conf differ and how weakly the
data constrain that direction (the smallest eigenvalues of the point-to-plane normal matrix).

``python -m bench.registration --bunny-open3d [STARTS]``: an independent second opinion on the
same ring (Open3D, a benchmark-only extra, ``pip install .[bench]``). First bun.conf's pose
convention against its alternatives (R or Rᵀ, the inverse or not, quaternion (x, y, z, w) or
(w, x, y, z)), each scored by how well the scans then overlap. Then Open3D's own pipeline: its
normals (radius 2 mm, at most 30 neighbours), point-to-plane ``registration_icp`` for each ring
pair over the same schedule (20 → 1 mm, every point), and its multiway pose-graph optimisation
(Levenberg-Marquardt, loop closure bun315 → bun000, bun000 fixed), from bun.conf and from the
STARTS (default 8) perturbed starts of ``--bunny``; also with Open3D's Tukey kernel (0.5 mm,
from bun.conf only: a fixed width that small loses the coarse levels from 5° off).
Prints per scan the distance of Open3D's poses to bun.conf and to ours (rotation °, translation
mm), and every ring pair's residual at bun.conf's, our and Open3D's poses, by one common measure
(:class:`PairFit`: every point of both scans, both ways, the nearest point within 1 mm, RMS
point-to-plane) and by our stage's (rim rule, normal test, as in ``--bunny``).

``python -m bench.registration --bunny-variants``: our registration from the first perturbed
start of ``--bunny`` with what bun.conf's authors may have done differently: every point instead
of samples, each scan's range-image border trimmed by 2 to 12 pixels (range-scan edges curl), a
finer last level, wider PCA normals, other robust weights; per scan the distance to bun.conf.
Then Open3D's multiway from bun.conf itself over the levels 2 → 1 mm, untrimmed and trimmed by
8 pixels (with the coarse levels, even from bun.conf, Open3D loses the trimmed pair 090-180:
bun180 ends 58° away).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from capture.sim.truth import load_truth
from pipeline import actions
from pipeline.formats.ply import read_ply
from pipeline.geometry import object_from_camera, transform
from pipeline.importers.stanford_bunny import (
    CONF_CONVENTIONS,
    RING,
    RING_PAIRS,
    bunny_conf_lines,
    bunny_conf_poses,
    load_bunny_scan,
)
from pipeline.measure.pair_fit import PairFit

ROOT = Path(__file__).resolve().parent.parent
BUNNY = ROOT.parent / "shared" / "data" / "external" / "stanford_bunny_range_scans"
#: Lever (mm) that turns a rotation (radians) into a length: about the bunny's radius.
LEVER = 50.0


def registration_errors(session: Path) -> tuple[list[dict], float]:
    """Run register; per view the angle of R_est·R_trueᵀ (°) and the RMS displacement of the
    view's own points between estimated and true pose (µm). Also the stage's time (s)."""
    t = time.perf_counter()
    actions.run(session, ["decode", "cloud", "register"])
    seconds = time.perf_counter() - t
    truth = load_truth(session)
    tt = truth.calibration.turntable
    assert tt is not None  # the virtual rig's calibration always has its turntable
    poses = json.loads((session / "work" / "register" / "poses.json").read_text())["views"]
    rows = []
    for entry in poses:
        i = entry["index"]
        if entry.get("excluded"):
            rows.append(
                {
                    "view": i,
                    "status": "excluded",
                    "rotation_deg": float("nan"),
                    "translation_um": float("nan"),
                    "reported_error_deg": float(entry["angle_reported_deg"] - truth.true_angles_deg[i]),
                }
            )
            continue
        est = np.asarray(entry["matrix"])
        true = object_from_camera(tt.origin_array, tt.axis_array, truth.true_angles_deg[i])
        dR = est[:3, :3] @ true[:3, :3].T
        angle = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
        pts = read_ply(session / "work" / "cloud" / f"view-{i:03d}.ply")["points"]
        disp = np.sqrt(np.mean(np.sum((transform(est, pts) - transform(true, pts)) ** 2, axis=1)))
        rows.append(
            {
                "view": i,
                "status": entry["status"],
                "rotation_deg": float(angle),
                "translation_um": float(disp * 1e3),
                "reported_error_deg": float(entry["angle_reported_deg"] - truth.true_angles_deg[i]),
            }
        )
    return rows, seconds


# -- the Stanford bunny (read by pipeline.importers.stanford_bunny) ----------------------------


def perturbed(true: np.ndarray, rng: np.random.Generator, degrees: float = 5.0, mm: float = 5.0) -> np.ndarray:
    """Poses (N, 4, 4): every pose but the first moved by ``degrees`` and ``mm`` in random directions."""
    from pipeline.register.rigid import rigid, rotation_from_vector

    start = true.copy()
    for k in range(1, len(true)):
        turn, shift = rng.normal(size=3), rng.normal(size=3)
        start[k] = (
            rigid(
                rotation_from_vector(turn / np.linalg.norm(turn) * np.deg2rad(degrees)),
                shift / np.linalg.norm(shift) * mm,
            )
            @ true[k]
        )
    return start


#: The parameter sets compared (free mode, the bunny's schedule): the old 12-step cap, the
#: defaults, and Tukey's weight, which the test uses.
BUNNY_SETTINGS: dict[str, dict[str, Any]] = {
    "huber, 12 steps (old default)": {"iterations": 12},
    "huber, 50 steps (default)": {},
    "tukey, 50 steps": {"robust": "tukey", "robust_k": 4.685, "iterations": 50},
}


def bunny_params(**changes):
    from pipeline.register import RegisterParams

    return RegisterParams(mode="free", distances_mm=[20.0, 10.0, 5.0, 2.0, 1.0], global_from_mm=2.0, **changes)


def weak_directions(scans, samples, poses, pairs, view: int, params) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (6,) and eigenvectors (6, 6) of the point-to-plane normal matrix of one
    view's twist (the others held), at ``poses``: small eigenvalues are directions the data
    constrain weakly (a patch that can slide). Twists are taken about the view's centroid, their
    rotation scaled by :data:`LEVER` (mm at that lever) so all six are lengths."""
    from pipeline.register.adjust import _all_matches

    min_cos = float(np.cos(np.deg2rad(params.max_normal_angle_deg)))
    found = _all_matches(scans, samples, poses, [p for p in pairs if view in p], 1.0, min_cos)
    centre = transform(poses[view], scans[view].points).mean(axis=0)
    H = np.zeros((6, 6))
    for _, _, m in found:
        P = m.P - centre
        J = np.concatenate([np.cross(P, m.N) / LEVER, m.N], axis=1)
        H += J.T @ J
    vals, vecs = np.linalg.eigh(H)
    return vals, vecs


def bunny(starts: int = 8) -> int:
    """The ring from perturbed starts (module docstring); the first setting's figures go to
    ``build/bench/results/bunny.json``; returns 1 when they miss the issue's targets."""
    from bench.results import Results, Target
    from pipeline.register import Scan, register_views
    from pipeline.register.adjust import match_stats
    from pipeline.register.rigid import displacement_rms, invert, rotation_angle_deg, twist_between

    conf = bunny_conf_poses(BUNNY)
    points = [load_bunny_scan(n, BUNNY) for n in RING]
    scans = [Scan.build(p) for p in points]
    true = np.stack([conf[n] for n in RING])
    every = [s.sample(10**6, np.random.default_rng(0)) for s in scans]
    print(
        f"Stanford bunny ring, {starts} starts 5° / 5 mm off bun.conf (the same starts for every setting); "
        "seconds per registration on this machine (2 shared cores: noisy)"
    )
    print(
        f"{'setting':28} {'s':>5} {'failed':>6} {'worst vs bun.conf ° / mm':>25} {'spread over starts ° / mm':>26}"
        f" {'mean pair RMS µm':>16}"
    )
    results = Results(
        "bunny",
        "python -m bench.registration --bunny",
        [Target("conf_rotation_deg", "<=", 0.1), Target("conf_translation_mm", "<=", 0.2)],
    )
    for number, (label, changes) in enumerate(BUNNY_SETTINGS.items()):
        params = bunny_params(**changes)
        rng = np.random.default_rng(1)
        solutions, seconds = [], []
        for _ in range(starts):
            t = time.perf_counter()
            reg = register_views(scans, perturbed(true, rng), params)
            seconds.append(time.perf_counter() - t)
            solutions.append(reg.poses)
        pairs = [(p.i, p.j) for p in reg.pairs if p.accepted]
        rot = np.array(
            [[rotation_angle_deg(S[k][:3, :3] @ true[k][:3, :3].T) for k in range(len(RING))] for S in solutions]
        )
        tr = np.array([[displacement_rms(S[k], true[k], points[k]) for k in range(len(RING))] for S in solutions])
        # A start "fails" when it ends more than 1° from bun.conf; the spread is over the others.
        good = rot.max(axis=1) < 1.0
        ref = solutions[int(np.flatnonzero(good)[0])] if good.any() else solutions[0]
        spread_r = max(
            rotation_angle_deg(S[k][:3, :3] @ ref[k][:3, :3].T)
            for S, g in zip(solutions, good)
            if g
            for k in range(len(RING))
        )
        spread_t = max(
            displacement_rms(S[k], ref[k], points[k]) for S, g in zip(solutions, good) if g for k in range(len(RING))
        )
        stats, _ = match_stats(scans, every, ref, pairs, 1.0, params)
        print(
            f"{label:28} {np.median(seconds):5.1f} {int((~good).sum()):>3}/{starts:<2} "
            f"{rot[good].max():13.3f} / {tr[good].max():.3f}     {spread_r:13.5f} / {spread_t:.5f}"
            f" {np.mean([r for _, r in stats.values()]) * 1e3:16.2f}"
        )
        if number == 0:  # the README's: the first setting
            for key, value in (
                ("setting", label),
                ("spread_deg", spread_r),
                ("spread_mm", spread_t),
                ("conf_rotation_deg", rot[good].max()),
                ("conf_translation_mm", tr[good].max()),
                ("failed_starts", int((~good).sum())),
                ("starts", starts),
            ):
                results.figure(key, value)
    print(f"\nper scan, {label}: worst over the starts against bun.conf (° / mm)")
    print("  " + ", ".join(f"{n} {rot[good][:, k].max():.3f} / {tr[good][:, k].max():.3f}" for k, n in enumerate(RING)))
    for name, poses in (("ours", ref), ("bun.conf", true)):
        stats, _ = match_stats(scans, every, poses, pairs, 1.0, params)
        print(
            f"pair RMS at 1 mm, {name:8}: "
            + ", ".join(f"{RING[i][3:]}-{RING[j][3:]} {r * 1e3:.1f} µm ({o:.0%})" for (i, j), (o, r) in stats.items())
            + f"; mean {np.mean([r for _, r in stats.values()]) * 1e3:.2f} µm"
        )
    print(
        "where ours and bun.conf differ, against how weakly the data constrain it "
        f"(normal-matrix eigenvalues, rotations at {LEVER:.0f} mm):"
    )
    for k in range(1, len(RING)):
        vals, vecs = weak_directions(scans, every, ref, pairs, k, params)
        centre = transform(ref[k], points[k]).mean(axis=0)
        xi = twist_between(true[k], ref[k])  # the difference, as a twist about the scan's centroid
        d = np.concatenate([xi[:3], xi[3:] + np.cross(xi[:3], centre)]) * np.array([LEVER] * 3 + [1.0] * 3)
        coeff = vecs.T @ (d / np.linalg.norm(d)) if np.linalg.norm(d) else np.zeros(6)
        rel = invert(ref[k]) @ true[k]
        print(
            f"  {RING[k]}: {rotation_angle_deg(rel[:3, :3]):.3f}°, |Δ| {np.linalg.norm(d):.3f} mm at the lever;"
            f" eigenvalues {' '.join(f'{v:.3g}' for v in vals)}; share of Δ² along the two weakest "
            f"{np.sum(coeff[:2] ** 2):.0%}, the weakest {coeff[0] ** 2:.0%}"
        )
    return results.finish()


# -- a second opinion: Open3D, and bun.conf's convention ----------------------------------


def open3d_multiway(
    points: list[np.ndarray], start: np.ndarray, distances=(20.0, 10.0, 5.0, 2.0, 1.0), kernel: float | None = None
) -> np.ndarray:
    """Open3D's multiway registration of a ring of scans; returns scan→world poses (N, 4, 4), mm.

    points : list of N (n_k, 3) mm; start : (N, 4, 4) starting poses, the first kept fixed.
    Each ring pair (i, i+1) and the closing pair (N-1, 0): point-to-plane ``registration_icp``
    of i+1 onto i from the starting relative pose, over ``distances`` (at most 50 steps a level,
    Open3D's convergence test), with Open3D's normals. Then Open3D's pose graph (odometry edges,
    the closing pair as an uncertain loop-closure edge, information matrices at the finest
    distance), optimised by Levenberg-Marquardt with bun000 as the reference node. ``kernel``: the
    width (mm) of Open3D's Tukey kernel for the ICP (None: least squares).
    """
    import open3d as o3d

    from pipeline.register.rigid import invert

    reg = o3d.pipelines.registration
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    clouds = []
    for p in points:
        c = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
        c.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.0, max_nn=30))
        clouds.append(c)
    estimation = reg.TransformationEstimationPointToPlane(*([reg.TukeyLoss(kernel)] if kernel else []))
    n = len(points)
    graph, rel = reg.PoseGraph(), {}
    for i, j in [(k, (k + 1) % n) for k in range(n)]:
        T = invert(start[i]) @ start[j]  # scan j's frame → scan i's
        for d in distances:
            T = reg.registration_icp(
                clouds[j], clouds[i], d, T, estimation, reg.ICPConvergenceCriteria(max_iteration=50)
            ).transformation
        rel[i, j] = T
        info = reg.get_information_matrix_from_point_clouds(clouds[j], clouds[i], distances[-1], T)
        graph.edges.append(reg.PoseGraphEdge(j, i, T, info, uncertain=(j == 0)))
    pose = start[0].copy()  # the nodes start at the pairs composed from the first (Open3D's odometry)
    graph.nodes.append(reg.PoseGraphNode(pose))
    for k in range(1, n):
        pose = pose @ rel[k - 1, k]
        graph.nodes.append(reg.PoseGraphNode(pose))
    reg.global_optimization(
        graph,
        reg.GlobalOptimizationLevenbergMarquardt(),
        reg.GlobalOptimizationConvergenceCriteria(),
        reg.GlobalOptimizationOption(
            max_correspondence_distance=distances[-1],
            edge_prune_threshold=0.25,
            preference_loop_closure=1.0,
            reference_node=0,
        ),
    )
    return np.stack([np.asarray(node.pose) for node in graph.nodes])


def _distance(A: np.ndarray, B: np.ndarray, points: list[np.ndarray]) -> np.ndarray:
    """(N, 2) per scan: rotation angle of A·Bᵀ (°) and RMS displacement of its points (mm)."""
    from pipeline.register.rigid import displacement_rms, rotation_angle_deg

    return np.array(
        [[rotation_angle_deg(a[:3, :3] @ b[:3, :3].T), displacement_rms(a, b, p)] for a, b, p in zip(A, B, points)]
    )


def _row(label: str, d: np.ndarray) -> str:
    return f"  {label:40}" + "".join(f" {r:6.3f} / {m:5.3f}" for r, m in d[1:])


def bunny_open3d(starts: int = 8) -> None:
    import open3d as o3d
    from scipy.spatial import cKDTree

    from pipeline.register import Scan, register_views
    from pipeline.register.adjust import match_stats

    names = RING
    points = [load_bunny_scan(n, BUNNY) for n in names]
    fit = PairFit(points)
    lines = bunny_conf_lines(BUNNY)
    header = "".join(f" {n:>14}" for n in names[1:])

    print(
        "bun.conf's convention: each reading's ring pairs at ≤ 1 mm (PairFit, mean over the 6 pairs) and the "
        "median distance (mm) of each scan to the union of the other five"
    )
    for label, make in CONF_CONVENTIONS.items():
        poses = np.stack([make(*lines[n]) for n in names])
        stats = fit(poses)
        world = [p @ T[:3, :3].T + T[:3, 3] for p, T in zip(points, poses)]
        med = [
            np.median(cKDTree(np.concatenate(world[:k] + world[k + 1 :])).query(world[k], workers=-1)[0])
            for k in range(len(names))
        ]
        print(
            f"  {label:42} matched {np.mean([o for o, _ in stats.values()]):5.1%}, RMS "
            f"{np.nanmean([r for _, r in stats.values()]) * 1e3:5.0f} µm; median " + " ".join(f"{m:.2f}" for m in med)
        )

    conf = bunny_conf_poses(BUNNY)
    true = np.stack([conf[n] for n in names])
    scans = [Scan.build(p) for p in points]
    params = bunny_params()
    rng = np.random.default_rng(1)
    begin = [true] + [perturbed(true, rng) for _ in range(starts)]  # the same starts as --bunny
    t = time.process_time()
    ours = [register_views(scans, S.copy(), params).poses for S in begin[1:]]
    ours_s = (time.process_time() - t) / starts
    t = time.process_time()
    runs = [open3d_multiway(points, S) for S in begin]
    o3d_s = (time.process_time() - t) / len(begin)
    t = time.process_time()
    tukey = open3d_multiway(points, true, kernel=0.5)  # a robust kernel changes little (from bun.conf only)
    tukey_s = time.process_time() - t

    print(
        f"\nOpen3D {o3d.__version__} multiway against ours (Huber, the default), from bun.conf and from "
        f"{starts} starts 5° / 5 mm off it; per scan rotation ° / translation mm; a start fails when it ends > 1° from bun.conf"
    )
    print(f"  {'':40}{header}")
    ours_spread = max(_distance(S, ours[0], points)[:, 0].max() for S in ours)
    print(
        _row("ours vs bun.conf", _distance(ours[0], true, points))
        + f"   {ours_s:.1f} CPU s a run; every start within {ours_spread:.5f}° of the first"
    )
    far = [_distance(S, true, points) for S in runs]
    good = [k for k, d in enumerate(far) if d[:, 0].max() < 1.0]
    print(_row("Open3D from bun.conf, vs bun.conf", far[0]) + f"   {o3d_s:.1f} CPU s a run")
    print(_row("Open3D from bun.conf, vs ours", _distance(runs[0], ours[0], points)))
    worst = np.max([far[k] for k in good if k > 0], axis=0) if len(good) > 1 else far[0]
    spread = max(_distance(runs[k], runs[0], points)[:, 0].max() for k in good)
    print(
        _row("Open3D, worst start that did not fail", worst)
        + f"   failed {sum(1 for k in range(1, len(runs)) if k not in good)}/{starts}"
        + "".join(f" (start {k}: {far[k][:, 0].max():.0f}° off)" for k in range(1, len(runs)) if k not in good)
        + f"; the others within {spread:.5f}° of the run from bun.conf"
    )
    print(_row("Open3D Tukey 0.5 mm, vs bun.conf", _distance(tukey, true, points)) + f"   {tukey_s:.1f} CPU s")
    print(_row("Open3D Tukey 0.5 mm, vs ours", _distance(tukey, ours[0], points)))

    every = [s.sample(10**6, np.random.default_rng(0)) for s in scans]
    sets = {"bun.conf": true, "ours": ours[0], "Open3D": runs[0], "Open3D, Tukey": tukey}
    print("\nring pairs at ≤ 1 mm, RMS µm: PairFit (every point, no rules) | our stage's measure (--bunny)")
    print(
        f"  {'poses':14}"
        + "".join(f" {names[i][3:] + '-' + names[j][3:]:>11}" for i, j in RING_PAIRS)
        + f" {'mean':>13}"
    )
    for label, poses in sets.items():
        a = fit(poses)
        b, _ = match_stats(scans, every, poses, RING_PAIRS, 1.0, params)
        print(
            f"  {label:14}"
            + "".join(f" {a[p][1] * 1e3:5.0f} | {b[p][1] * 1e3:3.0f}" for p in RING_PAIRS)
            + f"   {np.mean([r for _, r in a.values()]) * 1e3:5.1f} | "
            f"{np.mean([r for _, r in b.values()]) * 1e3:5.1f}"
        )


#: --bunny-variants: what bun.conf's authors may have done differently, as (scan trim in pixels,
#: Scan.build's PCA neighbours, RegisterParams changes on top of bunny_params).
BUNNY_VARIANTS = {
    "ours (default)": (0, 12, {}),
    "every point (no samples)": (0, 12, {"sample_points": 10**6, "pair_sample_points": 10**6}),
    "borders trimmed 2 px": (2, 12, {}),
    "borders trimmed 4 px": (4, 12, {}),
    "borders trimmed 8 px": (8, 12, {}),
    "borders trimmed 12 px": (12, 12, {}),
    "every point, trimmed 4 px": (4, 12, {"sample_points": 10**6, "pair_sample_points": 10**6}),
    "every point, trimmed 8 px": (8, 12, {"sample_points": 10**6, "pair_sample_points": 10**6}),
    "last level 0.5 mm": (0, 12, {"distances_mm": [20.0, 10.0, 5.0, 2.0, 1.0, 0.5]}),
    "PCA normals of 30 neighbours": (0, 30, {}),
    "Tukey weight": (0, 12, {"robust": "tukey", "robust_k": 4.685}),
    "no robust weight": (0, 12, {"robust": "none"}),
}


def bunny_variants() -> None:
    from pipeline.register import RegisterParams, Scan, register_views

    conf = bunny_conf_poses(BUNNY)
    true = np.stack([conf[n] for n in RING])
    points = [load_bunny_scan(n, BUNNY) for n in RING]
    start = perturbed(true, np.random.default_rng(1))  # the first start of --bunny
    print(
        "Ring scans from the first start of --bunny; per scan against bun.conf, rotation ° / translation mm "
        "(translation: RMS over the scan's untrimmed points)"
    )
    print(f"  {'':40}" + "".join(f" {n:>14}" for n in RING[1:]) + "  kept   CPU s")
    trimmed: dict[int, list] = {}
    for label, (trim, pca, changes) in BUNNY_VARIANTS.items():
        pts = trimmed.setdefault(trim, [load_bunny_scan(n, BUNNY, trim_px=trim) for n in RING] if trim else points)
        t = time.process_time()
        scans = [Scan.build(p, pca_neighbours=pca) for p in pts]
        base = bunny_params().model_dump()
        base.update(changes)
        poses = register_views(scans, start.copy(), RegisterParams(**base)).poses
        kept = sum(map(len, pts)) / sum(map(len, points))
        print(_row(label, _distance(poses, true, points)) + f"  {kept:4.0%}  {time.process_time() - t:5.1f}")
    for trim in (0, 8):
        t = time.process_time()
        pts = trimmed.setdefault(trim, [load_bunny_scan(n, BUNNY, trim_px=trim) for n in RING] if trim else points)
        # From bun.conf over the fine levels only: trimmed, Open3D's coarse levels lose the pair 090-180.
        poses = open3d_multiway(pts, true, distances=(2.0, 1.0))
        print(
            _row(f"Open3D from bun.conf, 2 → 1 mm, trim {trim} px", _distance(poses, true, points))
            + f"  {sum(map(len, pts)) / sum(map(len, points)):4.0%}  {time.process_time() - t:5.1f}"
        )


if __name__ == "__main__":
    if sys.argv[1] == "--bunny":
        sys.exit(bunny(int(sys.argv[2]) if len(sys.argv) > 2 else 8))
    elif sys.argv[1] == "--bunny-open3d":
        bunny_open3d(int(sys.argv[2]) if len(sys.argv) > 2 else 8)
    elif sys.argv[1] == "--bunny-variants":
        bunny_variants()
    else:
        rows, secs = registration_errors(Path(sys.argv[1]))
        for r in rows:
            print(r)
        print(f"decode+cloud+register (fresh units skipped): {secs:.1f} s")
