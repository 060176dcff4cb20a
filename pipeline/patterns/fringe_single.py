"""Pattern set ``fringe-single`` (scans, N images): N-step phase shift of one period across the projector.

Fringe ``k`` (``k = 0 … N−1``) sends column ``c`` the value
``floor(127.5 · (1 + cos(2π·c/width − 2π·k/N)))``; no white, black or code image. The
column is the wrapped phase itself, ``u = width · φ / 2π``: no unwrapping, and its noise is
that of the phase times the whole width. SLStudio's ``CodecPhaseShift3`` ("3ps") is this set
with N = 3 on its 1824-column coding space. The decoder is ``fringe-cue``'s without a cue
(:mod:`pipeline.patterns.fringe_decode`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

from pydantic import BaseModel, ConfigDict, Field

from pipeline.patterns import PatternSet, Profile
from pipeline.patterns.fringe_cue import fringe_values

if TYPE_CHECKING:  # numpy loads when images are made or decoded, not when a session is read
    import numpy as np


class FringeSingleParams(BaseModel):
    """session.json's ``pattern`` object for ``fringe-single``."""

    model_config = ConfigDict(extra="forbid")

    steps: int = Field(ge=3, le=64, description="N, phase steps.")


class FringeSingle(PatternSet):
    name = "fringe-single"
    kinds = ("scan",)
    Params = FringeSingleParams
    params: FringeSingleParams
    observation_kind = "pixel"
    default_pattern = {"steps": 3}
    summary = "N-step phase shift of one period across the projector (no unwrapping; coarse)"

    @property
    def image_count(self) -> int:
        return self.params.steps

    def profiles(self) -> list[Profile]:
        return [Profile("columns", v) for v in fringe_values(self.projector_width, self.params.steps, 1)]

    def decode_files(self, paths: Sequence, width: int, height: int, params=None, threads: int = 2):
        from pipeline.decode.images import read_view_stack
        from pipeline.decode.params import DecodeParams

        params = params or DecodeParams()
        return self.decode(read_view_stack(paths, width, height, params.channel, threads), params, threads)

    def decode(self, images: np.ndarray, params=None, threads: int = 2):
        import numpy as np

        from pipeline.patterns.fringe_decode import decode_fringes

        return decode_fringes(np.asarray(images), None, 1, self.projector_width, params, threads)


CODEC = FringeSingle
