"""Parameters of ``p3d calibrate`` (``CalibrateParams``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class CalibrateParams(BaseModel):
    """How a calibration session is turned into calibration.json."""

    model_config = ConfigDict(extra="forbid")

    distortion: Literal["brown", "radial1"] = Field(
        "brown",
        description="Lens model: OpenCV's Brown model (k1, k2, p1, p2, k3), or the original device's one-parameter radial model found by a coarse-to-fine sweep and stored as its best Brown equivalent.",
    )
    fix_k3: bool = Field(
        True,
        description="Keep the sixth-order radial coefficient k3 at zero (a few board views cannot separate it from k2).",
    )
    corner_method: Literal["classic", "sb"] = Field(
        "classic",
        description="Chessboard corner finder: findChessboardCorners with cornerSubPix (classic, the more accurate on the virtual rig), or findChessboardCornersSB; the other is tried when the first finds nothing.",
    )
    min_contrast: float = Field(
        8.0,
        gt=0.0,
        description="Least white-minus-black difference (8-bit grey levels) for a pixel's projector code to count; low enough that the black squares decode.",
    )
    window_scale: float = Field(
        0.8,
        gt=0.0,
        le=2.0,
        description="Half-width of the local-homography window around each corner, as a fraction of the corner spacing in the image.",
    )
    min_fill: float = Field(
        0.25,
        gt=0.0,
        le=1.0,
        description="Least fraction of a corner's window that must be decoded for the corner to be mapped into the projector.",
    )
    outlier_factor: float = Field(
        3.0,
        gt=1.0,
        description="A view whose reprojection RMS exceeds this multiple of the median view's (and outlier_floor_px) is flagged and left out.",
    )
    outlier_floor_px: float = Field(
        0.15, ge=0.0, description="Views whose reprojection RMS is below this (pixels) are never flagged as outliers."
    )
    min_views: int = Field(
        4,
        ge=3,
        description="Fewest views with the whole board found (and mapped into the projector) that a calibration accepts.",
    )
    min_table_views: int = Field(
        3,
        ge=2,
        description="Fewest board-on-turntable views (with angle_deg) needed to fit the turntable axis; with fewer, calibration.json gets no turntable.",
    )
