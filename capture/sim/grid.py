"""Closed triangle meshes of star-shaped objects: one grid of rings times azimuths.

An object of this kind is given by its distance from the z axis, ``radius(z, phi)`` (mm,
0 at the top pole), for heights 0 … ``height_mm``: every horizontal slice is star-shaped
about the axis and z only grows along the meridian, so the surface cannot intersect itself.
The bottom (on the table, z = 0) is a flat disc of rings and the two poles are closed with
triangle fans: the mesh is a watertight, consistently wound 2-manifold (outward normals).
Used by the bust and the vase (``capture.sim.objects``).
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import trimesh

RadiusFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
#: Moves side vertices (rings, n_phi, 3) given their phi and z (rings, n_phi); returns new vertices.
DisplaceFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def side_heights(radius: RadiusFn, height_mm: float, spacing_mm: float) -> np.ndarray:
    """Heights z_j (mm) of the side rings, j = 0 (z = 0) … last (the top pole).

    Spaced so that the meridian arc length between rings, at the azimuth where it is
    longest, is about ``spacing_mm``.
    """
    tau = np.linspace(0.0, 1.0, 8001)
    # z = H (1 - (1 - tau)^2): fine steps near the pole, where rho ~ sqrt(H - z).
    z = height_mm * (1.0 - (1.0 - tau) ** 2)
    phi = np.linspace(-np.pi, np.pi, 144, endpoint=False)
    rho = radius(z[:, None], phi[None, :])
    step = np.sqrt(np.diff(z)[:, None] ** 2 + np.diff(rho, axis=0) ** 2).max(axis=1)
    s = np.concatenate([[0.0], np.cumsum(step)])
    n = int(np.ceil(s[-1] / spacing_mm))
    return np.interp(np.linspace(0.0, s[-1], n + 1), s, z)


def grid_faces(n_rings: int, n_phi: int, first: int) -> np.ndarray:
    """Two triangles per quad between consecutive rings (vertex ``first + ring * n_phi + k``).

    Wound so that (d/dphi) x (d/dt) — the outward normal — is the triangle normal.
    """
    r = np.arange(n_rings - 1)[:, None]
    k = np.arange(n_phi)[None, :]
    a = first + r * n_phi + k
    b = first + r * n_phi + (k + 1) % n_phi
    c = b + n_phi
    d = a + n_phi
    tri1 = np.stack([a, b, c], axis=-1).reshape(-1, 3)
    tri2 = np.stack([a, c, d], axis=-1).reshape(-1, 3)
    return np.concatenate([tri1, tri2])


def star_grid_mesh(
    radius: RadiusFn,
    height_mm: float,
    spacing_mm: float,
    displace: DisplaceFn | None = None,
    bottom_rings: int = 24,
    phi_radius_mm: float = 60.0,
) -> trimesh.Trimesh:
    """The closed mesh of the star-shaped object ``radius`` (module docstring).

    spacing_mm : target edge length (met along phi at ``phi_radius_mm`` from the axis).
    displace : optional relief, applied to the side grid before the bottom edge is put on z = 0.
    Returns a ``trimesh.Trimesh`` (object frame, mm), not processed (no vertex merging).
    """
    n_phi = int(np.ceil(2 * np.pi * phi_radius_mm / spacing_mm / 8.0)) * 8
    phi = np.arange(n_phi) * (2 * np.pi / n_phi)
    z_side = side_heights(radius, height_mm, spacing_mm)[:-1]  # the last height is the top pole
    zz, pp = np.meshgrid(z_side, phi, indexing="ij")
    rho = radius(zz, pp)
    side = np.stack([rho * np.cos(pp), rho * np.sin(pp), zz], axis=-1)  # (rings, n_phi, 3)
    if displace is not None:
        side = displace(side, pp, zz)
    side[0, :, 2] = 0.0  # the bottom edge stays on the table

    f = np.arange(1, bottom_rings)[:, None, None] / bottom_rings
    bottom = side[0][None, :, :] * f  # rings of the flat bottom (z = 0), inward of the edge
    rings = np.concatenate([bottom, side], axis=0)
    n_rings = rings.shape[0]
    vertices = np.concatenate([[[0.0, 0.0, 0.0]], rings.reshape(-1, 3), [[0.0, 0.0, height_mm]]])
    top = vertices.shape[0] - 1

    k = np.arange(n_phi)
    k1 = (k + 1) % n_phi
    bottom_fan = np.stack([np.zeros(n_phi, int), 1 + k1, 1 + k], axis=1)
    last = 1 + (n_rings - 1) * n_phi
    top_fan = np.stack([last + k, last + k1, np.full(n_phi, top)], axis=1)
    faces = np.concatenate([bottom_fan, grid_faces(n_rings, n_phi, 1), top_fan]).astype(np.int64)
    return trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)
