"""A spatially varying RGB albedo for the virtual rig's objects (``SimRigParams.colour``).

The colour paint is the grey paint (:func:`capture.sim.objects.paint_albedo`) tinted by
three smooth hue fields (blotches 10–35 mm across whose colour drifts), with a yellow label
band around the object carrying blue lettering (``cv2.putText`` in cylindrical coordinates,
edges smoothed over 0.15 mm): soft colour gradients, saturated colours and sharp colour
edges, none following the geometry. Linear reflectance per channel, (n, 3) in [0.02, 0.98].
With colour on, the grey pattern images see the green channel (``paint_rgb(...)[:, 1]``),
as a colour camera's green channel would.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

#: Wave vectors (per mm at frame scale 1) and phases of the hue fields: fixed, part of the paint.
_rng = np.random.default_rng(20261223)
_HUE_DIRS = _rng.normal(size=(3, 8, 3))
_HUE_DIRS /= np.linalg.norm(_HUE_DIRS, axis=2, keepdims=True)
_HUE_K = _HUE_DIRS * (2 * np.pi / _rng.uniform(20.0, 70.0, size=(3, 8)))[..., None]
_HUE_PHASE = _rng.uniform(0.0, 2 * np.pi, size=(3, 8))
del _rng

_HUE_AMPLITUDE = 0.45  # relative tint of each channel about the grey paint
_BAND = (0.17, 0.25)  # label band: z from … to, fractions of the object's height
_BAND_RGB = np.array([0.85, 0.72, 0.12])  # yellow
_INK_RGB = np.array([0.08, 0.16, 0.62])  # blue
_LABEL = "P3D COLOUR  *  P3D COLOUR  *  "
_MAP_PX_PER_RAD = 600.0  # label map sampling around the axis (0.1 mm at 60 mm radius)


@lru_cache(maxsize=1)
def _label_map() -> np.ndarray:
    """(h, w) float32 ink coverage 0…1 of the label band, x = azimuth, y = down the band."""
    import cv2

    w = int(round(2 * np.pi * _MAP_PX_PER_RAD))
    h = 160
    scale = 4.2
    (tw, th), _ = cv2.getTextSize(_LABEL, cv2.FONT_HERSHEY_DUPLEX, scale, 14)
    big = np.zeros((h, tw), np.uint8)
    cv2.putText(big, _LABEL, (0, (h + th) // 2), cv2.FONT_HERSHEY_DUPLEX, scale, 255, 14, cv2.LINE_AA)
    ink = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    return np.asarray(cv2.GaussianBlur(ink, (0, 0), 1.0), dtype=np.float32)


def _label_ink(points: np.ndarray, height_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Per point: inside the band (bool) and the ink coverage there (0…1), bilinear in the map."""
    z0, z1 = _BAND[0] * height_mm, _BAND[1] * height_mm
    z = points[:, 2]
    inside = (z >= z0) & (z <= z1)
    ink = np.zeros(len(points))
    if inside.any():
        m = _label_map()
        h, w = m.shape
        p = points[inside]
        x = (np.pi - np.arctan2(p[:, 1], p[:, 0])) * _MAP_PX_PER_RAD  # reads left to right from outside
        y = (p[:, 2] - z0) / (z1 - z0) * (h - 1)
        x0 = np.floor(x).astype(np.int64)
        y0 = np.clip(np.floor(y).astype(np.int64), 0, h - 2)
        fx, fy = x - x0, np.clip(y - y0, 0.0, 1.0)
        xa, xb = x0 % w, (x0 + 1) % w
        ink[inside] = (1 - fy) * ((1 - fx) * m[y0, xa] + fx * m[y0, xb]) + fy * (
            (1 - fx) * m[y0 + 1, xa] + fx * m[y0 + 1, xb]
        )
    return inside, ink


def paint_rgb(points: np.ndarray, grey: np.ndarray, height_mm: float, frame_scale: float = 1.0) -> np.ndarray:
    """RGB albedo at object-frame ``points`` (n, 3) mm from their grey paint ``grey`` (n,).

    height_mm : the object's height (places the label band); frame_scale : the object's scale
    (the hue fields scale with it). Returns (n, 3) float64 linear reflectance in [0.02, 0.98].
    """
    p = np.asarray(points, dtype=np.float64)
    q = p / frame_scale
    t = np.stack([np.tanh(0.6 * np.sin(q @ _HUE_K[c].T + _HUE_PHASE[c]).sum(axis=1) / 2.0) for c in range(3)], axis=1)
    rgb = np.asarray(grey, dtype=np.float64)[:, None] * (1.0 + _HUE_AMPLITUDE * t)
    inside, ink = _label_ink(p, height_mm)
    if inside.any():
        a = ink[inside, None]
        rgb[inside] = (1 - a) * _BAND_RGB + a * _INK_RGB
    return np.clip(rgb, 0.02, 0.98)
