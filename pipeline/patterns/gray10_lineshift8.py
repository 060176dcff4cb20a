"""Pattern set ``gray10-lineshift8`` (scans, 20 images): the original device's codes.

White, black, ten Gray-code bits of the column (most significant first), eight line
shifts (image ``k`` lights the columns ``c % 8 == k``). The decoder is
``pipeline.decode.lineshift`` (``docs/decode.md``): sub-pixel line centres on camera rows,
each at an integer projector column.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

from pipeline.patterns import PatternParamsError, PatternSet, Profile, gray_bit_planes, on_off

if TYPE_CHECKING:
    import numpy as np

GRAY_BITS = 10
LINE_PERIOD = 8
N_IMAGES = 2 + GRAY_BITS + LINE_PERIOD


def lit_columns(pattern: int, width: int) -> np.ndarray:
    """(width,) bool: the projector columns pattern ``pattern`` (0 … 19) lights."""
    import numpy as np  # here: a session's status builds this codec and must not import numpy

    if pattern == 0:
        return np.ones(width, bool)
    if pattern == 1:
        return np.zeros(width, bool)
    if 2 <= pattern < 2 + GRAY_BITS:
        return gray_bit_planes(width, GRAY_BITS)[pattern - 2]
    if 2 + GRAY_BITS <= pattern < N_IMAGES:
        return np.arange(width) % LINE_PERIOD == pattern - 2 - GRAY_BITS
    raise ValueError(f"pattern set gray10-lineshift8 has patterns 0…{N_IMAGES - 1}, not {pattern}")


class Gray10LineShift8(PatternSet):
    name = "gray10-lineshift8"
    kinds = ("scan",)
    observation_kind = "line"
    summary = "10 Gray bits + 8 one-pixel line shifts: a sub-pixel line centre per projector column and camera row"

    def check(self) -> None:
        if self.projector_width > 1 << GRAY_BITS:
            raise PatternParamsError(
                "projector.width",
                f"{self.projector_width} columns need more than the "
                f"{GRAY_BITS} Gray bits of {self.name} (at most {1 << GRAY_BITS})",
            )

    def profiles(self) -> list[Profile]:
        return [Profile("columns", on_off(lit_columns(k, self.projector_width))) for k in range(N_IMAGES)]

    @property
    def image_count(self) -> int:
        return N_IMAGES

    def decode_files(self, paths: Sequence, width: int, height: int, params=None, threads: int = 2):
        from pipeline.decode.lineshift import decode_view_files

        return decode_view_files(paths, width, height, params, projector_width=self.projector_width, threads=threads)

    def decode(self, images: np.ndarray, params=None, threads: int = 2):
        from pipeline.decode.lineshift import decode_view

        return decode_view(images, params, projector_width=self.projector_width, threads=threads)


CODEC = Gray10LineShift8
