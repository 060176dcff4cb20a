"""Pattern set ``gray-noinv`` (scans, 2 + bits images): the most significant Gray bits, no inverses.

White, black, then the Gray code of projector column ``c`` from bit ``B − 1``
(``B = ceil(log2(projector width))``) down to bit ``B − bits``, most significant first, lit
where that bit of ``c ^ (c >> 1)`` is 1. The ``d = B − bits`` lowest bits are not shown, so
the code names a *stripe* ``s = c >> d`` of ``2^d`` columns (the bits shown are exactly the
Gray code of ``s``). SLStudio's Gray code (``CodecGrayCode``) is this set with
``bits = 10`` on its 1824-column coding space (B = 11, stripes of 2 columns: one native
mirror column of the LightCrafter's diamond array).

The decoder (:mod:`pipeline.patterns.gray_noinv_edges`) gives sub-pixel **stripe edges**:
a bit is read against the pixel's own mid-level ``(white + black) / 2``, and where the bit
that flips between two neighbouring pixels of a camera row crosses that level the boundary
between stripes ``s`` and ``s + 1`` lies, at projector coordinate
``u = (s + 1) · 2^d − 0.5`` (the right edge of column ``(s + 1) · 2^d − 1``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

from pydantic import BaseModel, ConfigDict, Field

from pipeline.patterns import PatternParamsError, PatternSet, Profile, bits_for, gray_bit_planes, on_off

if TYPE_CHECKING:  # numpy loads when images are made or decoded, not when a session is read
    import numpy as np


class GrayNoInvParams(BaseModel):
    """session.json's ``pattern`` object for ``gray-noinv``."""

    model_config = ConfigDict(extra="forbid")

    bits: int = Field(
        ge=2,
        le=16,
        description="How many of the column's Gray bits are projected, most "
        "significant first (the lowest B − bits are left out).",
    )


class GrayNoInv(PatternSet):
    name = "gray-noinv"
    kinds = ("scan",)
    Params = GrayNoInvParams
    params: GrayNoInvParams
    observation_kind = "line"
    default_pattern = {"bits": 10}
    summary = (
        "the most significant Gray bits of the column without inverses, read against the mid-level: "
        "a sub-pixel stripe edge wherever a bit flips"
    )

    @property
    def code_bits(self) -> int:
        """B = ceil(log2(projector width))."""
        return bits_for(self.projector_width)

    @property
    def dropped_bits(self) -> int:
        """d = B − bits: the low bits not shown; a stripe is 2^d columns wide."""
        return self.code_bits - self.params.bits

    @property
    def stripe_width(self) -> int:
        return 1 << self.dropped_bits

    @property
    def stripes(self) -> int:
        """Stripes the projector holds (the last one may be narrower)."""
        return -(-self.projector_width // self.stripe_width)

    @property
    def image_count(self) -> int:
        return 2 + self.params.bits

    def check(self) -> None:
        if self.params.bits > self.code_bits:
            raise PatternParamsError(
                "pattern.bits",
                f"{self.params.bits} bits are more than the {self.code_bits} that {self.projector_width} columns need",
            )

    def edge_coordinate(self, left_stripe: np.ndarray) -> np.ndarray:
        """Projector column coordinate of the edge between stripes ``s`` and ``s + 1``."""
        import numpy as np

        return (np.asarray(left_stripe, np.float64) + 1.0) * self.stripe_width - 0.5

    def profiles(self) -> list[Profile]:
        import numpy as np

        w = self.projector_width
        bits = gray_bit_planes(w, self.code_bits, lowest=self.dropped_bits)
        return [Profile("columns", np.full(w, 255, np.uint8)), Profile("columns", np.zeros(w, np.uint8))] + [
            Profile("columns", on_off(b)) for b in bits
        ]

    def decode_files(self, paths: Sequence, width: int, height: int, params=None, threads: int = 2):
        from pipeline.decode.images import read_view_stack
        from pipeline.decode.params import DecodeParams

        params = params or DecodeParams()
        return self.decode(read_view_stack(paths, width, height, params.channel, threads), params, threads)

    def decode(self, images: np.ndarray, params=None, threads: int = 2):
        from pipeline.patterns.gray_noinv_edges import decode_gray_noinv_edges

        return decode_gray_noinv_edges(images, self, params)


CODEC = GrayNoInv
