"""Multi-view registration: pairwise between neighbouring views, then one global adjustment.

1. **Pairs.** Views are paired with their neighbours in capture order, last with first
   (the loop), or every two views that overlap (``pairing``). For each pair: a coarse
   search of the turntable angle (when an axis is known), then ICP over the schedule's
   coarse levels on a small sample, which gives the pair's relative pose, its overlap and
   its residual. A pair whose overlap is below
   ``min_overlap`` is dropped; a view left without a pair is excluded (with its reason),
   and its neighbours are paired with each other instead.
2. **Chaining.** The pairs' corrections are combined into one starting pose per view:
   in turntable mode a least-squares fit of the angles to the pairs' relative angles (the
   loop's misclosure is spread evenly), in free mode a chain of relative poses outward
   from the fixed view. The misclosure is reported.
3. **Global adjustment.** All views' poses are refined together against all pairs at
   once (Gauss-Newton on the robustly weighted point-to-plane or point-to-point error),
   over the fine levels of the schedule, so what the pairs disagree on is shared around
   the loop rather than piled on the last pair. In turntable mode the unknowns are the
   angles (and the axis); in free mode six per view. The first registered view (000)
   stays where it is: its starting pose defines the object frame.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.register.adjust import FreeModel, match_stats, run_icp
from pipeline.register.icp import Sample, Scan
from pipeline.register.params import RegisterParams
from pipeline.register.rigid import invert, rotation_about_line, rotation_angle_deg
from pipeline.register.turntable import TurntableModel, search_angle

#: Points of the pair sample used by the coarse angle search.
SEARCH_POINTS = 1000


@dataclass
class Axis:
    """A turntable axis in the object frame: a point on it (mm) and its unit direction."""

    point: np.ndarray
    direction: np.ndarray


@dataclass
class PairResult:
    """One pair of neighbouring views after pairwise registration.

    relative : (4, 4) camera ``j`` → camera ``i`` (``T_i⁻¹ T_j``), refined.
    angle_correction_deg : change of the relative turntable angle (turntable mode) or the
        rotation angle of the change of the relative pose (free mode) against the start.
    search_offset_deg : what the coarse angle search moved it by (0 without a search).
    overlap : share of both views' samples matched at the finest distance.
    rms_mm : RMS residual of those matches.
    """

    i: int
    j: int
    relative: np.ndarray
    angle_correction_deg: float
    search_offset_deg: float
    overlap: float
    rms_mm: float
    accepted: bool = False


@dataclass
class Registration:
    """What :func:`register_views` returns (N views).

    poses : (N, 4, 4) camera→object (excluded views keep their starting pose).
    registered : (N,) bool. reasons : why each view was excluded ("" if registered).
    residual_rms_mm, overlap : (N,) per view at the final poses (NaN / 0 when excluded).
    thetas_deg : (N,) turntable angles of the model (turntable mode) or None.
    axis : the refined axis (turntable mode) or None.
    pairs : every pair registered. loop : misclosure figures. steps : Gauss-Newton steps
    of the global adjustment. seconds : time per phase.
    """

    poses: np.ndarray
    registered: np.ndarray
    reasons: list[str]
    residual_rms_mm: np.ndarray
    overlap: np.ndarray
    thetas_deg: np.ndarray | None
    axis: Axis | None
    pairs: list[PairResult]
    loop: dict[str, Any]
    steps: int
    seconds: dict[str, float] = field(default_factory=dict)


# -- the phases ------------------------------------------------------------------------


def ring_pairs(views: list[int]) -> list[tuple[int, int]]:
    """Neighbouring views in capture order, the last with the first when there are three or more."""
    pairs = list(zip(views[:-1], views[1:]))
    if len(views) >= 3:
        pairs.append((views[-1], views[0]))
    return pairs


def overlapping_pairs(scans, samples, poses, views: list[int], params: RegisterParams) -> list[tuple[int, int]]:
    """Every pair of ``views`` that overlaps at the starting poses: at least ``min_overlap`` of
    both views' probe points matched at the schedule's coarsest distance (so 5° or 5 mm
    off still counts). The pairwise registration then decides whether they really do."""
    out = []
    probe = [
        Sample(s.points[:: max(1, len(s) // SEARCH_POINTS)], s.normals[:: max(1, len(s) // SEARCH_POINTS)])
        for s in samples
    ]
    for a, i in enumerate(views):
        for j in views[a + 1 :]:
            stats, _ = match_stats(scans, probe, poses, [(i, j)], params.distances_mm[0], params)
            if stats[(i, j)][0] >= params.min_overlap:
                out.append((i, j))
    return out


def register_pair(
    scans,
    samples,
    poses: np.ndarray,
    thetas: np.ndarray | None,
    axis: Axis | None,
    base: tuple[np.ndarray, float] | None,
    i: int,
    j: int,
    params: RegisterParams,
) -> PairResult:
    """Register view ``j`` to view ``i`` from the starting ``poses`` (view ``i`` stays put).

    thetas : (N,) radians, axis, base (T_base, θ_base): the turntable model, or None
    (free mode without an axis: no angle search, six unknowns).
    """
    Ti, Tj = poses[i], poses[j]
    offset = 0.0
    if axis is not None and params.angle_search_deg > 0:
        # A thousand evenly spread points are plenty to place a pair within a degree.
        probe = samples[j].points[:: max(1, len(samples[j]) // SEARCH_POINTS)]
        offset, _ = search_angle(
            scans[i].coarse,
            Ti,
            probe,
            Tj,
            axis.point,
            axis.direction,
            params.angle_search_deg,
            params.angle_search_step_deg,
            params.angle_search_distance_mm,
        )
        Tj = rotation_about_line(axis.point, axis.direction, -np.deg2rad(offset)) @ Tj
    local_scans, local_samples = [scans[i], scans[j]], [samples[i], samples[j]]
    model: TurntableModel | FreeModel
    if params.mode == "turntable":
        assert thetas is not None and axis is not None and base is not None  # register_views checks them
        model = TurntableModel(
            base[0],
            base[1],
            np.array([thetas[i], thetas[j] + np.deg2rad(offset)]),
            axis.point.copy(),
            axis.direction.copy(),
            solve=[1],
        )
        closed = False
    else:
        model = FreeModel(np.stack([Ti, Tj]), solve=[1])
        closed = params.method == "point_to_point"
    run_icp(local_scans, local_samples, model, [(0, 1)], params.pair_distances_mm, params, closed_form=closed)
    final = model.poses()
    rel = invert(final[0]) @ final[1]
    if isinstance(model, TurntableModel):
        assert thetas is not None
        correction = float(np.degrees(model.thetas[1] - thetas[j]))
    else:
        correction = rotation_angle_deg((invert(poses[i]) @ poses[j])[:3, :3].T @ rel[:3, :3])
    stats, _ = match_stats(local_scans, local_samples, final, [(0, 1)], params.pair_distances_mm[-1], params)
    overlap, rms = stats[(0, 1)]
    return PairResult(i, j, rel, correction, offset, overlap, rms)


def _components(views: list[int], pairs: list[tuple[int, int]]) -> list[list[int]]:
    """Groups of views connected through ``pairs``, in order of their first view."""
    groups, seen = [], set()
    for start in views:
        if start in seen:
            continue
        group, queue = [start], [start]
        seen.add(start)
        while queue:
            v = queue.pop(0)
            for a, b in pairs:
                w = b if a == v else a if b == v else None
                if w is not None and w not in seen and w in views:
                    seen.add(w)
                    group.append(w)
                    queue.append(w)
        groups.append(sorted(group))
    return groups


def chain_angles(thetas: np.ndarray, pairs: list[PairResult], fixed: int, views: list[int]) -> np.ndarray:
    """Angles (N,) radians fitted in least squares to the pairs' relative-angle corrections."""
    solve = [v for v in views if v != fixed]
    out = thetas.copy()
    if not solve:
        return out
    col = {v: k for k, v in enumerate(solve)}
    A = np.zeros((len(pairs), len(solve)))
    b = np.array([np.deg2rad(p.angle_correction_deg) for p in pairs])
    for r, p in enumerate(pairs):
        if p.j in col:
            A[r, col[p.j]] += 1.0
        if p.i in col:
            A[r, col[p.i]] -= 1.0
    out[solve] += np.linalg.lstsq(A, b, rcond=None)[0]
    return out


def chain_poses(poses: np.ndarray, pairs: list[PairResult], fixed: int, views: list[int]) -> np.ndarray:
    """Poses (N, 4, 4) by composing the pairs' relative poses outward from the fixed view."""
    out = poses.copy()
    done = {fixed}
    queue = [fixed]
    while queue:
        v = queue.pop(0)
        for p in pairs:
            if p.i == v and p.j not in done and p.j in views:
                out[p.j] = out[v] @ p.relative
            elif p.j == v and p.i not in done and p.i in views:
                out[p.i] = out[v] @ invert(p.relative)
            else:
                continue
            w = p.j if p.i == v else p.i
            done.add(w)
            queue.append(w)
    return out


def loop_closure(
    pairs: list[PairResult], loop: list[tuple[int, int]], poses: np.ndarray, points: np.ndarray, mode: str
) -> dict[str, Any]:
    """How far the pairwise results fail to close the loop, before the global adjustment.

    Turntable mode: the sum of the pairs' relative-angle corrections around the loop (deg).
    Free mode: the composed relative poses around the loop, as a rotation angle (deg) and
    the RMS displacement (mm) of the first view's sampled ``points`` (camera frame).
    """
    by = {(p.i, p.j): p for p in pairs}
    if len(loop) < 3 or any(e not in by or not by[e].accepted for e in loop):
        return {"closed": False}
    out: dict[str, Any] = {"closed": True, "views": [a for a, _ in loop]}
    if mode == "turntable":
        out["misclosure_deg"] = float(sum(by[e].angle_correction_deg for e in loop))
        return out
    C = np.eye(4)
    for e in loop:
        C = C @ by[e].relative
    d = points @ (C[:3, :3] - np.eye(3)).T + C[:3, 3]
    out["misclosure_deg"] = rotation_angle_deg(C[:3, :3])
    out["misclosure_mm"] = float(np.sqrt(np.mean(np.einsum("ij,ij->i", d, d)))) if len(d) else 0.0
    return out


def _axis_in_camera(pose: np.ndarray, axis: Axis) -> tuple[np.ndarray, np.ndarray]:
    """The object-frame ``axis`` in the camera frame of the camera→object ``pose`` (4, 4)."""
    R, t = pose[:3, :3], pose[:3, 3]
    return R.T @ (np.asarray(axis.point, float) - t), R.T @ np.asarray(axis.direction, float)


def register_views(
    scans: list[Scan],
    poses: np.ndarray,
    params: RegisterParams,
    thetas_deg: np.ndarray | None = None,
    axis: Axis | None = None,
) -> Registration:
    """Register N views' clouds into one object frame.

    scans : the views (camera frames). poses : (N, 4, 4) starting camera→object poses;
        the first registered view keeps its pose exactly.
    thetas_deg, axis : the turntable angles (N,) of the starting poses and the axis in the
        object frame (the z axis through the origin for a calibrated turntable), which
        must satisfy ``poses[i] = L(axis, -(θ_i - θ_0)) · poses[0]``. Needed for turntable
        mode; in free mode they only enable the coarse angle search.
    Returns a :class:`Registration`.
    """
    n = len(scans)
    if params.mode == "turntable" and (thetas_deg is None or axis is None):
        raise ValueError("turntable mode needs the starting angles and the axis")
    clock = time.perf_counter()
    seconds: dict[str, float] = {}
    rng = np.random.default_rng(params.seed)
    # Part of each sample where the points fix the rotation about the turntable axis (on a
    # near surface of revolution an even sample holds few of them).
    leverage = [
        None if axis is None or len(s) == 0 else s.axis_leverage(*_axis_in_camera(poses[v], axis))
        for v, s in enumerate(scans)
    ]
    pair_samples = [
        s.sample(params.pair_sample_points, rng, lev, params.axis_sample_share) for s, lev in zip(scans, leverage)
    ]
    global_samples = [
        s.sample(params.sample_points, rng, lev, params.axis_sample_share) for s, lev in zip(scans, leverage)
    ]
    reasons = ["" for _ in range(n)]
    for v, s in enumerate(scans):
        if len(s) == 0:
            reasons[v] = "its cloud holds no points (was the object in view and lit?)"
        elif len(s) < params.min_points:
            reasons[v] = f"its cloud holds only {len(s)} points (min_points is {params.min_points})"
    active = [v for v in range(n) if not reasons[v]]
    thetas = np.deg2rad(np.asarray(thetas_deg, dtype=np.float64)) if thetas_deg is not None else None
    base = (poses[0].copy(), float(thetas[0])) if thetas is not None else None

    # 1. pairs, dropping views that overlap nothing until every remaining view has a pair.
    done: dict[tuple[int, int], PairResult] = {}
    while True:
        candidates = (
            ring_pairs(active)
            if params.pairing == "ring"
            else overlapping_pairs(scans, pair_samples, poses, active, params)
        )
        for i, j in candidates:
            if (i, j) not in done:
                done[(i, j)] = register_pair(scans, pair_samples, poses, thetas, axis, base, i, j, params)
        for p in done.values():
            p.accepted = (p.i, p.j) in candidates and p.overlap >= params.min_overlap
        accepted = [(p.i, p.j) for p in done.values() if p.accepted]
        if len(active) <= 1:
            break
        isolated = [v for v in active if not any(v in e for e in accepted)]
        for v in isolated:
            best = max([p.overlap for p in done.values() if v in (p.i, p.j)], default=0.0)
            reasons[v] = (
                f"it overlaps no neighbouring view enough (best overlap {best:.1%}, "
                f"min_overlap is {params.min_overlap:.0%})"
            )
        if not isolated:
            groups = _components(active, accepted)
            if len(groups) == 1:
                break
            main = max(groups, key=len)  # the first of the largest: the one with the earliest view
            isolated = [v for v in active if v not in main]
            for v in isolated:
                reasons[v] = "it is not connected to the main group of views by overlapping pairs"
        # Its neighbours are paired with each other on the next round.
        active = [v for v in active if v not in isolated]
    seconds["pairs"] = time.perf_counter() - clock
    pairs = [p for p in done.values() if p.accepted]
    fixed = active[0] if active else 0

    # 2. chaining the pairs into starting poses.
    model: TurntableModel | FreeModel
    if params.mode == "turntable":
        assert thetas is not None and axis is not None and base is not None  # turntable mode: checked on entry
        thetas = chain_angles(thetas, pairs, fixed, active)
        model = TurntableModel(
            base[0],
            base[1],
            thetas.copy(),
            axis.point.copy(),
            axis.direction.copy(),
            solve=[v for v in active if v != fixed],
            refine_axis=params.refine_axis and len(active) >= 3,
        )
    else:
        model = FreeModel(chain_poses(poses, pairs, fixed, active), solve=[v for v in active if v != fixed])
    loop = loop_closure(pairs, ring_pairs(active), poses, global_samples[fixed].points, params.mode)

    # 3. global adjustment.
    clock = time.perf_counter()
    edges = [(p.i, p.j) for p in pairs]
    steps = run_icp(scans, global_samples, model, edges, params.global_distances_mm, params) if edges else 0
    seconds["global"] = time.perf_counter() - clock
    final = model.poses().copy()

    pair_stats: dict[tuple[int, int], tuple[float, float]] = {}
    view_stats: dict[int, tuple[float, float]] = {}
    if edges:
        pair_stats, view_stats = match_stats(scans, global_samples, final, edges, params.distances_mm[-1], params)
    rms = np.full(n, np.nan)
    overlap = np.zeros(n)
    for v, (o, r) in view_stats.items():
        overlap[v], rms[v] = o, r
    if edges and loop.get("closed"):
        closing = ring_pairs(active)[-1]
        loop["closing_pair"] = list(closing)
        loop["closing_pair_rms_mm"] = pair_stats[closing][1]
        loop["mean_pair_rms_mm"] = float(np.nanmean([r for _, r in pair_stats.values()]))
    registered = np.array([not reasons[v] for v in range(n)])
    if registered.sum() == 1:
        overlap[fixed] = float("nan")
    refined_axis = Axis(model.point, model.direction) if isinstance(model, TurntableModel) else None
    thetas_out = np.degrees(model.thetas) if isinstance(model, TurntableModel) else None
    return Registration(
        final, registered, reasons, rms, overlap, thetas_out, refined_axis, list(done.values()), loop, steps, seconds
    )
