"""Acceptance test with artefacts (VDI/VDE 2634 Part 2): the quantities of one view's cloud.

Per view, on the cloud of that view alone (camera frame, mm; one view is one measurement, as
the guideline measures):

- **sphere**: PF, the probing error of form, is the range (max − min) of the radial residuals
  of the least-squares sphere with free radius; PS, the probing error of size, is its fitted
  diameter minus the calibrated one.
- **ball bar**: SD, the sphere-spacing error, is the distance of the two fitted centres minus
  the calibrated distance; PF and PS of each sphere come with it.
- **plane**: F, the flatness measurement error, is the range of the signed distances to the
  least-squares plane.

Ranges are taken after the ``exclude_fraction`` (0.3 %) of the artefact's points with the
largest residuals are left out, and the fit is repeated without them, as the guideline allows;
how many were left out is reported. The artefact's points are found first
(:mod:`pipeline.metrology.segment`): thresholds from the cloud's own noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.errors import StageError
from pipeline.metrology.artefact import BallBarArtefact, PlaneArtefact, SphereArtefact
from pipeline.metrology.fit import Plane, Sphere, fit_plane, fit_sphere
from pipeline.metrology.params import VerifyParams
from pipeline.metrology.segment import Segment, find_plane, find_sphere, local_noise


@dataclass
class Evaluated:
    """One fitted feature after the exclusion: the points kept and their residuals (mm)."""

    shape: Sphere | Plane
    indices: np.ndarray  # (k,) into the view's cloud: the points evaluated
    residuals: np.ndarray  # (k,) mm
    excluded: np.ndarray  # (e,) into the view's cloud: left out as the largest residuals
    segment: Segment


def evaluate(points: np.ndarray, segment: Segment, exclude_fraction: float) -> Evaluated:
    """Fit the segment's points, leave out the ``exclude_fraction`` largest |residuals|, refit."""
    idx = segment.indices
    p = points[idx]
    prior = segment.shape
    shape = fit_sphere(p, prior) if isinstance(prior, Sphere) else fit_plane(p)
    r = shape.residuals(p)
    n_out = int(np.floor(exclude_fraction * len(idx)))
    order = np.argsort(np.abs(r))
    keep, out = np.sort(order[: len(idx) - n_out]), order[len(idx) - n_out :]
    if n_out:
        shape = fit_sphere(p[keep], shape) if isinstance(shape, Sphere) else fit_plane(p[keep])
    return Evaluated(
        shape=shape, indices=idx[keep], residuals=shape.residuals(p[keep]), excluded=idx[out], segment=segment
    )


def _as_sphere(shape: Sphere | Plane) -> Sphere:
    """``shape`` of a feature found as a sphere (its type says only sphere or plane)."""
    assert isinstance(shape, Sphere)
    return shape


def _as_plane(shape: Sphere | Plane) -> Plane:
    """``shape`` of a feature found as a plane."""
    assert isinstance(shape, Plane)
    return shape


def _verdict(value_um: float, mpe_um: float) -> dict[str, Any]:
    return {"value_um": round(float(value_um), 3), "mpe_um": mpe_um, "pass": bool(abs(value_um) <= mpe_um)}


def _feature_record(e: Evaluated) -> dict[str, Any]:
    r = e.residuals * 1e3
    rec: dict[str, Any] = {
        "points": len(e.indices),
        "excluded": len(e.excluded),
        "background_near": int(e.segment.candidates - len(e.segment.indices)),
        "rms_um": round(float(np.sqrt(np.mean(r**2))), 3),
        "range_um": round(float(r.max() - r.min()), 3),
        "sigma_local_um": round(e.segment.sigma_local_um, 3),
        "sigma_fit_um": round(e.segment.sigma_fit_um, 3),
        "band_um": round(e.segment.band_um, 3),
    }
    if isinstance(e.shape, Sphere):
        rec.update(centre_mm=[round(float(v), 6) for v in e.shape.centre], diameter_mm=round(2 * e.shape.radius, 6))
    else:
        rec.update(
            point_mm=[round(float(v), 6) for v in e.shape.point], normal=[round(float(v), 9) for v in e.shape.normal]
        )
    return rec


def _sphere(
    points: np.ndarray, diameter_mm: float, params: VerifyParams, sigma: float, seed: int, where: str
) -> Segment:
    seg = find_sphere(
        points,
        diameter_mm / 2,
        ransac_k=params.ransac_sigmas,
        band_k=params.band_sigmas,
        iterations=params.ransac_iterations,
        seed=seed,
        sigma_local_mm=sigma,
    )
    if seg is None:
        raise StageError(f"no sphere of diameter {diameter_mm:g} mm found in the cloud", where)
    return seg


def verify_view(points: np.ndarray, artefact, params: VerifyParams, where: str = "") -> tuple[dict, list[Evaluated]]:
    """The guideline's quantities of one view's cloud.

    points : (n, 3) mm; artefact : a model from :mod:`pipeline.metrology.artefact`;
    where : the cloud's path, for errors. Returns (record for verify.json, evaluated features).
    Raises StageError when the artefact is not found.
    """
    if len(points) < 100:
        raise StageError(f"the cloud holds {len(points)} points; too few to find an artefact", where)
    sigma = local_noise(points)
    out: dict[str, Any] = {"points_in_cloud": len(points), "sigma_local_um": round(sigma * 1e3, 3)}
    feats: list[Evaluated] = []
    if isinstance(artefact, SphereArtefact):
        e = evaluate(points, _sphere(points, artefact.diameter_mm, params, sigma, 0, where), params.exclude_fraction)
        feats.append(e)
        out["sphere"] = _feature_record(e)
        out["PF"] = _verdict(out["sphere"]["range_um"], params.mpe_form_um)
        out["PS"] = _verdict((2 * _as_sphere(e.shape).radius - artefact.diameter_mm) * 1e3, params.mpe_size_um)
    elif isinstance(artefact, BallBarArtefact):
        remaining = np.arange(len(points))
        for k, dia in enumerate(artefact.diameters_mm):
            seg = _sphere(points[remaining], dia, params, sigma, k, where)
            # Back to the cloud's indices; the sphere's region is then taken out for the next one.
            seg.indices = remaining[seg.indices]
            feats.append(evaluate(points, seg, params.exclude_fraction))
            ball = _as_sphere(seg.shape)
            near = np.linalg.norm(points[remaining] - ball.centre, axis=1) < ball.radius * 1.2
            remaining = remaining[~near]
        # Sphere A is the one nearer the cloud's first sphere in the manifest order: match by size when
        # they differ, otherwise keep the order found.
        if artefact.diameters_mm[0] != artefact.diameters_mm[1]:
            d = [2 * _as_sphere(f.shape).radius for f in feats]
            if abs(d[0] - artefact.diameters_mm[1]) + abs(d[1] - artefact.diameters_mm[0]) < abs(
                d[0] - artefact.diameters_mm[0]
            ) + abs(d[1] - artefact.diameters_mm[1]):
                feats.reverse()
        out["spheres"] = [_feature_record(f) for f in feats]
        distance = float(np.linalg.norm(_as_sphere(feats[0].shape).centre - _as_sphere(feats[1].shape).centre))
        out["centre_distance_mm"] = round(distance, 6)
        out["SD"] = _verdict((distance - artefact.centre_distance_mm) * 1e3, params.mpe_spacing_um)
        for k, (f, dia) in enumerate(zip(feats, artefact.diameters_mm)):
            out[f"PF_{'AB'[k]}"] = _verdict(out["spheres"][k]["range_um"], params.mpe_form_um)
            out[f"PS_{'AB'[k]}"] = _verdict((2 * _as_sphere(f.shape).radius - dia) * 1e3, params.mpe_size_um)
    elif isinstance(artefact, PlaneArtefact):
        found = find_plane(
            points,
            ransac_k=params.ransac_sigmas,
            band_k=params.band_sigmas,
            iterations=params.ransac_iterations,
            sigma_local_mm=sigma,
        )
        if found is None:
            raise StageError("no plane found in the cloud", where)
        e = evaluate(points, found, params.exclude_fraction)
        feats.append(e)
        out["plane"] = _feature_record(e)
        p = points[e.indices] - _as_plane(e.shape).point
        u = np.linalg.svd(p, full_matrices=False)[2]
        extent = np.ptp(p @ u[:2].T, axis=0)
        out["plane"]["extent_mm"] = [round(float(x), 3) for x in extent]
        out["F"] = _verdict(out["plane"]["range_um"], params.mpe_flatness_um)
    else:  # pragma: no cover - parse_artefact admits only the three
        raise StageError(f"cannot verify an artefact of type {artefact.type!r}", where)
    quantities = [k for k in out if k[:2] in ("PF", "PS", "SD") or k == "F"]
    out["pass"] = all(out[k]["pass"] for k in quantities)
    return out, feats
