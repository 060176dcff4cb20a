"""Parameters of the decode stage (every pattern set; the ``phase_`` ones are ``phase-gray``'s).

Grey-level thresholds are given in 8-bit units whatever the images' depth; for
16-bit images they are multiplied by 257 (65535 / 255), see :meth:`DecodeParams.scale`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

from pydantic import BaseModel, ConfigDict, Field

if TYPE_CHECKING:
    import numpy as np

#: The sub-pixel estimators of ``pipeline.decode.subpixel``, by name.
SubpixelMethod = Literal["adaptive", "br4", "gaussian3", "parabolic", "centre_of_mass", "blais_rioux4"]
Channel = Literal["green", "red", "blue", "gray"]


class DecodeParams(BaseModel):
    """How one view's 20 images become line observations."""

    model_config = ConfigDict(extra="forbid")

    channel: Channel = Field(
        "green",
        description="The channel of colour images to decode (gray mixes all three); grayscale images are used as they are.",
    )
    min_contrast: float = Field(
        8.0,
        ge=1.0,
        description="A pixel is decoded only where the white image exceeds the black image by at least this many grey levels (8-bit units); 8 decodes the virtual rig's bust where it is lit at up to about 85 degrees incidence, and the line tests still reject the peaks that noise makes there.",
    )
    min_contrast_sigmas: float = Field(
        3.0,
        ge=0.0,
        description="The contrast threshold is lowered from min_contrast to this many times the noise of white minus black measured in the view (its shot and read noise), but not below 2 grey levels; 0 keeps min_contrast fixed. It is a pre-filter: the line tests (strength, a rise of min_margin_sigmas over black, dominance, the Gray code's agreement) reject the peaks noise makes; at 5 the dim rigs of the family lost 2.7 percent of the surface the lines reach at no gain in accuracy, at 2 a few noise peaks in a band of 1.4 sigma contrast passed every test.",
    )
    saturation_level: float = Field(
        250.0,
        gt=0.0,
        le=255.0,
        description="A line whose peak sample reaches this grey level (8-bit units) is treated as clipped by the camera and rejected.",
    )
    subpixel: SubpixelMethod = Field(
        "adaptive",
        description="The estimator of a line's sub-pixel centre: adaptive (a box derivative whose length follows the line width measured per 32-pixel tile of the view), br4 (the original device's), gaussian3, parabolic, centre_of_mass or blais_rioux4.",
    )
    warp_correction: bool = Field(
        True,
        description="The adaptive estimator's centres are corrected for the bias a curved surface gives a wide estimator (the line's flanks stretched on one side, squeezed on the other), computed from the curvature of the column-to-camera mapping measured on the same row and from the estimator's span and the line width; false keeps the raw estimates.",
    )
    along_line_rows: int = Field(
        5,
        ge=0,
        le=8,
        description="Each line centre is refitted with the same line's centres on up to this many rows above and below (a parabola through them by least squares, so the line's curvature biases nothing; a row off its neighbours' line by more than 4 times the view's measured scatter left out); 0 keeps every row's own estimate.",
    )
    min_line_strength: float = Field(
        0.2,
        gt=0.0,
        le=1.0,
        description="A line peak must rise above the black image by at least this fraction of the pixel's contrast (white minus black).",
    )
    min_dominance: float = Field(
        1.05,
        ge=1.0,
        description="A line peak, black subtracted, must be at least this many times brighter than the same pixel in every other line-shift image, where a projector column spans 2 camera pixels or more (measured in the view); toward 1 pixel a column the factor rises to 1.25, since neighbouring lines then share pixels.",
    )
    dominance_noise_sigmas: float = Field(
        5.0,
        ge=0.0,
        description="A line peak short of min_dominance is still kept where it rises above the second brightest line-shift image by this many times the noise of that difference, measured in the view (wide, blurred lines: the neighbouring column is nearly as bright at the centre); 0 turns this off.",
    )
    min_margin_sigmas: float = Field(
        3.0,
        ge=0.0,
        description="Every line peak must rise above the black image by at least this many times its own noise, measured in the view: in dim, noisy parts of a view the dominance factor alone passes noise maxima over a near-black second image (and the Gray code there passes a random column 5 times in 8); 0 turns this off.",
    )
    max_code_offset: int = Field(
        2,
        ge=0,
        le=3,
        description="The largest accepted distance in projector columns between a line's column and the Gray-code column at its peak; larger means the two codes disagree.",
    )

    phase_min_modulation: float = Field(
        0.3,
        ge=0.0,
        le=1.0,
        description="phase-gray: a pixel's fringe modulation over its contrast (white minus black) must reach this fraction of the view's median, else it is blurred, mixed or lit by stray light and rejected.",
    )
    phase_min_contrast: float = Field(
        3.0,
        ge=1.0,
        description="phase-gray: a pixel is decoded where the white image exceeds the black image by at least this many grey levels (8-bit units); lower than min_contrast because a phase needs no peak to stand out and the 3x3 fit rejects the pixels noise spoils (3 decodes the virtual rig's bust at grazing light, lifting completeness from 98.6 to 99.3 percent of view 000).",
    )
    phase_min_local_modulation: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="phase-gray: a pixel's modulation ratio must reach this fraction of the largest among its 8 neighbours; the light of two surfaces of different phase mixed in one pixel (a depth edge, an occlusion) partly cancels. 0 (off) by default: on the virtual rig 0.8 lowered the RMS from 8.9 to 6.9 micrometres but also completeness from 99.7 to 99.3 percent (measured before the 3x3 plane had to be held on both sides), as grazing surfaces lose modulation without mixing.",
    )
    phase_max_code_error: float = Field(
        0.375,
        gt=0.0,
        le=0.5,
        description="phase-gray: the largest accepted distance, in fringe periods, between the Gray code's coarse column (the centre of its half period) and the unwrapped column; correct pixels lie within 0.25 plus their noise.",
    )
    phase_window: Literal["3x3", "1x1"] = Field(
        "3x3",
        description="phase-gray: 3x3 fits a robust plane to each pixel's unwrapped column and its 8 neighbours (pixels that disagree with their neighbours are rejected); 1x1 keeps every pixel's own value.",
    )
    phase_outlier_sigma: float = Field(
        4.0,
        gt=0.0,
        description="phase-gray: a sample of the 3x3 window further from the fitted plane than this many times its own noise (measured on the view, inversely proportional to the modulation) is dropped from the fit.",
    )

    def scale(self, dtype: np.dtype) -> float:
        """Factor from 8-bit units to the units of images of ``dtype`` (1 or 257)."""
        import numpy as np  # here, not at the top: the config loads this module, and needs no numpy

        return 257.0 if np.dtype(dtype) == np.uint16 else 1.0
