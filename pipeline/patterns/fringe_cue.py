"""Pattern set ``fringe-cue`` (scans, 2·N images): N-step phase shift of F periods, unwrapped by a one-period cue.

Projector column ``c`` (``0 … width − 1``, pixel centres at integers) and period
``p = width / F`` (not necessarily a whole number of columns). Images, in file order:

| file | pattern |
|---|---|
| 00 … N−1 | fringe ``k``: column ``c`` is sent ``floor(127.5 · (1 + cos(2π·c/p − 2π·k/N)))`` |
| N … 2N−1 | the cue, the same with one period over the width: ``floor(127.5 · (1 + cos(2π·c/width − 2π·k/N)))`` |

No white or black image. SLStudio's ``CodecPhaseShift2x3`` ("2x3") is this set with N = 3,
F = 16 on its 1824-column coding space (p = 114). The decoder
(:mod:`pipeline.patterns.fringe_decode`) unwraps the fine phase with the cue's,
``m = round((F·φ_cue − φ) / 2π)``, ``u = p · (m + φ / 2π)``, and fits the 3 × 3 plane of
``phase-gray`` to every pixel.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

from pydantic import BaseModel, ConfigDict, Field

from pipeline.patterns import PatternParamsError, PatternSet, Profile

if TYPE_CHECKING:  # numpy loads when images are made or decoded, not when a session is read
    import numpy as np


class FringeCueParams(BaseModel):
    """session.json's ``pattern`` object for ``fringe-cue``."""

    model_config = ConfigDict(extra="forbid")

    steps: int = Field(ge=3, le=64, description="N, phase steps of the fringes and of the cue.")
    periods: int = Field(ge=2, le=4096, description="F, fringe periods across the projector width.")


def fringe_values(length: int, steps: int, periods: float) -> np.ndarray:
    """(steps, length) uint8: ``floor(127.5 · (1 + cos(2π·periods·c/length − 2π·k/steps)))``
    (SLStudio's ``pstools::computePhaseVector``, which truncates)."""
    import numpy as np

    c = np.arange(length, dtype=np.float64)
    k = np.arange(steps, dtype=np.float64)[:, None]
    values = 127.5 * (1.0 + np.cos(2 * np.pi * periods * c / length - 2 * np.pi * k / steps))
    return np.floor(values).astype(np.uint8)


class FringeCue(PatternSet):
    name = "fringe-cue"
    kinds = ("scan",)
    Params = FringeCueParams
    params: FringeCueParams
    observation_kind = "pixel"
    default_pattern = {"steps": 3, "periods": 16}
    summary = "N-step phase shift of F periods across the projector, unwrapped by an N-step one-period cue"

    @property
    def steps(self) -> int:
        return self.params.steps

    @property
    def periods(self) -> int:
        return self.params.periods

    @property
    def period(self) -> float:
        """p = width / F, projector columns per fringe period."""
        return self.projector_width / self.periods

    @property
    def image_count(self) -> int:
        return 2 * self.steps

    def check(self) -> None:
        if self.period < 4:
            raise PatternParamsError(
                "pattern.periods",
                f"{self.periods} periods over {self.projector_width} "
                f"columns are {self.period:.2f} columns each; at least 4 are needed",
            )

    def profiles(self) -> list[Profile]:
        w = self.projector_width
        return [Profile("columns", v) for v in fringe_values(w, self.steps, self.periods)] + [
            Profile("columns", v) for v in fringe_values(w, self.steps, 1)
        ]

    def decode_files(self, paths: Sequence, width: int, height: int, params=None, threads: int = 2):
        from pipeline.decode.images import read_view_stack
        from pipeline.decode.params import DecodeParams

        params = params or DecodeParams()
        return self.decode(read_view_stack(paths, width, height, params.channel, threads), params, threads)

    def decode(self, images: np.ndarray, params=None, threads: int = 2):
        import numpy as np

        from pipeline.patterns.fringe_decode import decode_fringes

        images = np.asarray(images)
        n = self.steps
        return decode_fringes(images[:n], images[n : 2 * n], self.periods, self.projector_width, params, threads)


CODEC = FringeCue
