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

#: Points per block of :func:`working_volume_mask`.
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

    Works column by column in cache-sized blocks: with ``d = X - origin``, the height is
    ``h = axis · d`` and the squared distance from the axis ``|d|^2 - h^2``.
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
    cyl = Cylinder(turntable, radius_mm, z_min_mm, z_max_mm, min(BLOCK, n))
    for s in range(0, n, BLOCK):
        e = min(s + BLOCK, n)
        cyl.block(points[s:e, 0], points[s:e, 1], points[s:e, 2], keep[s:e])
    return keep, cyl.stats()


class Cylinder:
    """The working volume test on blocks of points given as coordinate arrays.

    ``block`` writes which points are inside and counts the finite ones outside, by
    reason (as :func:`working_volume_mask`); ``stats`` gives the counts so far.
    """

    def __init__(self, turntable: Turntable, radius_mm: float, z_min_mm: float, z_max_mm: float,
                 block: int):
        self.origin = turntable.origin_array
        self.axis = turntable_basis(self.origin, turntable.axis_array)[2]
        self.r2_max, self.z_min, self.z_max = radius_mm * radius_mm, z_min_mm, z_max_mm
        m = max(block, 1)
        self._d = [np.empty(m) for _ in range(3)]
        self._h, self._r2, self._tmp = np.empty(m), np.empty(m), np.empty(m)
        self._fin, self._far, self._b = (np.empty(m, dtype=bool) for _ in range(3))
        self.counts = np.zeros(3, dtype=np.int64)  # outside_radius, below, above

    def stats(self) -> dict[str, Any]:
        c = self.counts
        return {"volume": "cylinder", "outside_radius": int(c[0]), "below": int(c[1]), "above": int(c[2])}

    def block(self, X: np.ndarray, Y: np.ndarray, Z: np.ndarray, keep: np.ndarray) -> None:
        """keep : (k,) bool out: the points (X, Y, Z) (camera frame, mm) inside."""
        k = len(keep)
        origin, axis = self.origin, self.axis
        d = [a[:k] for a in self._d]
        h, r2, tmp, fin, far, b = (a[:k] for a in (self._h, self._r2, self._tmp, self._fin, self._far, self._b))
        with np.errstate(invalid="ignore", over="ignore"):
            for i, coord in enumerate((X, Y, Z)):
                np.subtract(coord, origin[i], out=d[i])
            np.multiply(d[0], axis[0], out=h)  # height above the table
            np.multiply(d[0], d[0], out=r2)
            for i in (1, 2):
                np.multiply(d[i], axis[i], out=tmp)
                h += tmp
                np.multiply(d[i], d[i], out=tmp)
                r2 += tmp
            np.multiply(h, h, out=tmp)
            r2 -= tmp  # squared distance from the axis
            # A coordinate not finite makes |d|^2 and so r2 not finite (and r2 finite
            # means every d, so h, is).
            np.isfinite(r2, out=fin)
            np.greater(r2, self.r2_max, out=far)
            far &= fin
            self.counts[0] += np.count_nonzero(far)
            np.logical_not(far, out=far)
            far &= fin  # finite and not too far
            np.less(h, self.z_min, out=b)
            b &= far
            self.counts[1] += np.count_nonzero(b)
            np.greater(h, self.z_max, out=keep)
            keep &= far
            self.counts[2] += np.count_nonzero(keep)
            keep |= b
            np.logical_not(keep, out=keep)
            keep &= far
