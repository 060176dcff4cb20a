"""Deviation of a scan from a reference model: best-fit alignment, then signed distances.

1. **Distance to the reference.** The reference's triangles are split until no edge is longer
   than 1/100 of its size (a CAD STL has huge facets), their centroids go in a kd-tree, and
   each point's closest point is the exact one over its 8 nearest centroids' triangles
   (:func:`pipeline.metrics.closest_points_on_triangles`); the sign is that of the closest
   triangle's normal (+ outside the reference's material).
2. **Alignment** (``compare.align``): robust point-to-plane ICP of the scan onto the reference
   (Tukey weights on the robust spread, the pair distance narrowed each step to 5 spreads,
   damped so a symmetric shape's free motions stay put), optionally after a coarse alignment of
   the principal axes. The ICP's linearisation is :mod:`pipeline.register.icp`'s.
3. **Deviation** of every scan point after alignment, its statistics, and the share within the
   tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from pipeline.errors import StageError
from pipeline.metrics import closest_points_on_triangles
from pipeline.metrology.params import CompareParams
from pipeline.register.icp import robust_weights
from pipeline.register.rigid import apply_twist, rotation_angle_deg


class MeshDistance:
    """Closest points and signed distances to a triangle mesh.

    vertices : (v, 3) float64 mm; faces : (f, 3) int. ``max_edge_mm`` (default: 1/100 of the
    bounding-box diagonal) bounds the facets, so the nearest centroids hold the nearest facet.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, max_edge_mm: float | None = None, k: int = 8):
        vertices = np.asarray(vertices, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int64)
        limit = max_edge_mm or float(np.linalg.norm(np.ptp(vertices, axis=0))) / 100.0
        tri = vertices[faces]
        long = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1) > limit
        if long.any():  # split only the long facets (topology does not matter for distances)
            import trimesh

            v, f = trimesh.remesh.subdivide_to_size(vertices, faces[long], max_edge=limit, max_iter=20)
            tri = np.concatenate([tri[~long], v[f]])
        self.tri = tri
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        self.normals = n / (np.linalg.norm(n, axis=1, keepdims=True) + 1e-300)
        self.tree = cKDTree(tri.mean(axis=1))
        self.k = min(k, len(tri))

    def closest(self, points: np.ndarray, chunk: int = 200_000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """points : (n, 3) mm → closest points (n, 3), their facets' normals (n, 3), signed distance (n,) mm."""
        points = np.asarray(points, dtype=np.float64)
        q_out = np.empty_like(points)
        n_out = np.empty_like(points)
        s_out = np.empty(len(points))
        for s in range(0, len(points), chunk):
            p = points[s : s + chunk]
            _, idx = self.tree.query(p, k=self.k, workers=-1)
            idx = idx.reshape(len(p), -1)
            best = np.full(len(p), np.inf)
            bq, bn = np.zeros_like(p), np.zeros_like(p)
            for j in range(idx.shape[1]):
                t = self.tri[idx[:, j]]
                q = closest_points_on_triangles(p, t[:, 0], t[:, 1], t[:, 2])
                d = np.linalg.norm(p - q, axis=1)
                better = d < best
                best[better] = d[better]
                bq[better] = q[better]
                bn[better] = self.normals[idx[better, j]]
            sign = np.where(np.einsum("ij,ij->i", p - bq, bn) >= 0, 1.0, -1.0)
            q_out[s : s + chunk], n_out[s : s + chunk], s_out[s : s + chunk] = bq, bn, sign * best
        return q_out, n_out, s_out


def transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ T[:3, :3].T + T[:3, 3]


@dataclass
class Alignment:
    """matrix : (4, 4) scan → reference frame; iterations; rms_um of the last step's pairs;
    pairs : how many sample points took part in the last step."""

    matrix: np.ndarray
    iterations: int
    rms_um: float
    pairs: int


def icp(
    points: np.ndarray,
    reference: MeshDistance,
    T0: np.ndarray,
    max_distance_mm: float,
    iterations: int = 60,
    tukey_k: float = 4.685,
) -> Alignment:
    """Robust point-to-plane ICP of ``points`` (m, 3) mm onto ``reference`` from pose ``T0``."""
    T = T0.copy()
    dmax = max_distance_mm
    scale = float(np.linalg.norm(np.ptp(points, axis=0))) or 1.0
    rms, used, it = float("nan"), 0, 0
    for it in range(1, iterations + 1):  # noqa: B007  (it: the count reported after the loop)
        X = transform(T, points)
        _, n, s = reference.closest(X)
        ok = np.abs(s) < dmax
        used = int(ok.sum())
        if used < 6:
            break
        r, Xo, no = s[ok], X[ok], n[ok]
        w = robust_weights(r, "tukey", tukey_k)
        J = np.concatenate([np.cross(Xo, no), no], axis=1)
        H = J.T @ (J * w[:, None])
        g = J.T @ (w * r)
        # Damping: a sphere's rotations or a plane's in-plane motions are free; keep them still.
        H += 1e-9 * np.trace(H) * np.eye(6)
        xi = np.linalg.solve(H, -g)
        T = apply_twist(xi, T)
        rms = float(np.sqrt(np.average(r**2, weights=np.maximum(w, 1e-12)))) * 1e3
        spread = 1.4826 * float(np.median(np.abs(r)))
        dmax = min(dmax, max(5.0 * spread, 1e-3))
        if np.linalg.norm(xi[:3]) * scale < 1e-7 and np.linalg.norm(xi[3:]) < 1e-7:
            break
    return Alignment(matrix=T, iterations=it, rms_um=rms, pairs=used)


def principal_starts(points: np.ndarray, reference_vertices: np.ndarray) -> list[np.ndarray]:
    """Coarse poses (4, 4) mapping the scan's principal axes onto the reference's: the four
    proper sign choices (features: centroid and axes of inertia)."""

    def axes(p):
        c = p.mean(axis=0)
        _, _, vt = np.linalg.svd(p - c, full_matrices=False)
        return c, vt.T

    cs, As = axes(points)
    cr, Ar = axes(reference_vertices)
    starts = []
    for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        D = np.diag([sx, sy, sx * sy * np.linalg.det(As) * np.linalg.det(Ar)])
        R = Ar @ D @ As.T
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = cr - R @ cs
        starts.append(T)
    return starts


def deviation_summary(dev_mm: np.ndarray, tolerance_um: float) -> dict[str, float]:
    """Statistics of signed deviations (µm) and the share within ±tolerance."""
    d = dev_mm * 1e3
    p = np.percentile(d, [1, 5, 50, 95, 99])
    return {
        "n": len(d),
        "mean_um": float(d.mean()),
        "std_um": float(d.std()),
        "rms_um": float(np.sqrt(np.mean(d**2))),
        "median_um": float(p[2]),
        "median_abs_um": float(np.median(np.abs(d))),
        "p1_um": float(p[0]),
        "p5_um": float(p[1]),
        "p95_um": float(p[3]),
        "p99_um": float(p[4]),
        "min_um": float(d.min()),
        "max_um": float(d.max()),
        "tolerance_um": tolerance_um,
        "within_tolerance": float(np.mean(np.abs(d) <= tolerance_um)),
    }


@dataclass
class Comparison:
    """aligned : (n, 3) scan points in the reference frame, mm; deviation_mm : (n,) signed."""

    aligned: np.ndarray
    deviation_mm: np.ndarray
    alignment: Alignment
    summary: dict
    overlap: float


def compare_points(
    points: np.ndarray,
    reference: MeshDistance,
    reference_vertices: np.ndarray,
    params: CompareParams,
    where: str = "the reference",
    seed: int = 0,
) -> Comparison:
    """Align ``points`` (n, 3) mm to the reference and measure every point's signed deviation.

    Raises StageError naming ``where`` when the two do not overlap (fewer than
    ``min_overlap`` of the points within ``max_distance_mm`` after the alignment).
    """
    rng = np.random.default_rng(seed)
    sample = points[rng.choice(len(points), size=min(len(points), params.sample), replace=False)]
    T0 = np.eye(4)
    if params.align == "none":
        al = Alignment(matrix=T0, iterations=0, rms_um=float("nan"), pairs=len(sample))
    else:
        starts = [T0]
        if params.align == "initial+icp":
            diag = float(np.linalg.norm(np.ptp(reference_vertices, axis=0)))
            coarse = sample[:: max(1, len(sample) // 5000)]
            trials = [
                icp(coarse, reference, T, diag / 10, iterations=30)
                for T in principal_starts(sample, reference_vertices)
            ]
            starts = [min(trials, key=lambda a: (-a.pairs / len(coarse) // 0.05, a.rms_um)).matrix]
        al = icp(sample, reference, starts[0], params.max_distance_mm)
    # The overlap on the sample first: a reference far from the scan is refused without measuring it all.
    _, _, dev = reference.closest(transform(al.matrix, sample[:: max(1, len(sample) // 5000)]))
    overlap = float(np.mean(np.abs(dev) <= params.max_distance_mm))
    if overlap >= params.min_overlap:
        aligned = transform(al.matrix, points)
        _, _, dev = reference.closest(aligned)
        overlap = float(np.mean(np.abs(dev) <= params.max_distance_mm))
    if overlap < params.min_overlap:
        raise StageError(
            f"does not overlap the scan: after alignment only {overlap:.1%} of the scan's points lie "
            f"within {params.max_distance_mm:g} mm of it (compare.min_overlap is "
            f"{params.min_overlap:.0%}); is it the right model, in the scan's frame? "
            "(--set compare.align=initial+icp aligns from scratch)",
            where,
        )
    summary = deviation_summary(dev, params.tolerance_um)
    summary["alignment_rotation_deg"] = rotation_angle_deg(al.matrix[:3, :3])
    summary["alignment_translation_mm"] = float(np.linalg.norm(al.matrix[:3, 3]))
    return Comparison(aligned=aligned, deviation_mm=dev, alignment=al, summary=summary, overlap=overlap)
