"""Preview cameras: named viewpoints around the object, framed to fill the picture.

Pinhole model in OpenCV's convention (x right, y down, z forward; pixel ``(i, j)`` has its
centre at ``x = i, y = j``), no distortion. Viewpoints are given by azimuth about the object
frame's +z (the turntable axis; 0° looks at the object from +x, the side that faced the
camera in view 000) and elevation above the table plane.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: name → (azimuth °, elevation °). ``left`` is the camera on +y: the object's own left side
#: when its front faces +x (the bust's left ear is on +y).
VIEWPOINTS: dict[str, tuple[float, float]] = {
    "front": (0.0, 0.0),
    "left": (90.0, 0.0),
    "back": (180.0, 0.0),
    "right": (270.0, 0.0),
    "top": (0.0, 90.0),
    "three-quarter": (45.0, 25.0),
}
#: Camera distance from the framed centre, in radii of the object's bounding sphere: a
#: moderate perspective (≈ 19° half-angle of view onto the sphere).
DISTANCE_IN_RADII = 3.0


@dataclass(frozen=True)
class Camera:
    """A pinhole camera looking at the object.

    centre : (3,) float64, camera centre in the object frame, mm.
    R : (3, 3) float64, rows are the camera's x (right), y (down), z (forward) axes in the
        object frame; a point X maps to camera coordinates ``R (X - centre)``.
    f : focal length, px (square pixels).
    cx, cy : principal point, px.
    width, height : picture size, px.
    """

    centre: np.ndarray
    R: np.ndarray
    f: float
    cx: float
    cy: float
    width: int
    height: int

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) object-frame points, mm → (n, 3) camera coordinates, mm."""
        return self.rotate(np.asarray(points, dtype=np.float64) - self.centre)

    def rotate(self, vectors: np.ndarray) -> np.ndarray:
        """(n, 3) object-frame directions → camera frame (``R v`` for each row).

        einsum, not ``@``: a BLAS call for an (n, 3) × (3, 3) product is several times
        slower here, most of all when other processes hold the cores.
        """
        return np.einsum("ij,kj->ik", vectors, self.R)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (n, 2) float64 and depth (n,) float64 (mm along the axis; ≤ 0 behind)."""
        c = self.to_camera(points)
        z = c[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([self.cx + self.f * c[:, 0] / z, self.cy + self.f * c[:, 1] / z], axis=1)
        return uv, z

    def ray_directions(self) -> np.ndarray:
        """(height * width, 3) float32 unit directions through every pixel centre, row-major, object frame."""
        R = self.R.astype(np.float32)
        x = ((np.arange(self.width, dtype=np.float32) - self.cx) / self.f)[None, :, None]
        y = ((np.arange(self.height, dtype=np.float32) - self.cy) / self.f)[:, None, None]
        d = x * R[0] + y * R[1] + R[2]  # (height, width, 3): camera x, y, z axes in the object frame
        d /= np.sqrt(np.einsum("hwk,hwk->hw", d, d))[..., None]
        return d.reshape(-1, 3)

    @property
    def forward(self) -> np.ndarray:
        """(3,) the viewing direction, object frame."""
        return self.R[2]


def look_rotation(direction: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Rows right, down, forward for a camera looking along ``direction`` with ``up`` upward in the picture."""
    forward = np.asarray(direction, dtype=np.float64)
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.stack([right, down, forward])


def viewpoint_rotation(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Camera rotation (rows right, down, forward) of a viewpoint; the object's +z is up in the picture.

    Looking straight down (elevation 90°), the picture's up is the far side of the object
    (the side opposite the azimuth), so the front of a top view is at the bottom.
    """
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    toward_camera = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    if abs(elevation_deg) > 89.0:
        up = -np.array([np.cos(az), np.sin(az), 0.0])
    else:
        up = np.array([0.0, 0.0, 1.0])
    return look_rotation(-toward_camera, up)


def framed_camera(
    points: np.ndarray, azimuth_deg: float, elevation_deg: float, width: int, height: int, margin: float = 0.06
) -> Camera:
    """A camera at a viewpoint whose picture holds ``points`` with ``margin`` (share of each side) free.

    points : (n, 3) float64, mm, a sample of everything that will be drawn (mesh and cloud).
    The camera looks at the centre of the points' bounding box from ``DISTANCE_IN_RADII``
    bounding-sphere radii; focal length and principal point are then set so the points'
    projection fills the picture, centred, keeping square pixels.
    """
    points = np.asarray(points, dtype=np.float64)
    lo, hi = points.min(axis=0), points.max(axis=0)
    target = 0.5 * (lo + hi)
    radius = max(float(np.linalg.norm(points - target, axis=1).max()), 1e-6)
    R = viewpoint_rotation(azimuth_deg, elevation_deg)
    centre = target - DISTANCE_IN_RADII * radius * R[2]
    c = np.einsum("ij,kj->ik", points - centre, R)
    x, y = c[:, 0] / c[:, 2], c[:, 1] / c[:, 2]  # every point is in front: the sphere is 3 radii away
    span_x, span_y = max(float(np.ptp(x)), 1e-9), max(float(np.ptp(y)), 1e-9)
    f = min(width * (1 - 2 * margin) / span_x, height * (1 - 2 * margin) / span_y)
    cx = (width - 1) / 2 - f * 0.5 * (x.min() + x.max())
    cy = (height - 1) / 2 - f * 0.5 * (y.min() + y.max())
    return Camera(centre=centre, R=R, f=float(f), cx=float(cx), cy=float(cy), width=width, height=height)
