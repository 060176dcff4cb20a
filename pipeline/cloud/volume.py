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


def working_volume_mask(
    points: np.ndarray, turntable: Turntable | None, radius_mm: float, z_min_mm: float, z_max_mm: float
) -> tuple[np.ndarray, dict[str, Any]]:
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
        return keep, {
            "volume": "not cropped: the calibration has no turntable",
            "outside_radius": 0,
            "below": 0,
            "above": 0,
        }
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
        self.shape = CylinderShape(
            o0=o0,
            o1=o1,
            o2=o2,
            a0=a0,
            a1=a1,
            a2=a2,
            r2_max=float(self.r2_max),
            z_min=float(self.z_min),
            z_max=float(self.z_max),
        )
        self.counts = np.zeros(3, dtype=np.int64)  # outside_radius, below, above

    def stats(self) -> dict[str, Any]:
        c = self.counts
        radius = float(np.sqrt(self.r2_max))
        return {
            "volume": "cylinder",
            "outside_radius": int(c[0]),
            "below": int(c[1]),
            "above": int(c[2]),
            "radius_mm": round(radius, 3) if np.isfinite(radius) else None,
            "z_max_mm": round(float(self.z_max), 3) if np.isfinite(self.z_max) else None,
        }

    def block(self, X: np.ndarray, Y: np.ndarray, Z: np.ndarray, keep: np.ndarray) -> None:
        """X, Y, Z : (k,) float64, camera frame, mm; keep : (k,) bool out: the points inside."""
        cylinder_block(X, Y, Z, self.shape, keep, self.counts)


#: Samples along each border of a device's image for :func:`field_volume`.
BORDER_SAMPLES = 65


def _border_rays(device, R: np.ndarray, centre: np.ndarray, n: int = BORDER_SAMPLES):
    """Rays of a device's image border in the frame where its rays are ``R @ d`` from ``centre``.

    device : Intrinsics; R : (3, 3) device → frame rotation; centre : (3,) the device centre.
    Returns side (2n, 3) unit rays of the left and right borders, top (n, 3) of the top
    border, both in the frame (pixel edges: -0.5 and size - 0.5), and ``centre``.
    """
    from pipeline.geometry import pixel_rays

    w, h = device.width, device.height
    u = np.linspace(-0.5, w - 0.5, n)
    v = np.linspace(-0.5, h - 0.5, n)
    K, dist = device.K_array, device.dist_array
    left = pixel_rays(np.full(n, -0.5), v, K, dist)
    right = pixel_rays(np.full(n, w - 0.5), v, K, dist)
    top = pixel_rays(u, np.full(n, -0.5), K, dist)
    return np.concatenate([left, right]) @ R.T, top @ R.T, centre


def _device_volume(side: np.ndarray, top: np.ndarray, centre: np.ndarray) -> tuple[float, float]:
    """(radius, top height) of one device's field at the turntable axis, turntable frame.

    side, top : (m, 3) border rays; centre : (3,) the device centre (x toward the camera, z up
    the axis, 0 on the table top). The radius is the largest distance from the axis, beside it,
    at which the device sees a point above the table: its left and right borders meet the
    vertical plane through the axis that faces the device. The top height is the highest
    point it sees in a cylinder of that radius: where its borders meet the planes that radius
    behind and in front of the axis (a straight ray rises or falls monotonically across it).
    """
    h = -centre[:2] / max(float(np.linalg.norm(centre[:2])), 1e-9)
    hh = np.array([h[0], h[1], 0.0])
    ch = float(centre @ hh)

    def meet(rays: np.ndarray, offset: float) -> np.ndarray:
        dh = rays @ hh
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (offset - ch) / dh
        p = centre + t[:, None] * rays
        return p[(dh > 1e-9) & (t > 0)]

    beside = meet(side, 0.0)
    beside = beside[beside[:, 2] >= 0.0]
    radius = float(np.max(np.hypot(beside[:, 0], beside[:, 1]))) if len(beside) else float("nan")
    if not np.isfinite(radius):
        return float("nan"), float("nan")
    rays = np.concatenate([side, top])
    ends = np.concatenate([meet(rays, radius), meet(rays, -radius)])
    return radius, float(np.max(ends[:, 2])) if len(ends) else float("nan")


def field_volume(calib) -> tuple[float, float]:
    """The working volume the rig sees and lights: (radius_mm, z_max_mm) about the turntable.

    calib : Calibration with a turntable. For the camera and for the projector, the radius is
    how far beside the turntable axis it sees (or lights) a point above the table, and the top
    the highest point it reaches in a cylinder of that radius (:func:`_device_volume`); a point
    must be both seen and lit, so each is the smaller of the two devices'. An object that
    turns with the table stays in the field at every angle only within that radius, and nothing
    above that top is seen at all: the volume follows the rig's set-up instead of a constant
    (the virtual family: 84–170 mm). NaN where a border does not reach the axis plane.
    """
    tt = calib.turntable
    origin = tt.origin_array
    M = turntable_basis(origin, tt.axis_array)  # rows: turntable frame axes, camera frame
    radii, tops = [], []
    cam_side, cam_top, cam_c = _border_rays(calib.camera, M, M @ (-origin))
    pose = calib.projector_from_camera
    p_centre = -pose.R_array.T @ pose.t_array
    proj_side, proj_top, proj_c = _border_rays(calib.projector, M @ pose.R_array.T, M @ (p_centre - origin))
    for side, top, c in ((cam_side, cam_top, cam_c), (proj_side, proj_top, proj_c)):
        r, z = _device_volume(side, top, c)
        radii.append(r)
        tops.append(z)
    return float(min(radii)), float(min(tops))


def resolve_volume(params, calib) -> tuple[float, float, float]:
    """(radius_mm, z_min_mm, z_max_mm) of the working cylinder: the cloud parameters where
    given, else :func:`field_volume` of ``calib`` (inf where that cannot be measured: no
    crop on that bound rather than a constant right for one rig)."""
    radius, z_max = params.radius_mm, params.z_max_mm
    if (radius is None or z_max is None) and calib.turntable is not None:
        field_r, field_z = field_volume(calib)
        radius = radius if radius is not None else (field_r if np.isfinite(field_r) else np.inf)
        z_max = z_max if z_max is not None else (field_z if np.isfinite(field_z) else np.inf)
    return (
        float(np.inf if radius is None else radius),
        float(params.z_min_mm),
        float(np.inf if z_max is None else z_max),
    )
