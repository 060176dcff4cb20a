"""Observations of one view to its point cloud: triangulate, crop, normals."""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.cloud.normals import GRID_NORMAL, NO_NORMAL, PCA_NORMAL, estimate_normals
from pipeline.cloud.params import CloudParams
from pipeline.cloud.tables import rig_tables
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


def _triangulate_and_crop(x, y, column, calib: Calibration, params: CloudParams, threads: int = 2):
    """:func:`triangulate` then :func:`working_volume_mask`, fused block by block (the
    points outside the volume are never stored).

    The fast solver runs on ``threads`` contiguous parts of the observations at once (its
    blocks are long chains of numpy operations that release the GIL: two threads take
    ~0.6 of the time of one); the few points it cannot certify are solved exactly after.

    Returns points (m, 3) of the kept observations (valid and inside), keep (m,) their
    indices (ascending), the number of valid observations, the volume stats and the
    seconds spent cropping (summed over the threads).
    """
    opts = dict(tol_px=params.max_residual_px, max_camera_error_px=params.max_camera_error_px,
                min_angle_deg=params.min_angle_deg, max_iterations=params.max_iterations,
                projector_row_margin_px=params.projector_row_margin_px)
    n = len(x)
    turntable = calib.turntable

    def cylinder() -> Cylinder | None:
        return Cylinder(turntable, params.radius_mm, params.z_min_mm, params.z_max_mm, FAST_BLOCK) \
            if turntable is not None else None

    # Whole blocks per part, so that the blocks are those of a single-threaded run.
    n_blocks = -(-n // FAST_BLOCK)
    parts = max(1, min(int(threads), n_blocks))
    bounds = [min(n, FAST_BLOCK * (n_blocks * i // parts)) for i in range(parts + 1)]
    work = [(slice(bounds[i], bounds[i + 1]), cylinder()) for i in range(parts)]
    if parts == 1:
        results = [_fast_part(x, y, column, calib, opts, *work[0])]
    else:
        rig_tables(calib, params.projector_row_margin_px)  # built once, before the threads share it
        with ThreadPoolExecutor(parts, thread_name_prefix="p3d-cloud") as pool:
            results = list(pool.map(lambda w: _fast_part(x, y, column, calib, opts, *w), work))
    if any(r.done < r.size for r in results):  # the tables were not usable
        points, keep, n_valid, crop, redo = np.empty((0, 3)), np.empty(0, dtype=np.intp), 0, 0.0, np.arange(n)
        counts = np.zeros(3, dtype=np.int64)
    else:
        points = results[0].points if parts == 1 else np.concatenate([r.points for r in results])
        keep = results[0].keep if parts == 1 else np.concatenate([r.keep for r in results])
        n_valid = sum(r.n_valid for r in results)
        crop = sum(r.crop for r in results)
        redo = np.concatenate([r.redo for r in results])
        counts = sum((w[1].counts for w in work), np.zeros(3, dtype=np.int64)) if turntable is not None else None
    final = cylinder()
    if final is not None:
        final.counts = counts if counts is not None else final.counts
    if len(redo):
        pr, vr = triangulate_exact(x[redo], y[redo], column[redo], calib, **opts)
        n_valid += int(np.count_nonzero(vr))
        t0 = time.perf_counter()
        if final is not None:
            ir = np.empty(len(redo), dtype=bool)
            for s in range(0, len(redo), FAST_BLOCK):
                e = min(s + FAST_BLOCK, len(redo))
                final.block(pr[s:e, 0], pr[s:e, 1], pr[s:e, 2], ir[s:e])
        else:
            ir = vr
        at = np.searchsorted(keep, redo[ir])
        keep = np.insert(keep, at, redo[ir])
        points = np.insert(points, at, pr[ir], axis=0)
        crop += time.perf_counter() - t0
    if final is not None:
        volume_stats = final.stats()
    else:
        volume_stats = {"volume": "not cropped: the calibration has no turntable",
                        "outside_radius": 0, "below": 0, "above": 0}
    return points, keep, n_valid, volume_stats, crop


@dataclass
class _Part:
    """What :func:`_fast_part` found in its slice: kept points and their indices, the
    number certified, the indices left to the exact solver, how many observations the
    fast solver saw (``done`` < ``size``: the tables were not usable) and the crop's seconds."""

    points: np.ndarray
    keep: np.ndarray
    n_valid: int
    redo: np.ndarray
    done: int
    size: int
    crop: float


def _fast_part(x, y, column, calib: Calibration, opts: dict, part: slice, cylinder: Cylinder | None) -> _Part:
    """The fast solver and the crop on observations ``part`` (indices into the full arrays)."""
    lo = part.start
    xs, ys, cs = x[part], y[part], column[part]
    n = len(xs)
    points = np.empty((n, 3))
    keep = np.empty(n, dtype=np.intp)
    m = n_valid = done = 0
    crop = 0.0
    m_buf = min(FAST_BLOCK, max(n, 1))
    X, Y, inside = np.empty(m_buf), np.empty(m_buf), np.empty(m_buf, dtype=bool)
    xyz = np.empty((m_buf, 3))
    redo = []
    for sl, xn, yn, z, ok in fast_blocks(xs, ys, cs, calib, **opts):
        k = sl.stop - sl.start
        done += k
        t0 = time.perf_counter()
        bad = np.flatnonzero(~ok)
        if bad.size:  # left to the exact solver; out of the crop's counts
            redo.append(bad + (sl.start + lo))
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
        np.add(idx, sl.start + lo, out=keep[m:m + c])
        block = xyz[:k]  # rows, then a gather of whole rows (into columns it is ~5x slower)
        for i, coord in enumerate((Xk, Yk, z)):
            block[:, i] = coord
        np.take(block, idx, axis=0, out=points[m:m + c], mode="clip")  # ("raise" with out buffers)
        m += c
        crop += time.perf_counter() - t0
    redo_all = np.concatenate(redo) if redo else np.empty(0, dtype=np.intp)
    return _Part(points[:m], keep[:m], n_valid, redo_all, done, n, crop)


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
