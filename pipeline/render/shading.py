"""Lights, background and eye-dome lighting shared by the three display modes.

Lights are fixed to the camera (a studio rig that turns with the viewpoint), so every
picture is lit the same way relative to the viewer: a key light from the upper left
raking across the surface, a weaker fill from the right, a little ambient, and a soft
specular highlight of the key (it shows small relief on smooth parts). Intensities are
display values (no gamma step): the contrast of the relief is what matters here.
"""

from __future__ import annotations

import numpy as np

#: Unit directions toward the lights, camera frame (x right, y down, z forward: -z is toward the viewer).
KEY = np.array([-0.55, -0.6, -0.58]) / np.linalg.norm([-0.55, -0.6, -0.58])
FILL = np.array([0.75, 0.15, -0.65]) / np.linalg.norm([0.75, 0.15, -0.65])
KEY_WEIGHT, FILL_WEIGHT, AMBIENT = 0.75, 0.25, 0.12
SPECULAR, SHININESS = 0.18, 40.0
_HALF = (KEY + np.array([0.0, 0.0, -1.0])) / np.linalg.norm(KEY + np.array([0.0, 0.0, -1.0]))

#: Background gradient, RGB in [0, 1], top to bottom.
BACKGROUND_TOP = np.array([0.25, 0.26, 0.29])
BACKGROUND_BOTTOM = np.array([0.11, 0.11, 0.13])


def _dot(vectors: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """(k,) dot products of (k, 3) rows with one direction (einsum: no BLAS call)."""
    return np.einsum("ij,j->i", vectors, direction)


def diffuse(normals_cam: np.ndarray) -> np.ndarray:
    """Diffuse light of unit normals (k, 3) in the camera frame, facing the viewer: (k,) in [0, ~1.1]."""
    return (
        AMBIENT
        + KEY_WEIGHT * np.clip(_dot(normals_cam, KEY), 0.0, None)
        + FILL_WEIGHT * np.clip(_dot(normals_cam, FILL), 0.0, None)
    )


def specular(normals_cam: np.ndarray) -> np.ndarray:
    """Blinn–Phong highlight of the key light (viewer along -z): (k,) in [0, SPECULAR]."""
    return SPECULAR * np.clip(_dot(normals_cam, _HALF), 0.0, None) ** SHININESS


def facing_viewer(normals_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normals turned toward the viewer (two-sided lighting) and (k,) bool where they had to be."""
    away = normals_cam[:, 2] > 0
    return np.where(away[:, None], -normals_cam, normals_cam), away


def background(width: int, height: int) -> np.ndarray:
    """(height, width, 3) float32 RGB: a dark vertical gradient."""
    t = np.linspace(0.0, 1.0, height)[:, None, None]
    rows = (1 - t) * BACKGROUND_TOP + t * BACKGROUND_BOTTOM
    return np.broadcast_to(rows, (height, width, 3)).astype(np.float32)


def eye_dome(depth: np.ndarray, footprint_mm: float, strength: float, radius: int = 2) -> np.ndarray:
    """Eye-dome lighting: (H, W) factors in (0, 1] darkening pixels that have nearer neighbours.

    depth : (H, W) float, mm, inf where nothing is drawn (far away: the background next to
        the object gets a dark halo, which outlines the silhouette).
    footprint_mm : the size of one pixel at the object, mm; depth steps are measured in it,
        so the look does not depend on the object's size or the picture's resolution.
    strength : 0 turns it off; 1 darkens a step of one footprint per pixel (a 45° slope
        seen edge-on between neighbours) by about a third.
    radius : neighbour distance, px (8 neighbours at this distance).
    """
    if strength <= 0:
        return np.ones(depth.shape, np.float32)
    finite = np.isfinite(depth)
    far = float(depth[finite].max()) + 1e3 * footprint_mm if finite.any() else 0.0
    z = np.where(finite, depth, far)
    pad = np.pad(z, radius, mode="edge")
    h, w = z.shape
    total = np.zeros_like(z)
    for dy, dx in ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)):
        nb = pad[radius + dy * radius : radius + dy * radius + h, radius + dx * radius : radius + dx * radius + w]
        # Steps up to a slope of 2 (63°) are left to the normals: splats are flat discs, so a
        # slanted surface is a staircase of small steps. Beyond a few pixels' worth a step is
        # "an edge" whatever its size: capped, so one big jump does not blacken.
        total += np.clip((z - nb) / (footprint_mm * radius) - 2.0, 0.0, 4.0)
    return np.exp(-strength * total / 8.0).astype(np.float32)


def to_bgr8(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) float RGB in [0, 1] → uint8 BGR, as cv2 writes it."""
    return np.ascontiguousarray((np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)[..., ::-1])
