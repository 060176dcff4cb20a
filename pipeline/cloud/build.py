"""Observations of one view to its point cloud: triangulate, crop, normals.

Triangulation and the working-volume crop run as one compiled pass over the
observations (``pipeline.cloud.kernels.solve_and_crop``): each point goes through the
tables and the cylinder, and only the kept points are written.
The few the tables cannot certify go to the exact solver afterwards.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.cloud.kernels import CylinderShape, solve_and_crop
from pipeline.cloud.normals import GRID_NORMAL, NO_NORMAL, PCA_NORMAL, estimate_normals
from pipeline.cloud.params import CloudParams
from pipeline.cloud.pixels import triangulate_pixels
from pipeline.cloud.triangulate import fast_rig, kernel_columns, triangulate_exact
from pipeline.cloud.volume import Cylinder, resolve_volume
from pipeline.errors import StageError
from pipeline.parallel import DEFAULT_THREADS, run_parallel, split_range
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


def build_cloud(
    x: np.ndarray,
    y: np.ndarray,
    column: np.ndarray,
    quality: np.ndarray,
    white: np.ndarray,
    calib: Calibration,
    params: CloudParams | None = None,
    threads: int = DEFAULT_THREADS,
    grid_column: np.ndarray | None = None,
) -> Cloud:
    """The cloud of one view's decoded observations.

    x : (n,) float64 camera column, sub-pixel; y : (n,) float64 camera row (integer-valued);
    column : (n,) int32 projector column, or float64 column coordinate (stripe edges, phase:
    their points come from the compiled exact solver, ``pipeline.cloud.pixels``);
    quality : (n,) float32; white : (n,) float32 grey.
    grid_column : (n,) int, each observation's index along its row in the grid the normals
        step along (``Observations.grid_column``: the column for lines, the camera column
        for pixels); default the column.
    calib : the rig calibration; params : the stage's settings (defaults if None).
    threads : threads for the compiled passes (does not change the result).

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
    points, keep, n_valid, volume_stats = _triangulate_and_crop(x, y, column, calib, params, threads)
    timings["triangulate_and_crop"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    row, col = np.take(y, keep), np.take(column if grid_column is None else np.asarray(grid_column).ravel(), keep)
    normals, source = estimate_normals(
        points,
        row,
        col,
        max_edge_mm=params.normal_max_edge_mm,
        min_sine=params.normal_min_sine,
        pca_neighbours=params.pca_neighbours,
        pca_radius_mm=params.pca_radius_mm,
        pca_min_neighbours=params.pca_min_neighbours,
        threads=threads,
    )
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
    return Cloud(
        points=points,
        normals=normals,
        grey=np.take(white, keep),
        quality=np.take(quality, keep),
        row=row.astype(np.int32),
        column=(col if np.issubdtype(col.dtype, np.integer) else np.rint(col)).astype(np.int32),
        stats=stats,
    )


def _triangulate_and_crop(x, y, column, calib: Calibration, params: CloudParams, threads: int = 1):
    """:func:`triangulate` then :func:`working_volume_mask`, fused (the points outside the
    volume are never stored).

    x, y : (n,) float64; column : (n,) int or float (as :func:`build_cloud`'s).
    threads : the pass runs on this many contiguous pieces of the observations at once.
    Returns points (m, 3) float64 of the kept observations (valid and inside), keep (m,)
    intp their indices (ascending), the number of valid observations and the volume stats.
    """
    opts = dict(
        tol_px=params.max_residual_px,
        max_camera_error_px=params.max_camera_error_px,
        min_angle_deg=params.min_angle_deg,
        projector_row_margin_px=params.projector_row_margin_px,
    )
    n = len(x)
    turntable = calib.turntable
    cylinder = Cylinder(turntable, *resolve_volume(params, calib)) if turntable is not None else None
    # Tables for whole columns only (a column coordinate such as c - 0.5 or a phase is not one).
    rig = fast_rig(calib, **opts) if n and np.issubdtype(column.dtype, np.integer) else None
    everything = rig is None  # the tables are not usable (or nothing to do): all to the exact solver
    if everything:
        points, keep, redo = np.empty((0, 3)), np.empty(0, dtype=np.intp), np.arange(n)
    else:
        points, keep, redo = np.empty((n, 3)), np.empty(n, dtype=np.intp), np.empty(n, dtype=np.intp)
        shape, counts = (
            (cylinder.shape, cylinder.counts) if cylinder is not None else (_EVERYWHERE, np.zeros(3, dtype=np.int64))
        )
        c = kernel_columns(column)

        def solve(piece: tuple[int, int]) -> tuple[int, int, np.ndarray]:
            a, b = piece  # writes only rows a … b - 1 of points, keep and redo
            piece_counts = np.zeros(3, dtype=np.int64)
            m, r = solve_and_crop(rig, x[a:b], y[a:b], c[a:b], shape, points[a:b], keep[a:b], redo[a:b], piece_counts)
            return m, r, piece_counts

        pieces = split_range(n, threads)
        m = r = 0
        for (a, _), (mp, rp, piece_counts) in zip(pieces, run_parallel(solve, pieces, threads, "p3d-cloud")):
            # Each piece's results to follow the previous piece's (overlaps copy as if buffered).
            points[m : m + mp] = points[a : a + mp]
            np.add(keep[a : a + mp], a, out=keep[m : m + mp])
            np.add(redo[a : a + rp], a, out=redo[r : r + rp])
            m, r = m + mp, r + rp
            counts += piece_counts
        points, keep, redo = points[:m], keep[:m], redo[:r]
    n_valid = n - len(redo)
    if len(redo):  # left to the exact solver: counted and cropped as the others
        # (All of them: the arrays as they are, no copies through redo.)
        xr, yr, cr = (x, y, column) if everything else (x[redo], y[redo], column[redo])
        if np.issubdtype(column.dtype, np.integer):  # what the tables left: triangulate()'s own fallback
            pr, vr = triangulate_exact(xr, yr, cr, calib, max_iterations=params.max_iterations, **opts)
            early = None
        else:
            pr, vr, early = _exact(xr, yr, cr, calib, params, opts, threads, cylinder)
        n_valid += int(np.count_nonzero(vr))
        if early is not None and cylinder is not None:  # dropped unsolved: outside, as if solved
            below, above = int(np.count_nonzero(early == 1)), int(np.count_nonzero(early == 2))
            n_valid += below + above
            cylinder.counts[1] += below
            cylinder.counts[2] += above
        if cylinder is not None:
            ir = np.empty(len(redo), dtype=bool)
            cylinder.block(pr[:, 0], pr[:, 1], pr[:, 2], ir)
        else:
            ir = vr
        if len(keep):
            at = np.searchsorted(keep, redo[ir])
            keep = np.insert(keep, at, redo[ir])
            points = np.insert(points, at, pr[ir], axis=0)
        else:  # all from the exact solver (pixel observations): nothing to merge into
            keep, points = (np.flatnonzero(ir) if everything else redo[ir]), pr[ir]
    if cylinder is not None:
        volume_stats = cylinder.stats()
    else:
        volume_stats = {
            "volume": "not cropped: the calibration has no turntable",
            "outside_radius": 0,
            "below": 0,
            "above": 0,
        }
    return points, keep, n_valid, volume_stats


def _exact(x, y, column, calib: Calibration, params: CloudParams, opts: dict, threads: int, cylinder=None):
    """The exact solver's points and validity, (m, 3) and (m,): compiled for observations on
    the pixel grid (``pipeline.cloud.pixels``, the same results), numpy for the others; in
    ``threads`` pieces. With a ``cylinder``, also (m,) uint8: 1 / 2 where a pixel observation
    was dropped unsolved as certainly below / above it (``triangulate_pixels``'s ``outside``),
    else None."""
    n = len(x)
    points, valid = np.empty((n, 3)), np.empty(n, dtype=bool)
    outside = np.zeros(n, np.uint8) if cylinder is not None else None

    def solve(piece: tuple[int, int]) -> None:
        a, b = piece
        triangulate_pixels(  # writes its rows of points and valid
            x[a:b],
            y[a:b],
            column[a:b],
            calib,
            max_iterations=params.max_iterations,
            volume=cylinder,
            outside=outside[a:b] if outside is not None else None,
            points=points[a:b],
            valid=valid[a:b],
            **opts,
        )

    run_parallel(solve, split_range(n, threads), threads, "p3d-cloud")
    return points, valid, outside


#: :attr:`Cylinder.shape` of a cylinder without bounds: every finite point is inside.
_EVERYWHERE = CylinderShape(o0=0.0, o1=0.0, o2=0.0, a0=0.0, a1=0.0, a2=1.0, r2_max=np.inf, z_min=-np.inf, z_max=np.inf)


def _drop(a: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``a`` without ``rows`` (ascending indices), compacted in place when they are few
    (then a view of ``a``: no fresh memory, which costs more than the copy here)."""
    if len(rows) > 64:
        return np.delete(a, rows, axis=0)
    n = len(a)
    ends = np.append(rows[1:], n)
    for j, (r, e) in enumerate(zip(rows.tolist(), ends.tolist())):
        a[r - j : e - j - 1] = a[r + 1 : e]  # overlapping: numpy copies as if through a buffer
    return a[: n - len(rows)]


def _check_inputs(x, y, column, quality, white):
    """The observation arrays as 1-D arrays of their working dtypes, one length."""
    arrays = (
        np.asarray(x, dtype=np.float64).ravel(),
        np.asarray(y, dtype=np.float64).ravel(),
        np.asarray(column).ravel(),
        np.asarray(quality, dtype=np.float32).ravel(),
        np.asarray(white, dtype=np.float32).ravel(),
    )
    lengths = {len(a) for a in arrays}
    if len(lengths) != 1:
        names = ("x", "y", "column", "quality", "white")
        raise StageError(
            "observation arrays differ in length: " + ", ".join(f"{n}={len(a)}" for n, a in zip(names, arrays))
        )
    return arrays
