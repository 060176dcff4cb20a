"""The working volume: a cylinder about the turntable axis, standing on the table top.

Whatever lies outside it (the table, the background, the turntable's own base, stray
reflections) is not the object; cropping it per view keeps it out of registration and
fusion.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pipeline.geometry import turntable_basis
from pipeline.session import Turntable


def to_turntable_frame(points: np.ndarray, turntable: Turntable) -> np.ndarray:
    """Camera-frame points in the turntable frame.

    points : (n, 3) float64, mm, camera frame.
    Returns (n, 3) float64, mm: x toward the camera, z up along the axis, 0 on the table top.
    """
    origin = turntable.origin_array
    M = turntable_basis(origin, turntable.axis_array)
    return (points - origin) @ M.T


def working_volume_mask(points: np.ndarray, turntable: Turntable | None, radius_mm: float,
                        z_min_mm: float, z_max_mm: float) -> tuple[np.ndarray, dict[str, Any]]:
    """Which points lie in the working volume.

    points : (n, 3) float64, mm, camera frame (NaN rows are outside).
    turntable : the calibration's turntable; None keeps every finite point.
    radius_mm : the cylinder's radius about the axis.
    z_min_mm, z_max_mm : its bottom and top, height above the table top.

    Returns keep : (n,) bool, and stats: ``volume`` (``"cylinder"`` or a sentence saying
    why nothing was cropped), ``outside_radius``, ``below``, ``above`` (counts of finite
    points dropped for each reason; a point both too far and too low counts as too far).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    finite = np.isfinite(points).all(axis=1)
    if turntable is None:
        return finite, {"volume": "not cropped: the calibration has no turntable",
                        "outside_radius": 0, "below": 0, "above": 0}
    with np.errstate(invalid="ignore"):
        p = to_turntable_frame(points, turntable)
        r2 = p[:, 0] ** 2 + p[:, 1] ** 2
        far = finite & (r2 > radius_mm * radius_mm)
        below = finite & ~far & (p[:, 2] < z_min_mm)
        above = finite & ~far & (p[:, 2] > z_max_mm)
    keep = finite & ~(far | below | above)
    return keep, {"volume": "cylinder", "outside_radius": int(far.sum()),
                  "below": int(below.sum()), "above": int(above.sum())}
