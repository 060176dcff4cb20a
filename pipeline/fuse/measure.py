"""How good a fusion is where views overlap, given distances to a true surface.

For benchmarks and tests on simulated sessions: the caller supplies each point's signed
distance to the true surface (``pipeline.metrics.SurfaceDistance``); nothing here reads
the truth itself.

- **Overlap region**: points within ``region_mm`` of points of at least two views.
- **RMS distance** in the overlap, per single view and for the fused cloud, overall and
  per patch (cubes of ``patch_mm``), the latter at matched locations (see below).
- **Layer thickness** at sample centres in the overlap: the RMS of the signed distances
  of the points within ``thickness_mm`` about their mean. Before fusion the points are
  all views' points (a double layer adds its separation to the noise), after it the
  fused cloud's. Signed distances to the true surface are used instead of distances to
  a fitted plane so the surface's own curvature adds nothing.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def views_within(query: np.ndarray, view_trees: list[cKDTree], radius: float) -> np.ndarray:
    """(q, v) bool: whether view j has a point within ``radius`` mm of each query point."""
    out = np.zeros((len(query), len(view_trees)), bool)
    for j, tree in enumerate(view_trees):
        d, _ = tree.query(query, k=1, distance_upper_bound=radius, workers=-1)
        out[:, j] = np.isfinite(d)
    return out


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a)))) if a.size else float("nan")


def _spread(signed: np.ndarray, idx: np.ndarray, min_points: int) -> np.ndarray:
    """Per row of neighbour indices (padding = len(signed)), the RMS about the mean; NaN if few."""
    s = np.concatenate([signed, [0.0]])[idx]
    present = idx < len(signed)
    n = present.sum(axis=1)
    mean = (s * present).sum(axis=1) / np.maximum(n, 1)
    var = (((s - mean[:, None]) * present) ** 2).sum(axis=1) / np.maximum(n, 1)
    return np.where(n >= min_points, np.sqrt(var), np.nan)


def overlap_report(
    view_points: list[np.ndarray],
    view_signed: list[np.ndarray],
    fused_points: np.ndarray,
    fused_signed: np.ndarray,
    region_mm: float = 1.0,
    thickness_mm: float = 1.0,
    patch_mm: float = 10.0,
    min_patch_points: int = 50,
    max_centres: int = 20000,
    seed: int = 0,
) -> dict:
    """Accuracy and layer thickness in the overlap regions, before and after fusion.

    view_points : per view (n_i, 3) mm, object frame; view_signed : per view (n_i,) signed
    distances to the true surface, mm. fused_points (n, 3), fused_signed (n,): the same for
    the fused cloud. Returns a dict of summary numbers in µm (``rms_view_um`` per view,
    ``rms_best_view_um``, ``rms_fused_um``, ``thickness_before_um``, ``thickness_after_um``)
    and per patch ratios (``patch_ratios``: the largest fused/view RMS ratio over the views
    covering the patch, at matched locations; ``patch_ratio_max``, ``_median``, ``_p95``,
    ``patch_share_worse`` the share of patches where the fused cloud is worse than some view;
    ``patch_ratio_noise`` the ratio's statistical noise σ, from the disagreement of two
    interleaved halves of each patch, and ``patch_share_worse_beyond_noise`` the share of
    patches whose ratio exceeds 1 + 2σ; ``patch_vs_best_view_*`` the same against only the view
    that is best overall, in the patches it covers).
    """
    trees = [cKDTree(p) for p in view_points]
    in_overlap = []
    for j, p in enumerate(view_points):
        near = views_within(p, trees, region_mm)
        near[:, j] = False
        in_overlap.append(near.any(axis=1))
    fused_overlap = views_within(fused_points, trees, region_mm).sum(axis=1) >= 2

    rms_view = [_rms(s[m]) for s, m in zip(view_signed, in_overlap)]
    out = {
        "overlap_points_views": int(sum(m.sum() for m in in_overlap)),
        "overlap_points_fused": int(fused_overlap.sum()),
        "rms_view_um": [round(r * 1e3, 2) for r in rms_view],
        "rms_best_view_um": float(np.nanmin(rms_view) * 1e3),
        "rms_fused_um": _rms(fused_signed[fused_overlap]) * 1e3,
    }

    # Patches, at matched locations: at each fused point of the overlap, a view's local
    # mean-square error is that of its own points within region_mm. Per patch and view,
    # the fused RMS over the locations the view covers is set against the view's RMS there;
    # "nowhere worse than the best single view" asks fused ≤ view for every view, so the
    # worst ratio over a patch's views is the patch's ratio.
    fp, fs = fused_points[fused_overlap], fused_signed[fused_overlap]
    c = np.floor(fp / patch_mm).astype(np.int64)
    c -= c.min(axis=0) if len(c) else 0
    _, patch = np.unique((c[:, 0] << 42) | (c[:, 1] << 21) | c[:, 2], return_inverse=True)
    patch = patch.reshape(-1)
    n_patch = int(patch.max()) + 1 if len(patch) else 0
    # Each patch's locations in two halves, a checkerboard of sub-cubes a quarter of the
    # patch wide: errors are correlated over a few spacings, so the halves' disagreement
    # (not 1/√n) is the patch ratio's own statistical noise.
    sub = np.floor(fp / (0.25 * patch_mm)).astype(np.int64)
    half = (sub.sum(axis=1) & 1).astype(bool) if len(sub) else np.zeros(0, bool)
    ratios = np.full((3, len(view_points), n_patch), np.nan)  # whole patch, half 0, half 1
    for v, (tree, s_v) in enumerate(zip(trees, view_signed)):
        _, idx = tree.query(fp, k=8, distance_upper_bound=region_mm, workers=-1)
        present = idx < len(s_v)
        sq = np.where(present, np.concatenate([s_v, [0.0]])[idx] ** 2, 0.0).sum(axis=1)
        cnt = present.sum(axis=1)
        for h, part in enumerate((cnt > 0, (cnt > 0) & ~half, (cnt > 0) & half)):
            e_v = sq[part] / cnt[part]
            n = np.bincount(patch[part], minlength=n_patch)
            view_ms = np.bincount(patch[part], weights=e_v, minlength=n_patch) / np.maximum(n, 1)
            fused_ms = np.bincount(patch[part], weights=fs[part] ** 2, minlength=n_patch) / np.maximum(n, 1)
            ok = n >= (min_patch_points if h == 0 else max(min_patch_points // 4, 5))
            ratios[h, v, ok] = np.sqrt(fused_ms[ok] / view_ms[ok])
    with np.errstate(all="ignore"):
        filled = np.where(np.isnan(ratios[0]), -np.inf, ratios[0])
        which = np.argmax(filled, axis=0)  # the view the fused cloud does worst against, per patch
        worst = filled[which, np.arange(n_patch)]
    measured = np.isfinite(worst)
    r0, r1 = (ratios[h, which, np.arange(n_patch)][measured] for h in (1, 2))
    worst = worst[measured]
    both = np.isfinite(r0) & np.isfinite(r1)
    # σ of a whole patch's ratio: the halves differ by √2 σ_half, and σ = σ_half / √2.
    noise = 1.4826 * float(np.median(np.abs(r0[both] - r1[both]))) / 2.0 if both.any() else float("nan")
    # Against the one view that is best overall (where it covers a patch): the other reading of
    # "no worse than the best single view".
    best_view = int(np.nanargmin(rms_view))
    vs_best = ratios[0, best_view][np.isfinite(ratios[0, best_view])]
    out.update(
        patch_vs_best_view_median=float(np.median(vs_best)) if vs_best.size else float("nan"),
        patch_vs_best_view_share_worse=float(np.mean(vs_best > 1.0)) if vs_best.size else float("nan"),
        patch_vs_best_view_share_worse_beyond_noise=float(np.mean(vs_best > 1.0 + 2.0 * noise))
        if vs_best.size
        else float("nan"),
    )
    out.update(
        patches_measured=int(worst.size),
        patch_ratio_max=float(worst.max()) if worst.size else float("nan"),
        patch_ratio_median=float(np.median(worst)) if worst.size else float("nan"),
        patch_ratio_p95=float(np.percentile(worst, 95)) if worst.size else float("nan"),
        patch_share_worse=float(np.mean(worst > 1.0)) if worst.size else float("nan"),
        patch_ratio_noise=noise,
        patch_share_worse_beyond_noise=float(np.mean(worst > 1.0 + 2.0 * noise)) if worst.size else float("nan"),
        patch_ratios=worst,
    )

    # Layer thickness at centres sampled from the views' overlap points.
    all_points = np.concatenate(view_points)
    all_signed = np.concatenate(view_signed)
    candidates = np.flatnonzero(np.concatenate(in_overlap))
    rng = np.random.default_rng(seed)
    centres = all_points[rng.choice(candidates, size=min(max_centres, candidates.size), replace=False)]
    k = 64
    _, ib = cKDTree(all_points).query(centres, k=k, distance_upper_bound=thickness_mm, workers=-1)
    _, ia = cKDTree(fused_points).query(centres, k=k, distance_upper_bound=thickness_mm, workers=-1)
    before = _spread(all_signed, ib, 5)
    after = _spread(fused_signed, ia, 5)
    both = np.isfinite(before) & np.isfinite(after)
    out.update(
        thickness_centres=int(both.sum()),
        thickness_before_um=_rms(before[both]) * 1e3,
        thickness_after_um=_rms(after[both]) * 1e3,
        thickness_before_p95_um=float(np.percentile(before[both], 95) * 1e3) if both.any() else float("nan"),
        thickness_after_p95_um=float(np.percentile(after[both], 95) * 1e3) if both.any() else float("nan"),
    )
    return out
