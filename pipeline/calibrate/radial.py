"""The original device's one-parameter radial lens model, found by a coarse-to-fine sweep.

The 2010 design corrects a distorted pixel ``x1`` about a centre ``x0`` (both in pixels):

    d² = |x1 − x0|²,   p = 1 − f·d²,   x2 = p·(x1 − x0) + x0

(its printed formula subtracts ``x0`` at the end, a typo: the correction must leave the centre
fixed). ``x2`` is the ideal (pinhole) position. The three numbers are found without a camera
model: a flat board's corners, once corrected, must be related to the board by a homography
in every view, so the sweep minimises the RMS distance between the corrected corners and
their best homography. Centre and factor are searched on a grid that is narrowed around the
best point at every level. ``f`` is swept as ``g = f·R²`` (R the half-diagonal in pixels),
the relative correction in the image corner, so the ranges do not depend on the resolution.

calibration.json holds the Brown model (ideal → distorted). This model maps the other way
and may have its centre away from the principal point, so it is stored as the Brown
coefficients that best reproduce it over the image (linear least squares); the largest
residual of that conversion is reported (:func:`to_brown`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class RadialModel:
    """Centre ``x0, y0`` (px) and factor ``f`` (1/px²) of the one-parameter model; ``rms`` is
    the homography residual (px) of the corrected corners at the optimum."""

    x0: float
    y0: float
    f: float
    rms: float

    def correct(self, points: np.ndarray) -> np.ndarray:
        """Distorted pixels (n, 2) → ideal pixels (n, 2)."""
        c = np.array([self.x0, self.y0])
        r = points - c
        p = 1.0 - self.f * np.sum(r * r, axis=-1, keepdims=True)
        return p * r + c


def _normalise(p: np.ndarray):
    """Hartley normalisation of (..., n, 2) points: returns normalised points and (..., 3, 3) T."""
    mean = p.mean(axis=-2, keepdims=True)
    q = p - mean
    scale = np.sqrt(2.0) / np.maximum(np.sqrt(np.sum(q * q, axis=-1)).mean(axis=-1), 1e-12)
    T = np.zeros(p.shape[:-2] + (3, 3))
    T[..., 0, 0] = T[..., 1, 1] = scale
    T[..., 0, 2] = -scale * mean[..., 0, 0]
    T[..., 1, 2] = -scale * mean[..., 0, 1]
    T[..., 2, 2] = 1.0
    return q * scale[..., None, None], T


def homography_rms(board_xy: np.ndarray, image_xy: np.ndarray) -> np.ndarray:
    """RMS (px) of the DLT homography board → image, batched.

    board_xy : (n, 2) mm; image_xy : (..., n, 2) px. Returns (...,) RMS in px.
    """
    b, Tb = _normalise(board_xy)
    im, Ti = _normalise(image_xy)
    n = board_xy.shape[0]
    shape = image_xy.shape[:-2]
    X, Y = b[:, 0], b[:, 1]
    x, y = im[..., 0], im[..., 1]
    zeros, ones = np.zeros(shape + (n,)), np.ones(shape + (n,))
    Xb, Yb = np.broadcast_to(X, shape + (n,)), np.broadcast_to(Y, shape + (n,))
    r1 = np.stack([Xb, Yb, ones, zeros, zeros, zeros, -x * Xb, -x * Yb, -x], axis=-1)
    r2 = np.stack([zeros, zeros, zeros, Xb, Yb, ones, -y * Xb, -y * Yb, -y], axis=-1)
    A = np.concatenate([r1, r2], axis=-2)
    h = np.linalg.svd(A, full_matrices=False)[2][..., -1, :]
    Hn = h.reshape(shape + (3, 3))
    H = np.linalg.inv(Ti) @ Hn @ Tb
    bh = np.c_[board_xy, np.ones(n)]
    proj = np.einsum("...ij,nj->...ni", H, bh)
    proj = proj[..., :2] / proj[..., 2:3]
    return np.sqrt(np.mean(np.sum((proj - image_xy) ** 2, axis=-1), axis=-1))


def sweep(
    board_xy: np.ndarray,
    views: list[np.ndarray],
    size: tuple[int, int],
    levels: int = 10,
    centre_range_frac: float = 0.1,
    g_range: float = 0.2,
    grid: int = 5,
    f_steps: int = 9,
) -> RadialModel:
    """Coarse-to-fine search of (x0, y0, f) minimising the corrected corners' homography RMS.

    board_xy : (n, 2) mm board coordinates of the corners; views : per view (n, 2) distorted px;
    size : (width, height). Each level tries ``grid``² centres × ``f_steps`` factors, then the
    ranges shrink by 2.5 about the best (the first level covers ±``centre_range_frac`` of the
    width about the image centre and ``|g| ≤ g_range``).
    """
    w, h = size
    pts = np.stack(views)  # (v, n, 2)
    R2 = (w * w + h * h) / 4.0
    cx, cy, g = (w - 1) / 2.0, (h - 1) / 2.0, 0.0
    dc, dg = centre_range_frac * w, g_range
    best = (cx, cy, g, float("inf"))
    for _ in range(levels):
        xs = cx + np.linspace(-dc, dc, grid)
        ys = cy + np.linspace(-dc, dc, grid)
        gs = g + np.linspace(-dg, dg, f_steps)
        X0, Y0, G = (a.ravel() for a in np.meshgrid(xs, ys, gs, indexing="ij"))
        c = np.stack([X0, Y0], axis=1)[:, None, None, :]  # (m, 1, 1, 2)
        r = pts[None] - c
        p = 1.0 - (G / R2)[:, None, None, None] * np.sum(r * r, axis=-1, keepdims=True)
        corrected = p * r + c  # (m, v, n, 2)
        err = homography_rms(board_xy, corrected)  # (m, v)
        total = np.sqrt(np.mean(err**2, axis=1))
        k = int(np.argmin(total))
        cx, cy, g = float(X0[k]), float(Y0[k]), float(G[k])
        best = (cx, cy, g, float(total[k]))
        dc, dg = dc / 2.5, dg / 2.5
    cx, cy, g, rms = best
    return RadialModel(x0=cx, y0=cy, f=g / R2, rms=rms)


@dataclass
class BrownFit:
    """Brown coefficients (5,) reproducing a radial model, and the residual of that (px)."""

    dist: np.ndarray
    rms_px: float
    max_px: float


def to_brown(model: RadialModel, K: np.ndarray, size: tuple[int, int], samples: int = 41) -> BrownFit:
    """The (k1, k2, p1, p2, k3) that best turn ideal pixels into the model's distorted ones.

    K : (3, 3) the pinhole fitted to the corrected points. Distorted pixels on a grid over the
    image are corrected by the model; Brown's distortion is linear in its coefficients for
    given ideal normalised coordinates, so one least-squares solve gives them.
    """
    w, h = size
    j, i = np.meshgrid(np.linspace(0, h - 1, samples), np.linspace(0, w - 1, samples), indexing="ij")
    xd_pix = np.stack([i.ravel(), j.ravel()], axis=1)
    xu_pix = model.correct(xd_pix)
    Kinv = np.linalg.inv(K)

    def norm(p):
        q = np.c_[p, np.ones(len(p))] @ Kinv.T
        return q[:, 0], q[:, 1]

    xu, yu = norm(xu_pix)
    xd, yd = norm(xd_pix)
    r2 = xu * xu + yu * yu
    # xd - xu = xu (k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 xy + p2 (r² + 2x²); likewise for y.
    ax = np.stack([xu * r2, xu * r2**2, 2 * xu * yu, r2 + 2 * xu * xu, xu * r2**3], axis=1)
    ay = np.stack([yu * r2, yu * r2**2, r2 + 2 * yu * yu, 2 * xu * yu, yu * r2**3], axis=1)
    A = np.concatenate([ax, ay])
    b = np.concatenate([xd - xu, yd - yu])
    dist = np.linalg.lstsq(A, b, rcond=None)[0]
    res = (A @ dist - b).reshape(2, -1).T * np.array([K[0, 0], K[1, 1]])
    e = np.linalg.norm(res, axis=1)
    return BrownFit(dist=dist, rms_px=float(np.sqrt(np.mean(e**2))), max_px=float(e.max()))
