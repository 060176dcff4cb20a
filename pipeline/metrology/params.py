"""Parameters of ``p3d verify`` (acceptance test with artefacts) and ``p3d compare``."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class VerifyParams(BaseModel):
    """Maximum permissible errors (MPE) of VDI/VDE 2634 Part 2 and how the points are taken."""

    model_config = ConfigDict(extra="forbid")

    mpe_form_um: float = Field(
        60.0,
        gt=0,
        description="Maximum permissible probing error of form PF (range of "
        "the radial residuals of a sphere fit with free radius), micrometres.",
    )
    mpe_size_um: float = Field(
        10.0,
        gt=0,
        description="Maximum permissible probing error of size |PS| (fitted minus calibrated diameter), micrometres.",
    )
    mpe_spacing_um: float = Field(
        20.0,
        gt=0,
        description="Maximum permissible sphere-spacing error |SD| (fitted "
        "minus calibrated centre distance of a ball bar), micrometres.",
    )
    mpe_flatness_um: float = Field(
        60.0,
        gt=0,
        description="Maximum permissible flatness measurement error F "
        "(range of the signed distances to the fitted plane), micrometres.",
    )
    exclude_fraction: float = Field(
        0.003,
        ge=0.0,
        lt=0.05,
        description="Share of the points with the largest "
        "residuals left out before the ranges PF and F are taken (the guideline allows "
        "0.3 percent); the count left out is reported.",
    )
    band_sigmas: float = Field(
        10.0,
        gt=2.0,
        description="An artefact's points are those within this many robust "
        "sigmas (1.4826 MAD) of its refined fit; farther points near it (post, rod, table) are "
        "background.",
    )
    ransac_sigmas: float = Field(
        10.0,
        gt=2.0,
        description="RANSAC counts a point as on a candidate within this many "
        "local-noise sigmas (from quadric fits to 24 neighbours).",
    )
    ransac_iterations: int = Field(2000, ge=50, description="Minimal samples RANSAC tries per shape.")
    map_limit_um: float = Field(
        30.0, gt=0, description="Colour scale of the residual maps, plus and minus this many micrometres."
    )


class CompareParams(BaseModel):
    """Deviation of the scan from a reference model (``p3d compare``)."""

    model_config = ConfigDict(extra="forbid")

    scan: Literal["fused", "simplified", "mesh"] = Field(
        "fused",
        description="What is compared with the reference: "
        "the fused cloud, the simplified cloud or the mesh's vertices.",
    )
    tolerance_um: float = Field(
        50.0,
        gt=0,
        description="A point is within tolerance when its signed deviation lies "
        "within plus and minus this many micrometres; the share within is reported.",
    )
    align: Literal["icp", "initial+icp", "none"] = Field(
        "icp",
        description="Best-fit alignment of the scan to the "
        "reference: icp (robust point-to-plane ICP from where the scan "
        "is), initial+icp (first a coarse alignment of the principal "
        "axes, for scans in another frame), none.",
    )
    max_distance_mm: float = Field(
        2.0,
        gt=0,
        description="ICP ignores pairs farther apart than this, mm, in its first "
        "iteration; later iterations narrow it to the robust spread of the deviations.",
    )
    min_overlap: float = Field(
        0.5,
        gt=0,
        le=1.0,
        description="Share of the scan's points that must lie within "
        "max_distance_mm of the reference after alignment; less means the two do not overlap.",
    )
    map_limit_um: float = Field(
        50.0, gt=0, description="Colour scale of the deviation maps, plus and minus this many micrometres."
    )
    sample: int = Field(400_000, ge=1000, description="Most scan points used by the alignment (all are measured).")
