"""The per-point albedo as one compiled pass (``pipeline.jit``): the same arithmetic as
:func:`pipeline.colour.albedo.point_albedo_reference`, without its whole-array temporaries."""

from __future__ import annotations

import math

import numpy as np

from pipeline.jit import kernel

#: Why a point got no colour: the codes of ``reason``.
OK, OUTSIDE, NO_NORMAL, CLIPPED, SHADOW, GRAZING = 0, 1, 2, 3, 4, 5


@kernel
def _sample(rgb, j0, i0, c, fx, fy, full):
    """Bilinear float32 sample of channel ``c`` in the cell (i0, j0) + (fx, fy), and whether any of
    its four pixels is at full scale."""
    a, b = rgb[j0, i0, c], rgb[j0, i0 + 1, c]
    cc, d = rgb[j0 + 1, i0, c], rgb[j0 + 1, i0 + 1, c]
    value = (1 - fy) * ((1 - fx) * np.float32(a) + fx * np.float32(b)) + fy * (
        (1 - fx) * np.float32(cc) + fx * np.float32(d)
    )
    return value, max(max(a, b), max(cc, d)) >= full - 1


@kernel
def albedo_pass(
    points,
    normals,
    white,
    rgb,
    black,
    K,
    dist,
    light,
    white_dn,
    reference_mm,
    vig_mode,
    vig_coef,
    rgb_full,
    grey_full,
    min_cos,
    min_share,
    albedo,
    weight,
    reason,
):
    """points, normals : (n, 3); white : (n,); rgb : (H, W, 3) any layout; black : (H, W);
    K : (3, 3); dist : (5,); light : (3,) projector centre, camera frame; white_dn : (3,);
    vig_mode : 0 none, 1 cos⁴, 2 radial with vig_coef (3,). Writes albedo (n, 3), weight (n,),
    reason (n,) int8 (module codes)."""
    h, w = black.shape
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    for i in range(points.shape[0]):
        px, py, pz = points[i, 0], points[i, 1], points[i, 2]
        albedo[i, 0] = albedo[i, 1] = albedo[i, 2] = 0.0
        weight[i] = 0.0
        if not pz > 0:
            reason[i] = OUTSIDE
            continue
        xn, yn = px / pz, py / pz
        r2 = xn * xn + yn * yn
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xy = xn * yn
        xd = xn * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * xn * xn)
        yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xy
        u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
        v = K[1, 1] * yd + K[1, 2]
        if not (u >= 0 and u < w - 1 and v >= 0 and v < h - 1):
            reason[i] = OUTSIDE
            continue
        nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
        norm = math.sqrt(nx * nx + ny * ny + nz * nz)
        if norm == 0:
            reason[i] = NO_NORMAL
            continue
        i0 = min(int(math.floor(u)), w - 2)
        j0 = min(int(math.floor(v)), h - 2)
        fx, fy = np.float32(u - i0), np.float32(v - j0)
        clipped = white[i] >= grey_full - 1
        col0, clip0 = _sample(rgb, j0, i0, 0, fx, fy, rgb_full)
        col1, clip1 = _sample(rgb, j0, i0, 1, fx, fy, rgb_full)
        col2, clip2 = _sample(rgb, j0, i0, 2, fx, fy, rgb_full)
        if clipped or clip0 or clip1 or clip2:
            reason[i] = CLIPPED
            continue
        bv = (1 - fy) * ((1 - fx) * np.float32(black[j0, i0]) + fx * np.float32(black[j0, i0 + 1])) + fy * (
            (1 - fx) * np.float32(black[j0 + 1, i0]) + fx * np.float32(black[j0 + 1, i0 + 1])
        )
        wv = np.float32(white[i])
        share = (wv - bv) / wv if wv > 0 else 0.0
        lx, ly, lz = light[0] - px, light[1] - py, light[2] - pz
        d = math.sqrt(lx * lx + ly * ly + lz * lz)
        cos_i = (nx * lx + ny * ly + nz * lz) / (norm * max(d, 1e-12))
        if share < min_share:
            reason[i] = SHADOW
            continue
        if cos_i < min_cos:
            reason[i] = GRAZING
            continue
        pn = math.sqrt(px * px + py * py + pz * pz)
        cos_e = -(nx * px + ny * py + nz * pz) / (norm * max(pn, 1e-12))
        if vig_mode == 1:
            falloff = 1.0 / (1.0 + r2) ** 2
        elif vig_mode == 2:
            falloff = 1.0 + r2 * (vig_coef[0] + r2 * (vig_coef[1] + r2 * vig_coef[2]))
        else:
            falloff = 1.0
        gain = (reference_mm / max(d, 1e-12)) ** 2
        denom = gain * cos_i * falloff
        albedo[i, 0] = col0 * share / (denom * white_dn[0])
        albedo[i, 1] = col1 * share / (denom * white_dn[1])
        albedo[i, 2] = col2 * share / (denom * white_dn[2])
        weight[i] = min(max(cos_i, 0.0), 1.0) * min(max(cos_e, 0.0), 1.0) * gain
        reason[i] = OK
