"""Observations of one view to its point cloud: triangulate, crop, normals."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.cloud.normals import GRID_NORMAL, NO_NORMAL, PCA_NORMAL, estimate_normals
from pipeline.cloud.params import CloudParams
from pipeline.cloud.triangulate import triangulate
from pipeline.cloud.volume import working_volume_mask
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
    points, valid = triangulate(
        x, y, column, calib, tol_px=params.max_residual_px,
        max_camera_error_px=params.max_camera_error_px, min_angle_deg=params.min_angle_deg,
        max_iterations=params.max_iterations, projector_row_margin_px=params.projector_row_margin_px)
    timings["triangulate"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    inside, volume_stats = working_volume_mask(points, calib.turntable, params.radius_mm,
                                               params.z_min_mm, params.z_max_mm)
    keep = np.flatnonzero(valid & inside)
    timings["crop"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    normals, source = estimate_normals(
        points[keep], y[keep], column[keep], max_edge_mm=params.normal_max_edge_mm,
        min_sine=params.normal_min_sine, pca_neighbours=params.pca_neighbours,
        pca_radius_mm=params.pca_radius_mm, pca_min_neighbours=params.pca_min_neighbours)
    timings["normals"] = time.perf_counter() - t0

    no_normal = source == NO_NORMAL
    if params.drop_without_normal:
        keep, normals, source = keep[~no_normal], normals[~no_normal], source[~no_normal]

    stats: dict[str, Any] = {
        "observations": int(len(x)),
        "not_triangulated": int((~valid).sum()),
        "outside_volume": int((valid & ~inside).sum()),
        **volume_stats,
        "no_normal": int(no_normal.sum()),
        "no_normal_dropped": bool(params.drop_without_normal),
        "points": int(len(keep)),
        "normals_grid": int((source == GRID_NORMAL).sum()),
        "normals_pca": int((source == PCA_NORMAL).sum()),
        "seconds": {k: round(v, 6) for k, v in timings.items()},
    }
    return Cloud(points=points[keep], normals=normals, grey=white[keep], quality=quality[keep],
                 row=y[keep].astype(np.int32), column=np.rint(column[keep]).astype(np.int32),
                 stats=stats)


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
