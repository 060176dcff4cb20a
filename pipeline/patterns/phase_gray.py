"""Pattern set ``phase-gray`` (scans, 2 + N + B − b + 1 images; ``docs/session-format.md``).

White, black, N fringes of period ``P = 2^b`` projector columns (fringe ``k`` sends column
``c`` the value ``round(255 · (0.5 + 0.5 · cos(2π·c/P − 2π·k/N)))``), then the Gray code of
the column from bit ``B − 1`` (``B = ceil(log2(projector width))``) down to bit ``b − 1``,
one bit finer than the period so that the fringe order is safe at period edges.
The decoder (:mod:`pipeline.patterns.phase_decode`) gives every camera pixel a sub-pixel
projector column.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from pipeline.patterns import PatternParamsError, PatternSet, Profile, bits_for, gray_bit_planes, on_off


class PhaseGrayParams(BaseModel):
    """session.json's ``pattern`` object for ``phase-gray``."""

    model_config = ConfigDict(extra="forbid")

    steps: int = Field(ge=3, le=64, description="N, the number of phase steps (fringe images).")
    period: int = Field(ge=4, le=1024, description="P, projector columns per fringe period: a power of two.")

    @field_validator("period")
    @classmethod
    def _power_of_two(cls, value: int) -> int:
        if value & (value - 1):
            raise ValueError(f"period must be a power of two (4, 8, 16, …), not {value}")
        return value


def fringe_values(width: int, steps: int, period: int) -> np.ndarray:
    """(steps, width) uint8: what fringe k sends column c (the contract's formula)."""
    c = np.arange(width, dtype=np.float64)
    k = np.arange(steps, dtype=np.float64)[:, None]
    return np.rint(255.0 * (0.5 + 0.5 * np.cos(2 * np.pi * c / period - 2 * np.pi * k / steps))).astype(np.uint8)


class PhaseGray(PatternSet):
    name = "phase-gray"
    kinds = ("scan",)
    Params = PhaseGrayParams
    params: PhaseGrayParams  # what PatternSet's constructor is given for this set
    observation_kind = "pixel"
    default_pattern = {"steps": 8, "period": 8}
    summary = "N-step phase shift of period P, unwrapped by a Gray code one bit finer than the period"

    @property
    def steps(self) -> int:
        return self.params.steps

    @property
    def period(self) -> int:
        return self.params.period

    @property
    def period_bits(self) -> int:
        """b = log2(P)."""
        return self.period.bit_length() - 1

    @property
    def code_bits(self) -> int:
        """B = ceil(log2(projector width))."""
        return bits_for(self.projector_width)

    @property
    def gray_images(self) -> int:
        """B − b + 1 Gray-code images (bits B − 1 … b − 1)."""
        return self.code_bits - self.period_bits + 1

    @property
    def image_count(self) -> int:
        return 2 + self.steps + self.gray_images

    def check(self) -> None:
        if self.period_bits > self.code_bits:
            raise PatternParamsError(
                "pattern.period",
                f"period {self.period} is wider than the projector's "
                f"{self.projector_width} columns rounded up to a power of two",
            )

    def profiles(self) -> list[Profile]:
        w = self.projector_width
        fringes = fringe_values(w, self.steps, self.period)
        bits = gray_bit_planes(w, self.code_bits, lowest=self.period_bits - 1)
        return (
            [Profile("columns", np.full(w, 255, np.uint8)), Profile("columns", np.zeros(w, np.uint8))]
            + [Profile("columns", f) for f in fringes]
            + [Profile("columns", on_off(b)) for b in bits]
        )

    def decode_files(self, paths: Sequence, width: int, height: int, params=None, threads: int = 2):
        from pipeline.patterns.phase_decode import decode_phase_files

        return decode_phase_files(self, paths, width, height, params, threads)

    def decode(self, images: np.ndarray, params=None, threads: int = 2):
        from pipeline.patterns.phase_decode import decode_phase

        return decode_phase(self, images, params, threads)


CODEC = PhaseGray
