"""Parameters of the virtual rig (``SimRigParams``): sizes, angles, optics, radiometry, noise.

Every default is chosen to look like the original 2010 device (a 3 MP CMOS camera with a
12 mm lens, a small 800 × 600 DLP projector, a 25 cm turntable) and is documented in its
field's description and in ``docs/virtual-rig.md``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class SimRigParams(BaseModel):
    """Everything the virtual rig needs besides its geometry (``capture.sim.rig``)."""

    model_config = ConfigDict(extra="forbid")

    # -- sizes -----------------------------------------------------------------------
    camera_width: int = Field(
        2048, gt=0, description="Camera image width in pixels; a smaller size keeps the same field of view."
    )
    camera_height: int = Field(1536, gt=0, description="Camera image height in pixels.")
    projector_width: int = Field(
        800, gt=0, le=1024, description="Projector width in pixels (columns); the 10-bit Gray code allows at most 1024."
    )
    projector_height: int = Field(600, gt=0, description="Projector height in pixels (rows).")

    # -- turntable -------------------------------------------------------------------
    views: int = Field(8, ge=1, description="Number of views captured, at nominal angles 0, step_deg, 2 step_deg, ….")
    step_deg: float = Field(
        45.0, description="Nominal turntable step between views, in degrees (counter-clockwise about +z)."
    )
    angle_jitter_deg: float = Field(
        0.6,
        ge=0.0,
        description="Largest error of the true turntable angle about its nominal value, in degrees (view 000 has none).",
    )
    angle_jitter_min_deg: float = Field(
        0.3,
        ge=0.0,
        description="Smallest error of the true angle in views after 000, in degrees, so that a pipeline that trusts the nominal angles is caught.",
    )
    reported_angle_step_deg: float = Field(
        1.0,
        gt=0.0,
        description="Resolution of the angle the turntable reports in view.json: the true angle rounded to a multiple of this, in degrees.",
    )
    disc_albedo: float = Field(
        0.8,
        ge=0.0,
        le=1.0,
        description="Diffuse reflectance of the light-grey turntable disc (radius and thickness in capture.sim.rig).",
    )

    # -- rig geometry (capture.sim.rig; the defaults are the 2010 device) --------------
    triangulation_angle_deg: float = Field(
        20.0,
        ge=5.0,
        le=45.0,
        description="Angle between the camera's and the projector's viewing directions at the aim point, degrees (real rigs: 12-30).",
    )
    projector_side: Literal["right", "left"] = Field(
        "right",
        description="Side of the camera (as it looks) on which the projector sits, on a baseline along the camera's x axis.",
    )
    camera_tilt_deg: float = Field(
        12.0,
        ge=0.0,
        le=60.0,
        description="Downward tilt of the camera's optical axis to the table top, degrees (real rigs: 10-30); the projector aims at the same point.",
    )
    camera_distance_mm: float = Field(
        500.0, gt=100.0, description="Horizontal distance from the camera centre to the turntable axis, mm."
    )
    camera_k1: float = Field(
        -0.14, ge=-0.5, le=0.5, description="Radial distortion k1 of the camera lens (Brown model); k2 is camera_k2."
    )
    camera_k2: float = Field(0.09, ge=-0.5, le=0.5, description="Radial distortion k2 of the camera lens.")
    projector_k1: float = Field(
        -0.05, ge=-0.5, le=0.5, description="Radial distortion k1 of the projector lens (Brown model)."
    )
    projector_k2: float = Field(0.02, ge=-0.5, le=0.5, description="Radial distortion k2 of the projector lens.")

    # -- object ----------------------------------------------------------------------
    object: str = Field(
        "bust",
        description="The object on the turntable, a name of capture.sim.objects.OBJECTS: bust (152 mm, no symmetry) or vase (nearly a surface of revolution; knobs and a box break the symmetry).",
    )
    object_height_mm: float | None = Field(
        None,
        gt=10.0,
        le=300.0,
        description="Height of the object in mm, the shape scaled uniformly; None keeps its natural height (bust 152 mm, vase 180 mm). The aim height and both fields of view scale with it (the rig is set up for the object).",
    )
    albedo_mean: float = Field(
        0.6,
        gt=0.0,
        lt=1.0,
        description="Mean diffuse reflectance of the object's paint (0.15 dark, 0.6 the bust's grey, 0.85 bright).",
    )
    albedo_amplitude: float = Field(
        0.3,
        ge=0.0,
        lt=1.0,
        description="Amplitude of the smooth albedo blotches (10-35 mm across) about albedo_mean, clipped to (0.02, 0.98).",
    )
    albedo_texture: float = Field(
        0.0,
        ge=0.0,
        lt=1.0,
        description="Relative amplitude of a fine albedo texture (grain 0.5-3 mm, like printed paper or wood) multiplying the blotches; 0 is none.",
    )
    object_pose: Literal["upright", "upside-down", "on-side", "random"] = Field(
        "upright",
        description="How the object rests on the table for this pass (capture.sim.poses): upright as modelled, upside-down, on-side (a quarter turn about x), or random (a stable rest pose drawn by object_pose_seed); the truth records the pose.",
    )
    object_pose_seed: int = Field(
        0,
        description="Seed of the random rest pose (object_pose: random): which stable pose and the turn about the axis.",
    )
    colour: bool = Field(
        False,
        description="Whether the object wears colour paint (hue blotches and a lettered label band, capture.sim.paint_rgb) and each view gets a colour white image (views/NNN/white-rgb.png) with the rig's photometric calibration; off renders exactly as before colour existed.",
    )
    mesh_spacing_mm: float = Field(
        0.25,
        gt=0.0,
        description="Target edge length of the object's triangle grid in mm; 0.25 gives about 3 M faces and a chord error under 0.3 micrometres on the smooth parts.",
    )

    # -- sampling and optics ---------------------------------------------------------
    supersample: int = Field(
        3,
        ge=1,
        le=8,
        description="Sub-samples per camera pixel along each axis (supersample squared rays per pixel) to integrate over the pixel's area.",
    )
    camera_psf_sigma_px: float = Field(
        0.6,
        ge=0.0,
        description="Sigma of the camera's Gaussian point-spread function (lens blur and pixel crosstalk), in camera pixels, applied after the pixel-area integration.",
    )
    projector_focus_mm: float | None = Field(
        None,
        gt=0.0,
        description="Depth (projector z) in mm at which the projector is in focus; None means the distance from the projector to the point on the turntable axis that the rig aims at (about 544 mm).",
    )
    projector_blur_sigma_px: float = Field(
        0.35,
        gt=0.0,
        description="Sigma of the projector's Gaussian defocus blur at the focus distance, in projector pixels; each projector pixel is a box of one pixel convolved with it.",
    )
    projector_defocus_px_per_mm: float = Field(
        0.012,
        ge=0.0,
        description="Growth of the projector blur sigma per mm of depth away from focus, in projector pixels per mm (thin lens: sigma_defocus = rate * |z - z_f| * z_f / z, added in quadrature), so about 1 px at 80 mm from focus.",
    )

    # -- radiometry ------------------------------------------------------------------
    exposure: float = Field(
        1.05,
        gt=0.0,
        description="Signal, as a fraction of full scale, of the white pattern on a surface of albedo 1 facing the projector at the reference distance (the focus distance) on the optical axis; 1.05 puts the white image of the bust's mean albedo 0.6 facing the projector at 64 percent of full scale (the bust's median is about 50 percent, its 90th percentile 70-80 percent) and saturates at most 2 percent of its pixels.",
    )
    projector_gamma: float = Field(
        2.2,
        gt=0.0,
        le=4.0,
        description="The projector's response: a pixel sent the 8-bit value v gives the light (v / 255) ** gamma of white (real DLPs lie between 1.8 and 2.4 unless set linear; 1 is linear). Only grey-level patterns (phase-gray's fringes) feel it: 0 and 255 give black and white whatever it is, so binary pattern sets render as they did before it existed.",
    )
    projector_black_level: float = Field(
        0.025,
        ge=0.0,
        lt=1.0,
        description="Light of the black pattern as a fraction of white (a DLP leaks 2-3 percent), inside the projector's field.",
    )
    ambient_level: float = Field(
        0.02,
        ge=0.0,
        description="Ambient room light as a fraction of full scale on a surface of albedo 1, the same on every surface and not shadowed.",
    )
    camera_vignetting: bool = Field(
        True, description="Whether the camera's natural cos^4 falloff toward the image corners is applied."
    )

    # -- sensor ----------------------------------------------------------------------
    full_well_e: float = Field(
        10000.0,
        gt=0.0,
        description="Electrons at full scale (255 DN): a 3.2 micrometre 2010 CMOS pixel holds about 10 000, so the gain is full_well_e / 255 electrons per DN and shot noise is about 2 DN at 70 percent of full scale.",
    )
    read_noise_e: float = Field(
        8.0, ge=0.0, description="Read noise in electrons RMS (about 0.2 DN), added after the Poisson shot noise."
    )
    noise: bool = Field(
        True,
        description="Whether shot noise and read noise are applied (off gives the noise-free, still quantised, image).",
    )
    seed: int = Field(
        2010,
        description="Seed of the random numbers: turntable angle errors and sensor noise; the same seed gives the same session.",
    )

    @model_validator(mode="after")
    def _check(self) -> "SimRigParams":
        if self.angle_jitter_min_deg > self.angle_jitter_deg:
            raise ValueError("angle_jitter_min_deg must not exceed angle_jitter_deg")
        return self

    @property
    def camera_size(self) -> tuple[int, int]:
        """(width, height) in camera pixels."""
        return (self.camera_width, self.camera_height)

    @property
    def projector_size(self) -> tuple[int, int]:
        """(width, height) in projector pixels."""
        return (self.projector_width, self.projector_height)
