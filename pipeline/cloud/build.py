"""Observations of one view to its point cloud: triangulate, crop, normals."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.cloud.normals import GRID_NORMAL, NO_NORMAL, PCA_NORMAL, estimate_normals
from pipeline.cloud.params import CloudParams
from pipeline.cloud.triangulate import FAST_BLOCK, fast_blocks, triangulate_exact
from pipeline.cloud.volume import Cylinder
from pipeline.errors import StageError
from pipeline.session import Calibration


@dataclass
class Cloud:
    """One view's cloud, camera frame.

    points : (n, 3) float64, mm, camera frame.
    normals : (n, 3) float32, unit, facing the camera (zero where none, only if
        ``CloudParams.drop_without_normal`` is off).
    grey : (n,) float32, the white image's grey value at the observation.
    quality : (n,) float32, the decoder's quality of the observation.
    row : (n,) int32, camera row of the observation (provenance).
    column : (n,) int32, projector column of the observation (provenance).
    stats : counts per reason a point was dropped, and timings.
    """

    points: np.ndarray
    normals: np.ndarray
    grey: np.ndarray
    quality: np.ndarray
    row: np.ndarray
    column: np.ndarray
    stats: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.points)


def build_cloud(x: np.ndarray, y: np.ndarray, column: np.ndarray, quality: np.ndarray,
                white: np.ndarray, calib: Calibration, params: CloudParams | None = None) -> Cloud:
    """The cloud of one view's decoded observations.

    x : (n,) float64 camera column, sub-pixel; y : (n,) float64 camera row (integer-valued);
    column : (n,) int32 projector column; quality : (n,) float32; white : (n,) float32 grey.
    calib : the rig calibration; params : the stage's settings (defaults if None).

    Returns a :class:`Cloud` of the observations that triangulate, lie in the working
    volume and (unless told otherwise) get a normal. ``stats`` holds ``observations``,
    ``not_triangulated``, ``outside_volume`` (with ``outside_radius``, ``below``, ``above``),
    ``no_normal``, ``points``, ``normals_grid``, ``normals_pca``, ``volume`` and ``seconds``.
    """
    params = params or CloudParams()
    arrays = _check_inputs(x, y, column, quality, white)
    x, y, column, quality, white = arrays
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    points, keep, n_valid, volume_stats, crop_seconds = _triangulate_and_crop(x, y, column, calib, params)
    timings["triangulate"] = time.perf_counter() - t0 - crop_seconds
    timings["crop"] = crop_seconds

    t0 = time.perf_counter()
    row, col = np.take(y, keep), np.take(column, keep)
    normals, source = estimate_normals(
        points, row, col, max_edge_mm=params.normal_max_edge_mm,
        min_sine=params.normal_min_sine, pca_neighbours=params.pca_neighbours,
        pca_radius_mm=params.pca_radius_mm, pca_min_neighbours=params.pca_min_neighbours)
    timings["normals"] = time.perf_counter() - t0

    no_normal = source == NO_NORMAL
    n_no_normal = int(np.count_nonzero(no_normal))
    n_inside = len(keep)
    if params.drop_without_normal and n_no_normal:
        drop = np.flatnonzero(no_normal)
        keep, row, col, points, normals, source = (_drop(a, drop) for a in (keep, row, col, points, normals, source))

    stats: dict[str, Any] = {
        "observations": int(len(x)),
        "not_triangulated": int(len(x)) - n_valid,
        "outside_volume": n_valid - n_inside,
        **volume_stats,
        "no_normal": n_no_normal,
        "no_normal_dropped": bool(params.drop_without_normal),
        "points": int(len(keep)),
        "normals_grid": int(np.count_nonzero(source == GRID_NORMAL)),
        "normals_pca": int(np.count_nonzero(source == PCA_NORMAL)),
        "seconds": {k: round(v, 6) for k, v in timings.items()},
    }
    return Cloud(points=points, normals=normals, grey=np.take(white, keep), quality=np.take(quality, keep),
                 row=row.astype(np.int32),
                 column=(col if np.issubdtype(col.dtype, np.integer) else np.rint(col)).astype(np.int32),
                 stats=stats)


def _triangulate_and_crop(x, y, column, calib: Calibration, params: CloudParams):
    """:func:`triangulate` then :func:`working_volume_mask`, fused block by block (the
    points outside the volume are never stored).

    Returns points (m, 3) of the kept observations (valid and inside), keep (m,) their
    indices (ascending), the number of valid observations, the volume stats and the
    seconds spent cropping.
    """
    opts = dict(tol_px=params.max_residual_px, max_camera_error_px=params.max_camera_error_px,
                min_angle_deg=params.min_angle_deg, max_iterations=params.max_iterations,
                projector_row_margin_px=params.projector_row_margin_px)
    n = len(x)
    turntable = calib.turntable
    cylinder = Cylinder(turntable, params.radius_mm, params.z_min_mm, params.z_max_mm, FAST_BLOCK) \
        if turntable is not None else None
    points = np.empty((n, 3))
    keep = np.empty(n, dtype=np.intp)
    m = n_valid = done = 0
    crop = 0.0
    m_buf = min(FAST_BLOCK, max(n, 1))
    X, Y, inside = np.empty(m_buf), np.empty(m_buf), np.empty(m_buf, dtype=bool)
    xyz = np.empty((m_buf, 3))
    redo = []
    for sl, xn, yn, z, ok in fast_blocks(x, y, column, calib, **opts):
        k = sl.stop - sl.start
        done += k
        t0 = time.perf_counter()
        bad = np.flatnonzero(~ok)
        if bad.size:  # left to the exact solver; out of the crop's counts
            redo.append(bad + sl.start)
            z[bad] = np.nan
        n_valid += k - bad.size
        Xk, Yk, ik = X[:k], Y[:k], inside[:k]
        np.multiply(z, xn, out=Xk)
        np.multiply(z, yn, out=Yk)
        if cylinder is not None:
            cylinder.block(Xk, Yk, z, ik)
        else:
            np.copyto(ik, ok)
        idx = np.flatnonzero(ik)
        c = len(idx)
        np.add(idx, sl.start, out=keep[m:m + c])
        block = xyz[:k]  # rows, then a gather of whole rows (into columns it is ~5x slower)
        for i, coord in enumerate((Xk, Yk, z)):
            block[:, i] = coord
        np.take(block, idx, axis=0, out=points[m:m + c], mode="clip")  # ("raise" with out buffers)
        m += c
        crop += time.perf_counter() - t0
    if done < n:  # the tables were not usable
        redo = [np.arange(n)]
    points, keep = points[:m], keep[:m]
    if redo:
        redo = np.concatenate(redo)
        pr, vr = triangulate_exact(x[redo], y[redo], column[redo], calib, **opts)
        n_valid += int(np.count_nonzero(vr))
        t0 = time.perf_counter()
        if cylinder is not None:
            ir = np.empty(len(redo), dtype=bool)
            for s in range(0, len(redo), FAST_BLOCK):
                e = min(s + FAST_BLOCK, len(redo))
                cylinder.block(pr[s:e, 0], pr[s:e, 1], pr[s:e, 2], ir[s:e])
        else:
            ir = vr
        at = np.searchsorted(keep, redo[ir])
        keep = np.insert(keep, at, redo[ir])
        points = np.insert(points, at, pr[ir], axis=0)
        crop += time.perf_counter() - t0
    if cylinder is not None:
        volume_stats = cylinder.stats()
    else:
        volume_stats = {"volume": "not cropped: the calibration has no turntable",
                        "outside_radius": 0, "below": 0, "above": 0}
    return points, keep, n_valid, volume_stats, crop


def _drop(a: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``a`` without ``rows`` (ascending indices), compacted in place when they are few
    (then a view of ``a``: no fresh memory, which costs more than the copy here)."""
    if len(rows) > 64:
        return np.delete(a, rows, axis=0)
    n = len(a)
    ends = np.append(rows[1:], n)
    for j, (r, e) in enumerate(zip(rows.tolist(), ends.tolist())):
        a[r - j:e - j - 1] = a[r + 1:e]  # overlapping: numpy copies as if through a buffer
    return a[:n - len(rows)]


def _check_inputs(x, y, column, quality, white):
    """The observation arrays as 1-D arrays of their working dtypes, one length."""
    arrays = (np.asarray(x, dtype=np.float64).ravel(), np.asarray(y, dtype=np.float64).ravel(),
              np.asarray(column).ravel(), np.asarray(quality, dtype=np.float32).ravel(),
              np.asarray(white, dtype=np.float32).ravel())
    lengths = {len(a) for a in arrays}
    if len(lengths) != 1:
        names = ("x", "y", "column", "quality", "white")
        raise StageError("observation arrays differ in length: "
                         + ", ".join(f"{n}={len(a)}" for n, a in zip(names, arrays)))
    return arrays
