"""Aligning the passes of a merge with no prior: coarse by features, then refined, then jointly.

For each pass after the first, against every pass already placed:

1. **Scale.** One voxel edge for all passes, chosen so a pass thins to about ``coarse_points``
   points (:func:`~pipeline.merge.features.voxel_for_count`); the feature radius and the RANSAC
   inlier distance are multiples of it. The finest refinement distance is ``noise_multiple``
   times the passes' registration residual, and at least three point spacings.
2. **Coarse.** FPFH descriptors of both thinned clouds, mutual nearest matches, RANSAC
   (:mod:`pipeline.merge.coarse`); the best few distinct motions are each refined on the thinned
   clouds and the one that overlaps most wins.
3. **Pass as a rigid body.** Robust point-to-plane ICP of the pass's points onto the placed
   passes', down the distance schedule (:mod:`pipeline.merge.refine`). A pass whose overlap after
   this is below ``min_overlap`` is left out with the reason.
4. **Joint.** Every view of every placed pass gets a free pose; one ICP over the pairs within each
   pass (neighbours on its turntable ring) and across passes (those that overlap) refines them all
   at once (``pipeline.register.run_icp``), the first pass's first view fixed, so the seams between
   passes are held to the same residual as those inside a pass. A view that moves farther than three
   times the noise (or half a point spacing) in this step has slid along a direction its pairs do not
   hold: the step is then rejected and the rigid placement kept (``joint.accepted`` says which).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from pipeline.merge.coarse import correspondences, overlap_share, ransac
from pipeline.merge.features import fpfh, voxel_for_count, voxel_thin
from pipeline.merge.params import AlignParams
from pipeline.merge.passes import PassData
from pipeline.merge.refine import point_to_plane

#: Gauss-Newton steps per level of the joint refinement (it starts within the noise: 2-5 suffice).
JOINT_STEPS = 10
#: At most this many points of each pass measure its area (the voxel choice).
AREA_SAMPLE = 300_000


@dataclass
class Scales:
    """The lengths the alignment works at, mm, all measured on the passes."""

    spacing_mm: float
    noise_mm: float
    voxel_mm: float
    feature_radius_mm: float
    inlier_mm: float
    fine_mm: float

    def schedule(self) -> list[float]:
        """Correspondence distances from the coarse inlier distance halving down to ``fine_mm``."""
        out = [2.0 * self.inlier_mm]
        while out[-1] / 2 > self.fine_mm:
            out.append(out[-1] / 2)
        out.append(self.fine_mm)
        return out

    def as_dict(self) -> dict[str, float]:
        return {k: round(float(v), 6) for k, v in self.__dict__.items()}


@dataclass
class PassAlignment:
    """One pass's placement: ``matrix`` (4, 4) its object frame → the merged frame (the first
    pass's), or None when it was left out (``reason``)."""

    name: str
    matrix: np.ndarray | None
    reason: str = ""
    overlap: float = float("nan")
    rms_mm: float = float("nan")
    pair_inliers: int = 0
    candidates: list[dict] = field(default_factory=list)
    seconds: float = 0.0


@dataclass
class MergeAlignment:
    """All passes placed: per pass its alignment, and every used view's camera → merged pose."""

    scales: Scales
    passes: list[PassAlignment]
    view_poses: dict[tuple[int, int], np.ndarray]  #: (pass, view) → (4, 4)
    joint: dict
    seconds: dict[str, float]


def measure_scales(passes: list[PassData], params: AlignParams) -> Scales:
    """The lengths of the alignment (module docstring, step 1)."""
    spacing = float(min(p.spacing_mm() for p in passes))
    residuals = [p.residual_mm for p in passes if np.isfinite(p.residual_mm)]
    noise = float(np.median(residuals)) if residuals else spacing
    sample = []
    for p in passes:
        P, _ = p.object_frame(stride=max(1, p.n_points // AREA_SAMPLE))
        sample.append(P)
    voxel = float(np.median([voxel_for_count(P, params.coarse_points, spacing) for P in sample]))
    fine = max(params.noise_multiple * noise, 2.0 * spacing)
    inlier = params.inlier_voxels * voxel
    return Scales(spacing, noise, voxel, params.feature_radius_voxels * voxel, inlier, min(fine, inlier))


def _thin_pass(p: PassData, T: np.ndarray, voxel: float):
    P, N = p.object_frame()
    P = P @ T[:3, :3].T + T[:3, 3]
    N = N @ T[:3, :3].T
    return voxel_thin(P, N, voxel)


def coarse_then_refine(moving, fixed, scales: Scales, params: AlignParams, seed: int):
    """Best motion (4, 4) of thinned ``moving`` onto thinned ``fixed`` (:class:`~pipeline.merge.features.Thinned`),
    with its overlap, pair inliers and the candidates tried (dicts)."""
    f_m = fpfh(moving.points, moving.normals, scales.feature_radius_mm)
    f_f = fpfh(fixed.points, fixed.normals, scales.feature_radius_mm)
    src, dst = correspondences(f_m, f_f)
    found = ransac(
        moving.points, fixed.points, src, dst, scales.inlier_mm, params.ransac_iterations, seed, keep=params.candidates
    )
    tree = cKDTree(fixed.points)
    best = None
    tried = []
    for T, count in found:
        r = point_to_plane(
            moving.points,
            moving.normals,
            fixed.points,
            fixed.normals,
            T,
            [2.0 * scales.inlier_mm, scales.inlier_mm],
            iterations=20,
            fixed_tree=tree,
        )
        share = overlap_share(moving.points, r.matrix, tree, scales.inlier_mm)
        tried.append({"pair_inliers": count, "overlap": round(share, 4)})
        if best is None or share > best[1]:
            best = (r.matrix, share, count)
    return best, tried


def align_passes(passes: list[PassData], params: AlignParams) -> MergeAlignment:
    """Place every pass in the first one's frame (module docstring). passes[0] stays fixed."""
    clock = time.perf_counter()
    scales = measure_scales(passes, params)
    results = [PassAlignment(passes[0].name, np.eye(4), overlap=1.0, rms_mm=0.0)]
    placed = [0]
    fixed_thin = _thin_pass(passes[0], np.eye(4), scales.voxel_mm)
    fixed_fine = _fine_points(passes[0], np.eye(4), params.fine_points)
    seconds: dict[str, float] = {"scales": time.perf_counter() - clock}
    for k, p in enumerate(passes[1:], start=1):
        started = time.perf_counter()
        moving_thin = _thin_pass(p, np.eye(4), scales.voxel_mm)
        best, tried = coarse_then_refine(moving_thin, fixed_thin, scales, params, params.seed + k)
        if best is None:
            results.append(
                PassAlignment(
                    p.name,
                    None,
                    "has no consistent set of feature matches with the passes before it (they do not overlap)",
                    overlap=0.0,
                    candidates=tried,
                    seconds=time.perf_counter() - started,
                )
            )
            continue
        T, _, count = best
        Pm, Nm = _fine_points(p, np.eye(4), params.fine_points)
        Pf, Nf = fixed_fine
        r = point_to_plane(Pm, Nm, Pf, Nf, T, scales.schedule(), iterations=30)
        if not r.overlap >= params.min_overlap:
            results.append(
                PassAlignment(
                    p.name,
                    None,
                    f"overlaps the passes before it too little ({r.overlap:.1%} of "
                    f"its points within {scales.fine_mm:.3g} mm after alignment, "
                    f"min_overlap is {params.min_overlap:.0%})",
                    overlap=r.overlap,
                    pair_inliers=count,
                    candidates=tried,
                    seconds=time.perf_counter() - started,
                )
            )
            continue
        results.append(
            PassAlignment(
                p.name,
                r.matrix,
                overlap=r.overlap,
                rms_mm=r.rms_mm,
                pair_inliers=count,
                candidates=tried,
                seconds=time.perf_counter() - started,
            )
        )
        placed.append(k)
        # The next pass is aligned against everything placed so far.
        moved = _thin_pass(p, r.matrix, scales.voxel_mm)
        fixed_thin = voxel_thin(
            np.concatenate([fixed_thin.points, moved.points]),
            np.concatenate([fixed_thin.normals, moved.normals]),
            scales.voxel_mm,
        )
        fine_k = _fine_points(p, r.matrix, params.fine_points)
        fixed_fine = (np.concatenate([fixed_fine[0], fine_k[0]]), np.concatenate([fixed_fine[1], fine_k[1]]))
    seconds["passes"] = time.perf_counter() - clock - seconds["scales"]
    view_poses = {(k, v): results[k].matrix @ T for k in placed for v, T in zip(passes[k].views, passes[k].poses)}
    joint: dict = {"ran": False}
    if params.joint and len(placed) > 1:
        started = time.perf_counter()
        view_poses, joint = joint_refinement(passes, placed, view_poses, scales, params)
        seconds["joint"] = time.perf_counter() - started
        # A pass's matrix after the joint step: where its first view went.
        for k in placed[1:]:
            v0 = passes[k].views[0]
            results[k].matrix = view_poses[(k, v0)] @ np.linalg.inv(passes[k].poses[0])
    seconds["total"] = time.perf_counter() - clock
    return MergeAlignment(scales, results, view_poses, joint, seconds)


def _fine_points(p: PassData, T: np.ndarray, count: int):
    """About ``count`` points of the pass (every k-th: the views' rows are already spread evenly), moved by T."""
    P, N = p.object_frame()
    step = max(1, len(P) // count)
    P, N = P[::step], N[::step]
    return P @ T[:3, :3].T + T[:3, 3], N @ T[:3, :3].T


def joint_refinement(
    passes: list[PassData], placed: list[int], view_poses: dict, scales: Scales, params: AlignParams
) -> tuple[dict, dict]:
    """Every view of the placed passes refined together (module docstring, step 4).

    Returns the refined poses {(pass, view): (4, 4)} and a summary: pairs within and across passes
    and their RMS residual (mm) before and after.
    """
    from pipeline.register import FreeModel, RegisterParams, Scan, ring_pairs, run_icp
    from pipeline.register.adjust import match_stats

    keys = [(k, v) for k in placed for v in passes[k].views]
    scans = []
    for k in placed:
        p = passes[k]
        for pts, nrm in zip(p.points, p.normals):
            scans.append(Scan.build(pts, nrm))
    poses = np.stack([view_poses[key] for key in keys])
    index = {key: n for n, key in enumerate(keys)}
    rng = np.random.default_rng(params.seed)
    samples = [s.sample(params.joint_sample_points, rng) for s in scans]
    within = []
    for k in placed:
        within += [(index[(k, a)], index[(k, b)]) for a, b in ring_pairs(passes[k].views)]
    fine = scales.fine_mm
    rp = RegisterParams(
        mode="free",
        distances_mm=[2.0 * fine, fine],
        global_from_mm=2.0 * fine,
        robust="tukey",
        robust_k=4.685,
        min_overlap=0.1,
        iterations=JOINT_STEPS,
    )
    candidates = [
        (index[(a, va)], index[(b, vb)])
        for ai, a in enumerate(placed)
        for b in placed[ai + 1 :]
        for va in passes[a].views
        for vb in passes[b].views
    ]
    across = []
    if candidates:
        stats, _ = match_stats(scans, samples, poses, candidates, 2.0 * fine, rp)
        across = [pair for pair in candidates if stats[pair][0] >= rp.min_overlap]
    pairs = within + across
    before_w, _ = match_stats(scans, samples, poses, within, fine, rp)
    before_a, _ = match_stats(scans, samples, poses, across, fine, rp) if across else ({}, {})
    model = FreeModel(poses.copy(), solve=list(range(1, len(keys))))
    steps = run_icp(scans, samples, model, pairs, rp.distances_mm, rp)
    final = model.poses()
    after_w, _ = match_stats(scans, samples, final, within, fine, rp)
    after_a, _ = match_stats(scans, samples, final, across, fine, rp) if across else ({}, {})
    # The joint step refines within the noise: a view that moves farther has slid along a direction
    # its pairs do not hold (a flat face, a small overlap), and the rigid placement is kept.
    moves = [_moved_mm(samples[n].points, poses[n], final[n]) for n in range(len(keys))]
    limit = max(3.0 * scales.noise_mm, 0.5 * scales.spacing_mm)
    worst = int(np.argmax(moves))
    accepted = moves[worst] <= limit

    def rms(stats: dict) -> float | None:
        r = [v[1] for v in stats.values() if np.isfinite(v[1])]
        return round(float(np.sqrt(np.mean(np.square(r)))), 6) if r else None

    summary = {
        "ran": True,
        "accepted": bool(accepted),
        "max_move_mm": round(float(moves[worst]), 6),
        "max_move_view": {"pass": keys[worst][0], "view": keys[worst][1]},
        "limit_mm": round(limit, 6),
        "steps": steps,
        "pairs_within": len(within),
        "pairs_across": len(across),
        "distances_mm": [round(d, 6) for d in rp.distances_mm],
        "within_rms_mm": {"before": rms(before_w), "after": rms(after_w)},
        "across_rms_mm": {"before": rms(before_a), "after": rms(after_a)},
    }
    chosen = final if accepted else poses
    return {key: chosen[n] for key, n in index.items()}, summary


def _moved_mm(points: np.ndarray, before: np.ndarray, after: np.ndarray) -> float:
    """RMS distance (mm) that the view's ``points`` (n, 3, camera frame) move between two poses."""
    d = points @ (after[:3, :3] - before[:3, :3]).T + (after[:3, 3] - before[:3, 3])
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1)))) if len(d) else 0.0
