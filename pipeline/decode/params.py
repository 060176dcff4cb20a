"""Parameters of the decode stage (pattern set ``gray10-lineshift8``).

Grey-level thresholds are given in 8-bit units whatever the images' depth; for
16-bit images they are multiplied by 257 (65535 / 255), see :meth:`DecodeParams.scale`.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from pipeline.decode.subpixel import SubpixelMethod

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
        5.0,
        ge=0.0,
        description="The contrast threshold is lowered from min_contrast to this many times the noise of white minus black measured in the view (its shot and read noise), but not below 3 grey levels; 0 keeps min_contrast fixed.",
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
    max_code_offset: int = Field(
        2,
        ge=0,
        le=3,
        description="The largest accepted distance in projector columns between a line's column and the Gray-code column at its peak; larger means the two codes disagree.",
    )

    def scale(self, dtype: np.dtype) -> float:
        """Factor from 8-bit units to the units of images of ``dtype`` (1 or 257)."""
        return 257.0 if np.dtype(dtype) == np.uint16 else 1.0
