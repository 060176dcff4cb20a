"""Find an artefact's points among the post, the rod, the table and stray points.

Every threshold comes from the cloud itself:

1. the **local noise** ``sigma_local``: at a few thousand points a quadric is fitted to the
   24 nearest neighbours (so a sphere's curvature does not count as noise), and the median
   RMS residual is taken;
2. **RANSAC** with minimal samples (4 points for a sphere, 3 for a plane) scores candidates
   by the points within ``ransac_k · sigma_local``; a sphere candidate must also have its
   nominal radius within ``radius_tolerance`` (the artefact is known);
3. the candidate's points are **refined** by least squares, and the band is re-drawn from
   the fit's own robust sigma (1.4826 · MAD of the residuals): points within
   ``band_k · sigma_fit`` belong to the artefact, the rest of the region is background.

The fit itself (:mod:`pipeline.metrology.fit`) then runs on those points only; how many
were set aside at each step is reported.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from pipeline.metrology.fit import Plane, Sphere, fit_plane, fit_sphere, planes_through, spheres_through


@dataclass
class Segment:
    """Indices of an artefact's points in the cloud and how they were found.

    indices : (k,) int64 into the cloud; sigma_local_um : the cloud's local noise;
    sigma_fit_um : the robust sigma of the refined fit; band_um : the half-width kept.
    """

    indices: np.ndarray
    shape: Sphere | Plane
    sigma_local_um: float
    sigma_fit_um: float
    band_um: float
    candidates: int


def local_noise(points: np.ndarray, sample: int = 3000, k: int = 24, seed: int = 0) -> float:
    """Median RMS residual (mm) of local quadric fits at ``sample`` random points.

    points : (n, 3) mm. Each neighbourhood is put in its principal frame and
    ``w = a + b u + c v + d u² + e uv + f v²`` is fitted; the RMS is corrected for the 6
    fitted parameters (``sqrt(k / (k - 6))``).
    """
    n = len(points)
    if n < k + 1:
        return float("nan")
    rng = np.random.default_rng(seed)
    idx = rng.choice(n, size=min(sample, n), replace=False)
    _, nb = cKDTree(points).query(points[idx], k=k)
    local = points[nb]  # (m, k, 3)
    local = local - local.mean(axis=1, keepdims=True)
    cov = np.einsum("mki,mkj->mij", local, local)
    _, vecs = np.linalg.eigh(cov)  # ascending: column 0 is the normal
    uvw = np.einsum("mki,mij->mkj", local, vecs)
    w, u, v = uvw[..., 0], uvw[..., 1], uvw[..., 2]
    A = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=-1)  # (m, k, 6)
    AtA = np.einsum("mki,mkj->mij", A, A) + 1e-12 * np.eye(6)
    Atb = np.einsum("mki,mk->mi", A, w)
    coef = np.linalg.solve(AtA, Atb[..., None])[..., 0]
    res = w - np.einsum("mki,mi->mk", A, coef)
    rms = np.sqrt((res**2).mean(axis=1) * k / (k - 6))
    return float(np.median(rms))


def robust_sigma(residuals: np.ndarray) -> float:
    """1.4826 · median absolute deviation from the median (mm): sigma for Gaussian noise."""
    r = np.asarray(residuals)
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


def _ransac(
    points: np.ndarray,
    minimal: int,
    solve,
    score_residuals,
    threshold: float,
    iterations: int,
    rng: np.random.Generator,
    batch: int = 256,
):
    """Best candidate (most points within ``threshold``) over ``iterations`` minimal samples."""
    n = len(points)
    best, best_count = None, -1
    # Score on a random subset: enough for ranking, cheap on millions of points.
    probe = points[rng.choice(n, size=min(n, 20_000), replace=False)]
    for start in range(0, iterations, batch):
        m = min(batch, iterations - start)
        pick = np.stack([rng.choice(n, size=minimal, replace=False) for _ in range(m)])
        cands = solve(points[pick])
        for j in range(m):
            r = score_residuals(probe, cands, j)
            if r is None:
                continue
            count = int(np.count_nonzero(np.abs(r) < threshold))
            if count > best_count:
                best, best_count = (cands, j), count
    return best, best_count


def _band(points: np.ndarray, shape_fit, residuals_of, start, first: np.ndarray, band_k: float, rounds: int = 4):
    """Refine a shape on the points within ``band_k`` robust sigmas of it, a few rounds.

    first : (n,) bool, RANSAC's inliers: the first sigma is theirs.
    """
    shape = shape_fit(points[first], start)
    r = residuals_of(shape, points)
    sigma = robust_sigma(r[first])
    keep = np.abs(r) < band_k * sigma
    for _ in range(rounds):
        if keep.sum() < 10:
            break
        shape = shape_fit(points[keep], shape)
        r = residuals_of(shape, points)
        sigma = robust_sigma(r[keep])
        new = np.abs(r) < band_k * sigma
        if np.array_equal(new, keep):
            break
        keep = new
    return shape, keep, sigma


def find_sphere(
    points: np.ndarray,
    nominal_radius_mm: float,
    *,
    ransac_k: float = 10.0,
    band_k: float = 10.0,
    radius_tolerance: float = 0.05,
    iterations: int = 2000,
    seed: int = 0,
    sigma_local_mm: float | None = None,
) -> Segment | None:
    """The sphere of radius about ``nominal_radius_mm`` with the most points on it.

    points : (n, 3) mm. Returns None when no candidate holds 50 points.
    """
    rng = np.random.default_rng(seed)
    sigma0 = sigma_local_mm if sigma_local_mm is not None else local_noise(points)
    # A floor of 1 µm keeps a noise-free cloud (a test) from a zero threshold.
    threshold = ransac_k * max(sigma0, 1e-3)
    lo, hi = nominal_radius_mm * (1 - radius_tolerance), nominal_radius_mm * (1 + radius_tolerance)

    def score(probe, cands, j):
        c, r = cands[0][j], cands[1][j]
        if not np.isfinite(r) or not (lo < r < hi):
            return None
        return np.linalg.norm(probe - c, axis=1) - r

    best, count = _ransac(points, 4, spheres_through, score, threshold, iterations, rng)
    if best is None or count < 50 * min(1.0, 20_000 / max(len(points), 1)):
        return None
    (centres, radii), j = best
    start = Sphere(centre=centres[j], radius=float(radii[j]))
    # Only the region near the candidate takes part (other spheres, the post's far end).
    near = np.nonzero(np.linalg.norm(points - start.centre, axis=1) < start.radius + 20 * threshold)[0]
    first = np.abs(start.residuals(points[near])) < threshold
    shape, keep, sigma = _band(
        points[near], lambda p, s: fit_sphere(p, s), lambda s, p: s.residuals(p), start, first, band_k
    )
    return Segment(
        indices=near[keep],
        shape=shape,
        sigma_local_um=sigma0 * 1e3,
        sigma_fit_um=sigma * 1e3,
        band_um=band_k * sigma * 1e3,
        candidates=len(near),
    )


def find_plane(
    points: np.ndarray,
    *,
    ransac_k: float = 10.0,
    band_k: float = 10.0,
    iterations: int = 1000,
    seed: int = 0,
    sigma_local_mm: float | None = None,
) -> Segment | None:
    """The plane with the most points on it. points : (n, 3) mm. None if under 50 points."""
    rng = np.random.default_rng(seed)
    sigma0 = sigma_local_mm if sigma_local_mm is not None else local_noise(points)
    threshold = ransac_k * max(sigma0, 1e-3)

    def score(probe, cands, j):
        p, nrm = cands[0][j], cands[1][j]
        if not np.all(np.isfinite(nrm)):
            return None
        return (probe - p) @ nrm

    best, _ = _ransac(points, 3, planes_through, score, threshold, iterations, rng)
    if best is None:
        return None
    (pts, normals), j = best
    start = Plane(point=pts[j], normal=normals[j])
    first = np.abs(start.residuals(points)) < threshold
    if first.sum() < 50:
        return None
    shape, keep, sigma = _band(points, lambda p, s: fit_plane(p), lambda s, p: s.residuals(p), start, first, band_k)
    return Segment(
        indices=np.nonzero(keep)[0],
        shape=shape,
        sigma_local_um=sigma0 * 1e3,
        sigma_fit_um=sigma * 1e3,
        band_um=band_k * sigma * 1e3,
        candidates=len(points),
    )
