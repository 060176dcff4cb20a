"""The rig's photometric calibration: calibration.json's optional ``colour`` section.

```json
"colour": {"white_dn": [r, g, b], "reference_mm": 544.0, "vignetting": "cos4"}
```

- ``white_dn``: the colour image's white minus black (in its own grey levels) of a surface of
  albedo 1 facing the projector at ``reference_mm`` from its centre, in the middle of the
  image; a white reference card gives it.
- ``vignetting``: ``"none"``, ``"cos4"`` (natural falloff, ``cos⁴`` of the ray's angle to the
  optical axis) or ``{"radial": [a1, a2, a3]}`` (``1 + a1 r² + a2 r⁴ + a3 r⁶`` in normalised
  image coordinates).

Without the section, albedo is relative: ``white_dn`` is the image's full scale and the
reference distance the projector's distance to the turntable origin (or 1 m without a
turntable), the same for every view, so colours still agree across views.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import CalibrationError


@dataclass(frozen=True)
class Photometry:
    """white_dn : (3,) grey levels; reference_mm : mm; vignetting : "none" | "cos4" | (3,) radial
    coefficients; calibrated : whether calibration.json gave it (else relative albedo)."""

    white_dn: tuple[float, float, float]
    reference_mm: float
    vignetting: str | tuple[float, float, float]
    calibrated: bool

    def falloff(self, xn: np.ndarray, yn: np.ndarray) -> np.ndarray:
        """Relative illumination of the camera at normalised coordinates (n,) each → (n,)."""
        r2 = xn * xn + yn * yn
        if self.vignetting == "cos4":
            return 1.0 / (1.0 + r2) ** 2
        if self.vignetting == "none":
            return np.ones_like(r2)
        assert not isinstance(self.vignetting, str)
        a1, a2, a3 = self.vignetting
        return 1.0 + r2 * (a1 + r2 * (a2 + r2 * a3))


def _number(value: Any, path: Path, key: str, positive: bool = True) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or (positive and value <= 0)
    ):
        raise CalibrationError(f"must be a finite {'positive ' if positive else ''}number, got {value!r}", path, key)
    return float(value)


def parse_photometry(section: Any, path: Path) -> Photometry:
    """Validate a ``colour`` section (a dict from calibration.json); CalibrationError naming the key."""
    if not isinstance(section, dict):
        raise CalibrationError("must be an object", path, "colour")
    dn = section.get("white_dn")
    if not isinstance(dn, list) or len(dn) != 3:
        raise CalibrationError("must be three numbers (red, green, blue)", path, "colour.white_dn")
    white = tuple(_number(v, path, "colour.white_dn") for v in dn)
    if "reference_mm" not in section:
        raise CalibrationError("missing required key", path, "colour.reference_mm")
    ref = _number(section["reference_mm"], path, "colour.reference_mm")
    vig = section.get("vignetting", "none")
    if isinstance(vig, dict) and set(vig) == {"radial"} and isinstance(vig["radial"], list) and len(vig["radial"]) == 3:
        vignetting: str | tuple[float, float, float] = tuple(  # type: ignore[assignment]
            _number(v, path, "colour.vignetting.radial", positive=False) for v in vig["radial"]
        )
    elif vig in ("none", "cos4"):
        vignetting = vig
    else:
        raise CalibrationError(
            f'must be "none", "cos4" or {{"radial": [a1, a2, a3]}}, got {vig!r}', path, "colour.vignetting"
        )
    return Photometry(white, ref, vignetting, True)  # type: ignore[arg-type]


def session_photometry(calib, calibration_path: Path, full_scale: float) -> Photometry:
    """The calibration's photometry, or the relative default (module docstring).

    calib : ``pipeline.session.Calibration`` (its unknown keys are kept: ``model_extra``);
    full_scale : the colour image's largest grey level (255 or 65535).
    """
    extra = calib.model_extra or {}
    if "colour" in extra:
        return parse_photometry(extra["colour"], calibration_path)
    R, t = calib.projector_from_camera.R_array, calib.projector_from_camera.t_array
    centre = -R.T @ t
    ref = 1000.0
    if calib.turntable is not None:
        ref = float(np.linalg.norm(calib.turntable.origin_array - centre))
    return Photometry((full_scale,) * 3, ref, "none", False)
