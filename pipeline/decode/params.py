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
SubpixelMethod = Literal["br4", "gaussian3", "parabolic", "centre_of_mass", "blais_rioux4"]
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
    saturation_level: float = Field(
        250.0,
        gt=0.0,
        le=255.0,
        description="A line whose peak sample reaches this grey level (8-bit units) is treated as clipped by the camera and rejected.",
    )
    subpixel: SubpixelMethod = Field(
        "br4",
        description="The estimator of a line's sub-pixel centre: br4 (the original device's), gaussian3, parabolic, centre_of_mass or blais_rioux4.",
    )
    min_line_strength: float = Field(
        0.2,
        gt=0.0,
        le=1.0,
        description="A line peak must rise above the black image by at least this fraction of the pixel's contrast (white minus black).",
    )
    min_dominance: float = Field(
        1.25,
        ge=1.0,
        description="A line peak, black subtracted, must be at least this many times brighter than the same pixel in every other line-shift image.",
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
