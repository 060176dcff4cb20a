"""The working volume: a cylinder about the turntable axis, standing on the table top.

Whatever lies outside it (the table, the background, the turntable's own base, stray
reflections) is not the object; cropping it per view keeps it out of registration and
fusion.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pipeline.cloud.kernels import CylinderShape, cylinder_block
from pipeline.geometry import turntable_basis
from pipeline.session import Turntable

#: Points per block of :func:`working_volume_mask` without a turntable.
BLOCK = 16384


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

    With ``d = X - origin``, the height is ``h = axis · d`` and the squared distance from
    the axis ``|d|^2 - h^2`` (:class:`Cylinder`, one compiled pass).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(points)
    keep = np.empty(n, dtype=bool)
    if turntable is None:
        with np.errstate(invalid="ignore"):
            for s in range(0, n, BLOCK):
                e = min(s + BLOCK, n)
                np.isfinite(points[s:e, 0], out=keep[s:e])
                keep[s:e] &= np.isfinite(points[s:e, 1])
                keep[s:e] &= np.isfinite(points[s:e, 2])
        return keep, {"volume": "not cropped: the calibration has no turntable",
                      "outside_radius": 0, "below": 0, "above": 0}
    cyl = Cylinder(turntable, radius_mm, z_min_mm, z_max_mm)
    cyl.block(points[:, 0], points[:, 1], points[:, 2], keep)
    return keep, cyl.stats()


class Cylinder:
    """The working volume test on points given as coordinate arrays.

    ``block`` writes which points are inside and counts the finite ones outside, by
    reason (as :func:`working_volume_mask`); ``stats`` gives the counts so far. Compiled
    code can test points itself with ``kernels.cylinder_test`` and ``shape`` (and add to
    ``counts``).
    """

    def __init__(self, turntable: Turntable, radius_mm: float, z_min_mm: float, z_max_mm: float):
        self.origin = turntable.origin_array
        self.axis = turntable_basis(self.origin, turntable.axis_array)[2]
        self.r2_max, self.z_min, self.z_max = radius_mm * radius_mm, z_min_mm, z_max_mm
        #: origin, axis, r2_max, z_min, z_max as floats: ``kernels.cylinder_test``'s
        #: :class:`pipeline.cloud.kernels.CylinderShape`.
        (o0, o1, o2), (a0, a1, a2) = map(float, self.origin), map(float, self.axis)
        self.shape = CylinderShape(o0=o0, o1=o1, o2=o2, a0=a0, a1=a1, a2=a2, r2_max=float(self.r2_max),
                                   z_min=float(self.z_min), z_max=float(self.z_max))
        self.counts = np.zeros(3, dtype=np.int64)  # outside_radius, below, above

    def stats(self) -> dict[str, Any]:
        c = self.counts
        return {"volume": "cylinder", "outside_radius": int(c[0]), "below": int(c[1]), "above": int(c[2])}

    def block(self, X: np.ndarray, Y: np.ndarray, Z: np.ndarray, keep: np.ndarray) -> None:
        """X, Y, Z : (k,) float64, camera frame, mm; keep : (k,) bool out: the points inside."""
        cylinder_block(X, Y, Z, self.shape, keep, self.counts)
