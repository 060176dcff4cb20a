"""Chessboard corners in projector pixels by local homographies (Moreno & Taubin 2012).

A projector cannot see the board, but every camera pixel on it has decoded projector
coordinates (u, v). Around each camera corner, the decoded pixels in a square window are
related to their camera positions by a homography (the board is a plane; both lenses are
nearly projective over a few squares); the homography fitted to them by least squares
carries the corner into the projector image. The fit is repeated once without the
pixels whose residual exceeds ``reject_sigma`` robust standard deviations (isolated wrong codes).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class ProjectorCorners:
    """Projector coordinates of one view's corners.

    uv : (n, 2) float64 projector px, NaN where a corner could not be mapped;
    support : (n,) int, decoded pixels used per corner; residual : (n,) float64, RMS of the
    homography fit at each corner (projector px), NaN where unmapped.
    """

    uv: np.ndarray
    support: np.ndarray
    residual: np.ndarray

    @property
    def complete(self) -> bool:
        return bool(np.all(np.isfinite(self.uv)))


def corner_window(corners: np.ndarray, inner: tuple[int, int], scale: float) -> int:
    """Half-width (camera px) of the window: ``scale`` × the median corner spacing, at least 3."""
    nx, ny = inner
    c = corners.reshape(ny, nx, 2)
    d = np.concatenate(
        [np.linalg.norm(np.diff(c, axis=1), axis=2).ravel(), np.linalg.norm(np.diff(c, axis=0), axis=2).ravel()]
    )
    return max(3, int(round(scale * float(np.median(d)))))


def _fit(src: np.ndarray, dst: np.ndarray) -> np.ndarray | None:
    H, _ = cv2.findHomography(src, dst, 0)
    return H


def _apply(H: np.ndarray, p: np.ndarray) -> np.ndarray:
    q = np.c_[p, np.ones(len(p))] @ H.T
    return q[:, :2] / q[:, 2:3]


def map_corners(
    corners: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    mask: np.ndarray,
    half: int,
    min_fill: float = 0.25,
    reject_sigma: float = 4.0,
) -> ProjectorCorners:
    """Map camera corners into the projector with a local homography each.

    corners : (n, 2) camera px; u, v : (H, W) float decoded projector coordinates;
    mask : (H, W) bool valid decodings; half : window half-width, camera px;
    min_fill : a corner needs at least this fraction of its window decoded (else it is
    reported unmapped: off the projector's field, in shadow, or undecodable).
    """
    h, w = mask.shape
    n = len(corners)
    uv = np.full((n, 2), np.nan)
    support = np.zeros(n, int)
    residual = np.full(n, np.nan)
    dy, dx = np.mgrid[-half : half + 1, -half : half + 1]
    need = min_fill * dx.size
    for k, (cx, cy) in enumerate(corners):
        i0, j0 = int(round(cx)), int(round(cy))
        xs, ys = i0 + dx.ravel(), j0 + dy.ravel()
        inside = (xs >= 0) & (xs < w) & (ys >= 0) & (ys < h)
        xs, ys = xs[inside], ys[inside]
        ok = mask[ys, xs]
        xs, ys = xs[ok], ys[ok]
        if xs.size < need:
            support[k] = xs.size
            continue
        # Coordinates relative to the corner keep the fit well conditioned.
        src = np.stack([xs - cx, ys - cy], axis=1).astype(np.float64)
        dst = np.stack([u[ys, xs], v[ys, xs]], axis=1).astype(np.float64)
        H = _fit(src, dst)
        if H is None:
            continue
        r = np.linalg.norm(_apply(H, src) - dst, axis=1)
        sigma = 1.4826 * np.median(r) + 1e-6
        keep = r <= reject_sigma * sigma
        if keep.sum() < need:
            continue
        H = _fit(src[keep], dst[keep])
        if H is None:
            continue
        r = np.linalg.norm(_apply(H, src[keep]) - dst[keep], axis=1)
        uv[k] = _apply(H, np.zeros((1, 2)))[0]
        support[k] = int(keep.sum())
        residual[k] = float(np.sqrt(np.mean(r**2)))
    return ProjectorCorners(uv=uv, support=support, residual=residual)
