"""Parameters of the cloud stage (observations to a per-view point cloud)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class CloudParams(BaseModel):
    """Triangulation, working volume and normal estimation settings; lengths in mm."""

    model_config = ConfigDict(extra="forbid")

    # -- triangulation ---------------------------------------------------------------
    max_residual_px: float = Field(
        1e-7,
        gt=0,
        description="A triangulated point is kept only if its projection into the projector "
        "lies within this many projector pixels of its decoded column (the solver "
        "converges far below it; a larger residual means it did not converge).",
    )
    max_camera_error_px: float = Field(
        1e-6,
        gt=0,
        description="The camera ray of an observation must reproject onto its pixel within "
        "this many camera pixels, which guards the inversion of the camera's lens model.",
    )
    min_angle_deg: float = Field(
        2.0,
        ge=0,
        lt=90,
        description="Observations whose camera ray crosses the projector column surface at "
        "less than this angle in degrees are dropped, as their depth is ill-conditioned.",
    )
    max_iterations: int = Field(
        12,
        ge=2,
        le=100,
        description="The largest number of Newton steps spent on one projector column "
        "intersection before the observation is dropped as not converged.",
    )
    projector_row_margin_px: float = Field(
        50.0,
        ge=0,
        description="A triangulated point must project into the projector image widened by "
        "this many pixels on each side, since the projector cannot have lit it otherwise.",
    )

    # -- working volume (a cylinder about the turntable axis) --------------------------
    radius_mm: float | None = Field(
        None,
        gt=0,
        description="Points farther than this from the turntable axis, in mm, lie outside "
        "the working volume and are dropped; null takes it from the calibration: "
        "how far beside the axis both the camera sees and the projector lights a "
        "point (the rig's field at the axis, pipeline.cloud.volume.field_volume).",
    )
    z_min_mm: float = Field(
        1.0,
        description="Points lower than this above the table top, in mm, are dropped; the "
        "default just above zero removes the table itself (its points lie within "
        "0.25 mm of it on the virtual rig at full resolution, but reach past 0.5 mm "
        "at 512 x 384).",
    )
    z_max_mm: float | None = Field(
        None,
        description="Points higher than this above the table top, in mm, are dropped; null takes "
        "it from the calibration: the highest point of the working cylinder that both "
        "devices' fields reach.",
    )

    # -- normals --------------------------------------------------------------------
    normal_max_edge_mm: float = Field(
        1.5,
        gt=0,
        description="A grid neighbour (next camera row or next projector column) farther "
        "than this in mm from a point is not used for its normal, so normals "
        "are not taken across depth discontinuities (grid neighbours are normally "
        "0.1 to 0.5 mm apart at 500 mm).",
    )
    normal_min_sine: float = Field(
        0.2,
        gt=0,
        le=1,
        description="The two grid tangents of a point must make an angle whose sine is at "
        "least this, otherwise the point falls back to a neighbourhood normal.",
    )
    pca_neighbours: int = Field(
        12,
        ge=3,
        le=64,
        description="The number of nearest points used for the fallback normal of a point "
        "whose grid neighbours do not give one.",
    )
    pca_radius_mm: float = Field(
        1.5, gt=0, description="Only points within this distance in mm count for a fallback normal."
    )
    pca_min_neighbours: int = Field(
        5,
        ge=3,
        description="A fallback normal needs at least this many points (the point included) "
        "within pca_radius_mm; points with fewer get no normal.",
    )
    drop_without_normal: bool = Field(
        True,
        description="Whether points that get no normal at all are dropped from the cloud "
        "(otherwise they are kept with a zero normal).",
    )

    @model_validator(mode="after")
    def _check(self) -> "CloudParams":
        if self.z_max_mm is not None and self.z_max_mm <= self.z_min_mm:
            raise ValueError(f"z_max_mm ({self.z_max_mm}) must be above z_min_mm ({self.z_min_mm})")
        if self.pca_min_neighbours > self.pca_neighbours:
            raise ValueError("pca_min_neighbours cannot exceed pca_neighbours")
        return self
