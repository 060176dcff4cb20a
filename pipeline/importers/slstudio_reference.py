"""SLStudio's own reconstruction and the figures that compare a cloud with it.

``pointCloud.mat`` (MATLAB v5; ``skull_gray`` of SLStudio's example data) holds ``xyz``,
(1352, 1688, 3) float64, the authors' points in the camera frame of their calibration.xml, mm,
NaN where none: one point per camera row per 4-column stripe boundary (an edge-based cloud).

The figures (``docs/real-data.md``):

- :func:`nearest_distances`: for each reference point the distance to the nearest point of a
  cloud (median: agreement; share under 0.5 mm: coverage);
- :func:`quadric_noise`: the RMS residual of a cloud to a quadric fitted over each patch of
  a grid of ``patch_mm`` squares (in the plane across the mean viewing direction), the median
  over patches: the noise along the surface's normal with the shape taken out;
- :func:`ray_distances`: two clouds of one camera compared on the same camera rays.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.errors import SessionError


def load_point_cloud_mat(path: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """The authors' points (n, 3) float64 mm and their (row, column) array indices (n, 2) int."""
    import scipy.io

    path = Path(path)
    try:
        xyz = scipy.io.loadmat(str(path), variable_names=["xyz"])["xyz"]
    except (OSError, ValueError, KeyError, NotImplementedError) as exc:
        raise SessionError(f"cannot read SLStudio's pointCloud.mat: {exc}", path) from None
    if xyz.ndim != 3 or xyz.shape[2] != 3:
        raise SessionError(f"xyz is {xyz.shape}; expected (rows, columns, 3)", path)
    ok = np.isfinite(xyz).all(axis=2)
    rows, cols = np.nonzero(ok)
    return xyz[ok].astype(np.float64), np.stack([rows, cols], axis=1)


def nearest_distances(reference: np.ndarray, cloud: np.ndarray) -> np.ndarray:
    """(n,) mm: each reference point's distance to the nearest point of ``cloud`` (m, 3)."""
    from scipy.spatial import cKDTree

    return cKDTree(cloud).query(reference, k=1, workers=-1)[0]


def quadric_noise(
    points: np.ndarray, patch_mm: float = 3.0, min_points: int = 20, centres: np.ndarray | None = None
) -> tuple[float, np.ndarray]:
    """Median over patches of the RMS residual to a local quadric, mm; and the patch keys used.

    points : (n, 3) mm, camera frame. The patches are squares of ``patch_mm`` in the plane
    across the cloud's mean direction from the camera; each with at least ``min_points`` gets
    a plane by PCA, then ``w = a + b·s + c·t + d·s² + e·s·t + f·t²`` in the plane's frame by
    least squares, and its residual RMS. Patches whose PCA plane is steeper than 75° to the
    view are left out (their ``w`` is no height field). centres : (k, 2) int patch keys to
    restrict to (the same patches for two clouds); None: every patch.
    """
    view = points.mean(axis=0)
    view /= np.linalg.norm(view)
    a = np.cross(view, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(view, a)
    key = np.floor(np.stack([points @ a, points @ b], axis=1) / patch_mm).astype(np.int64)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, pts = key[order], points[order]
    change = np.flatnonzero(np.any(np.diff(key, axis=0) != 0, axis=1)) + 1
    starts, stops = np.r_[0, change], np.r_[change, len(pts)]
    wanted = None if centres is None else {tuple(c) for c in np.asarray(centres)}
    rms, used = [], []
    for s, e in zip(starts, stops):
        if e - s < min_points or (wanted is not None and tuple(key[s]) not in wanted):
            continue
        p = pts[s:e] - pts[s:e].mean(axis=0)
        _, _, vt = np.linalg.svd(p, full_matrices=False)
        n = vt[2]
        if abs(n @ view) < np.cos(np.radians(75.0)):
            continue
        u, v, w = p @ vt[0], p @ vt[1], p @ n
        design = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=1)
        coef, *_ = np.linalg.lstsq(design, w, rcond=None)
        rms.append(float(np.sqrt(np.mean((w - design @ coef) ** 2))))
        used.append(key[s])
    return (float(np.median(rms)) if rms else float("nan")), np.array(used, np.int64).reshape(-1, 2)


def ray_distances(
    points_a: np.ndarray, pixels_a: np.ndarray, points_b: np.ndarray, pixels_b: np.ndarray, max_gap_mm: float = 2.0
) -> np.ndarray:
    """Distances (m,) mm between cloud A's points and cloud B interpolated onto the same camera rays.

    points_a : (n, 3) with pixels_a (n, 2) their camera (x, y) (x sub-pixel, y a whole row);
    points_b : (k, 3) with pixels_b (k, 2) integer camera pixels (a per-pixel cloud). B is
    interpolated linearly between the pixels left and right of each A point on its row, where
    both exist and lie within ``max_gap_mm`` of each other (not across a depth edge).
    """
    bx, by = np.rint(pixels_b[:, 0]).astype(np.int64), np.rint(pixels_b[:, 1]).astype(np.int64)
    w = int(max(bx.max(), np.floor(pixels_a[:, 0]).max() + 2)) + 1
    flat = by * w + bx
    lookup = np.full(int(flat.max()) + w + 2, -1, np.int64)
    lookup[flat] = np.arange(len(flat))
    x0 = np.floor(pixels_a[:, 0]).astype(np.int64)
    ya = np.rint(pixels_a[:, 1]).astype(np.int64)
    f0 = ya * w + x0
    inside = (f0 >= 0) & (f0 + 1 < len(lookup))
    i0 = np.where(inside, lookup[np.clip(f0, 0, len(lookup) - 1)], -1)
    i1 = np.where(inside, lookup[np.clip(f0 + 1, 0, len(lookup) - 1)], -1)
    ok = (i0 >= 0) & (i1 >= 0)
    p0, p1 = points_b[i0[ok]], points_b[i1[ok]]
    ok_gap = np.linalg.norm(p1 - p0, axis=1) <= max_gap_mm
    t = (pixels_a[ok, 0] - x0[ok])[:, None]
    interp = (1 - t) * p0 + t * p1
    return np.linalg.norm(points_a[ok] - interp, axis=1)[ok_gap]


def plane_rms(points: np.ndarray, trim: float = 0.003) -> float:
    """RMS distance (mm) of points (n, 3) to their least-squares plane, refitted once without
    the ``trim`` share farthest from the first fit (the board's rim, a stray point)."""

    def fit(p):
        c = p.mean(axis=0)
        n = np.linalg.svd(p - c, full_matrices=False)[2][2]
        return np.abs((p - c) @ n)

    d = fit(points)
    keep = d <= np.quantile(d, 1.0 - trim)
    return float(np.sqrt(np.mean(fit(points[keep]) ** 2)))


def board_corners(shading: np.ndarray, inner_corners: tuple[int, int]) -> tuple[np.ndarray | None, str]:
    """Chessboard corners (m, 2) float64 camera px found on the shading image, and by which
    detector: OpenCV's classic detector (SLStudio's, ``CALIB_CB_ADAPTIVE_THRESH``, then
    ``cornerSubPix``), else ``findChessboardCornersSB`` (normalised, exhaustive); (None, "") if
    neither finds the board. inner_corners : (columns, rows)."""
    import cv2

    img = np.clip(shading / max(float(np.percentile(shading, 99.5)), 1e-6) * 255.0, 0, 255).astype(np.uint8)
    found, corners = cv2.findChessboardCorners(img, tuple(inner_corners), flags=cv2.CALIB_CB_ADAPTIVE_THRESH)
    if found:
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.01)
        corners = cv2.cornerSubPix(img, corners, (5, 5), (1, 1), criteria)
        return corners.reshape(-1, 2).astype(np.float64), "classic"
    found, corners = cv2.findChessboardCornersSB(
        img, tuple(inner_corners), flags=cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE
    )
    if found:
        return corners.reshape(-1, 2).astype(np.float64), "SB"
    return None, ""


def column_at(u: np.ndarray, x: float, y: float, half: int = 10, min_pixels: int = 50) -> float:
    """The column coordinate at camera point (x, y): a plane fitted to the valid pixels of ``u``
    (H, W; NaN invalid) in the (2·half + 1)² window about it (SLStudio's local homography,
    reduced to the one coordinate a column plane needs), evaluated at (x, y); NaN if too few."""
    h, w = u.shape
    x0, y0 = int(round(x)), int(round(y))
    ys, xs = np.mgrid[max(y0 - half, 0) : min(y0 + half + 1, h), max(x0 - half, 0) : min(x0 + half + 1, w)]
    vals = u[ys, xs]
    ok = np.isfinite(vals)
    if ok.sum() < min_pixels:
        return float("nan")
    design = np.stack([np.ones(ok.sum()), xs[ok] - x, ys[ok] - y], axis=1)
    coef, *_ = np.linalg.lstsq(design, vals[ok], rcond=None)
    resid = vals[ok] - design @ coef
    inl = np.abs(resid) <= max(3.0 * 1.4826 * float(np.median(np.abs(resid))), 1e-6)
    coef, *_ = np.linalg.lstsq(design[inl], vals[ok][inl], rcond=None)
    return float(coef[0])
