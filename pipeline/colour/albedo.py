"""Per-point albedo from a view's colour white image, corrected for the known light.

A Lambertian point of albedo ρ at distance d from the projector centre, lit at incidence i
and seen through a camera whose relative illumination there is V, shows in the colour
image ``I_c = ρ_c (k_c (r/d)² cos i · V + ambient)`` with ``k_c = white_dn`` at the
reference distance ``r`` (:mod:`pipeline.colour.photometry`). The grey white and black
images (00, 01; the white one as the cloud's grey value, sampled by the decoder) split the two terms: the black pattern leaves the ambient light (and the
projector's leak, which ``white_dn`` as white *minus* black accounts for), so the direct
share of the white image is ``(W − B) / W``, and

    ρ_c = I_c · (W − B) / W / (k_c (r/d)² cos i · V).

Rejected (weight 0): a point whose colour or grey sample is clipped (any of the four
pixels around it at full scale), one in shadow or mostly lit by ambient light (direct share
below one half), one lit at grazing incidence (beyond 75°, where a normal's error of a
degree moves the estimate by 7 %), one without a normal or outside the image. The weight of
the others is ``cos i · cos e · (r/d)²`` (e the viewing angle): their signal and how little
their normal's error matters.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.colour.photometry import Photometry
from pipeline.geometry import project

#: Largest incidence kept, degrees, and the least direct share of the white image.
MAX_INCIDENCE_DEG = 75.0
MIN_DIRECT_SHARE = 0.5


@dataclass
class PointColour:
    """albedo : (n, 3) float32 linear RGB (0 where rejected); weight : (n,) float32 ≥ 0;
    rejected : counts by reason."""

    albedo: np.ndarray
    weight: np.ndarray
    rejected: dict[str, int] = field(default_factory=dict)


def _bilinear(
    image: np.ndarray, i0: np.ndarray, j0: np.ndarray, fx: np.ndarray, fy: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear samples (float32) of ``image`` (H, W) or (H, W, C), any dtype, at the cells
    (i0, j0) + (fx, fy), and the largest of the four pixels (for the clipping test)."""
    a, b = image[j0, i0], image[j0, i0 + 1]
    c, d = image[j0 + 1, i0], image[j0 + 1, i0 + 1]
    top = np.maximum(np.maximum(a, b), np.maximum(c, d))
    fx, fy = fx.astype(np.float32), fy.astype(np.float32)
    if image.ndim == 3:
        fx, fy = fx[:, None], fy[:, None]
    a, b, c, d = (x.astype(np.float32) for x in (a, b, c, d))
    return (1 - fy) * ((1 - fx) * a + fx * b) + fy * ((1 - fx) * c + fx * d), top


def point_albedo_reference(
    points: np.ndarray,
    normals: np.ndarray,
    calib,
    photometry: Photometry,
    rgb: np.ndarray,
    rgb_full: float,
    white: np.ndarray,
    black: np.ndarray,
    grey_full: float,
) -> PointColour:
    """Albedo of a view's points.

    points : (n, 3) float64 mm, camera frame; normals : (n, 3) unit (zero where none);
    calib : ``pipeline.session.Calibration``; rgb : (H, W, 3) colour white image (RGB, any
    dtype) and rgb_full its full scale; white : (n,) the grey white image at each point (the
    cloud's grey value); black : (H, W) the grey black image; grey_full their full scale.
    """
    n = len(points)
    h, w = rgb.shape[:2]
    p = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    cam = calib.camera
    uv = project(p, cam.K_array, cam.dist_array) if n else np.zeros((0, 2))
    with np.errstate(invalid="ignore"):  # NaN (behind the camera) compares False
        inside = np.asarray((uv[:, 0] >= 0) & (uv[:, 0] < w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] < h - 1))
    u = np.where(inside, uv[:, 0], 0.0)
    v = np.where(inside, uv[:, 1], 0.0)
    i0 = np.minimum(np.floor(u).astype(np.int64), w - 2)
    j0 = np.minimum(np.floor(v).astype(np.int64), h - 2)
    fx, fy = u - i0, v - j0
    colour, colour_max = _bilinear(rgb, i0, j0, fx, fy)
    wv = np.asarray(white, dtype=np.float32)
    bv, _ = _bilinear(black, i0, j0, fx, fy)
    clipped = (colour_max >= rgb_full - 1).any(axis=1) | (wv >= grey_full - 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        share = np.where(wv > 0, (wv - bv) / wv, 0.0)

    R, t = calib.projector_from_camera.R_array, calib.projector_from_camera.t_array
    to_light = -R.T @ t - p
    d = np.sqrt(np.einsum("nd,nd->n", to_light, to_light))
    norm = np.sqrt(np.einsum("nd,nd->n", nrm, nrm))
    has_normal = norm > 0
    safe = np.where(has_normal, norm, 1.0)
    cos_i = np.einsum("nd,nd->n", nrm, to_light) / (safe * np.maximum(d, 1e-12))
    cos_e = -np.einsum("nd,nd->n", nrm, p) / (safe * np.maximum(np.sqrt(np.einsum("nd,nd->n", p, p)), 1e-12))
    z = np.where(p[:, 2] > 0, p[:, 2], 1.0)
    falloff = photometry.falloff(p[:, 0] / z, p[:, 1] / z)
    gain = (photometry.reference_mm / np.maximum(d, 1e-12)) ** 2
    grazing = cos_i < np.cos(np.deg2rad(MAX_INCIDENCE_DEG))
    shadow = share < MIN_DIRECT_SHARE

    ok = inside & has_normal & ~clipped & ~shadow & ~grazing
    denom = np.where(ok, gain * cos_i * falloff, 1.0)[:, None] * np.asarray(photometry.white_dn)[None, :]
    albedo = np.where(ok[:, None], colour * share[:, None] / denom, 0.0)
    weight = np.where(ok, np.clip(cos_i, 0, 1) * np.clip(cos_e, 0, 1) * gain, 0.0)
    rejected = {
        "outside_image": int(np.count_nonzero(~inside)),
        "no_normal": int(np.count_nonzero(inside & ~has_normal)),
        "clipped": int(np.count_nonzero(inside & has_normal & clipped)),
        "shadow": int(np.count_nonzero(inside & has_normal & ~clipped & shadow)),
        "grazing": int(np.count_nonzero(inside & has_normal & ~clipped & ~shadow & grazing)),
    }
    return PointColour(albedo.astype(np.float32), weight.astype(np.float32), rejected)


def point_albedo(
    points: np.ndarray,
    normals: np.ndarray,
    calib,
    photometry: Photometry,
    rgb: np.ndarray,
    rgb_full: float,
    white: np.ndarray,
    black: np.ndarray,
    grey_full: float,
) -> PointColour:
    """:func:`point_albedo_reference` as one compiled pass (``pipeline.colour.kernels``): the
    same arguments, the same result (float32 rounding aside)."""
    from pipeline.colour import kernels as k

    n = len(points)
    R, t = calib.projector_from_camera.R_array, calib.projector_from_camera.t_array
    vig = photometry.vignetting
    mode = {"none": 0, "cos4": 1}.get(vig, 2) if isinstance(vig, str) else 2
    coef = np.zeros(3) if isinstance(vig, str) else np.asarray(vig, dtype=np.float64)
    albedo = np.empty((n, 3), np.float32)
    weight = np.empty(n, np.float32)
    reason = np.empty(n, np.int8)
    cam = calib.camera
    k.albedo_pass(
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(normals, dtype=np.float64),
        np.ascontiguousarray(white, dtype=np.float32),
        rgb,
        black,
        cam.K_array,
        cam.dist_array,
        -R.T @ t,
        np.asarray(photometry.white_dn, dtype=np.float64),
        float(photometry.reference_mm),
        mode,
        coef,
        float(rgb_full),
        float(grey_full),
        float(np.cos(np.deg2rad(MAX_INCIDENCE_DEG))),
        float(MIN_DIRECT_SHARE),
        albedo,
        weight,
        reason,
    )
    counts = np.bincount(reason, minlength=6)
    rejected = {
        "outside_image": int(counts[k.OUTSIDE]),
        "no_normal": int(counts[k.NO_NORMAL]),
        "clipped": int(counts[k.CLIPPED]),
        "shadow": int(counts[k.SHADOW]),
        "grazing": int(counts[k.GRAZING]),
    }
    return PointColour(albedo, weight, rejected)
