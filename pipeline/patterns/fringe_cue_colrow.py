"""Pattern set ``fringe-cue-colrow`` (calibration, 4·N images): ``fringe-cue`` of the columns, then of the rows.

| file | pattern |
|---|---|
| 0 … N−1 | column fringes, F periods across the width (``fringe-cue``'s) |
| N … 2N−1 | column cue, one period across the width |
| 2N … 3N−1 | row fringes, F_r periods down the height: row ``r`` sent ``floor(127.5 · (1 + cos(2π·F_r·r/height − 2π·k/N)))`` |
| 3N … 4N−1 | row cue, one period down the height |

No white or black image: the board is found on the shading (the fringes' amplitude).
SLStudio's calibration sequence (``CodecCalibration``, ``calseqN``) is this set with N = 3,
F = F_r = 16 on its 1824 × 1140 coding space (periods 114 and 71.25). :func:`decode_uv` gives
each pixel's (u, v) and the shading.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pydantic import BaseModel, ConfigDict, Field

from pipeline.patterns import PatternParamsError, PatternSet, Profile
from pipeline.patterns.fringe_cue import fringe_values

if TYPE_CHECKING:  # numpy loads when images are made or decoded, not when a session is read
    import numpy as np


class FringeCueColRowParams(BaseModel):
    """session.json's ``pattern`` object for ``fringe-cue-colrow``."""

    model_config = ConfigDict(extra="forbid")

    steps: int = Field(ge=3, le=64, description="N, phase steps of every fringe and cue.")
    periods: int = Field(ge=2, le=4096, description="F, column fringe periods across the width.")
    row_periods: int = Field(ge=2, le=4096, description="F_r, row fringe periods down the height.")


class FringeCueColRow(PatternSet):
    name = "fringe-cue-colrow"
    kinds = ("calibration",)
    Params = FringeCueColRowParams
    params: FringeCueColRowParams
    observation_kind = "pixel"
    default_pattern = {"steps": 3, "periods": 16, "row_periods": 16}
    summary = "fringe-cue of the columns and of the rows: every pixel's (u, v) for calibration"

    @property
    def image_count(self) -> int:
        return 4 * self.params.steps

    def check(self) -> None:
        for key, n, periods in (
            ("periods", self.projector_width, self.params.periods),
            ("row_periods", self.projector_height, self.params.row_periods),
        ):
            if n / periods < 4:
                raise PatternParamsError(
                    f"pattern.{key}", f"{periods} periods over {n} pixels are fewer than 4 pixels each"
                )

    def profiles(self) -> list[Profile]:
        n, w, h = self.params.steps, self.projector_width, self.projector_height
        return (
            [Profile("columns", v) for v in fringe_values(w, n, self.params.periods)]
            + [Profile("columns", v) for v in fringe_values(w, n, 1)]
            + [Profile("rows", v) for v in fringe_values(h, n, self.params.row_periods)]
            + [Profile("rows", v) for v in fringe_values(h, n, 1)]
        )

    def decode_uv(self, images: np.ndarray, params=None):
        """(u, v, shading, status): per-pixel column and row (H, W) float32 (NaN where invalid),
        the column fringes' amplitude (H, W) float32 and the column map's status
        (``fringe_decode.column_map``); images (4N, H, W) in file order."""
        import numpy as np

        from pipeline.decode.params import DecodeParams
        from pipeline.patterns.fringe_decode import column_map

        params = params or DecodeParams()
        n = self.params.steps
        images = np.asarray(images)
        u, _, amp, _, _, status = column_map(
            images[:n], images[n : 2 * n], self.params.periods, float(self.projector_width), params
        )
        v, _, _, _, _, row_status = column_map(
            images[2 * n : 3 * n], images[3 * n :], self.params.row_periods, float(self.projector_height), params
        )
        bad = (status != 0) | (row_status != 0)
        u[bad] = np.nan
        v[bad] = np.nan
        return u, v, amp, status


CODEC = FringeCueColRow
