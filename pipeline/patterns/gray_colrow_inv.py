"""Pattern set ``gray-colrow-inv`` (calibration or scans, 2 + 2·Bc + 2·Br images).

White, black, the column Gray code (``Bc = ceil(log2(projector width))`` bits, most
significant first), the same inverted, the row Gray code (``Br`` bits), the same inverted.

For scans (:mod:`pipeline.patterns.colrow_edges`) the observations are stripe edges: along
a camera row, where a column bit's image crosses its inverse between two pixels the
projector's edge between columns ``c - 1`` and ``c`` (at ``u = c - 0.5``) lies, found to
a fraction of a pixel by interpolating the zero crossing of ``pattern − inverse``. The
columns give the triangulation; the row code rejects pixels that see a projector row
other than the one the geometry allows (``docs/pattern-sets.md``). Calibration decodes
the same images with ``pipeline.calibrate.colrow``.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from pipeline.patterns import PatternSet, Profile, bits_for, gray_bit_planes, on_off


class GrayColRowInv(PatternSet):
    name = "gray-colrow-inv"
    kinds = ("calibration", "scan")
    observation_kind = "line"
    summary = (
        "column and row Gray codes with their inverses: a sub-pixel stripe edge wherever a column bit "
        "crosses its inverse"
    )

    @property
    def column_bits(self) -> int:
        return bits_for(self.projector_width)

    @property
    def row_bits(self) -> int:
        return bits_for(self.projector_height)

    @property
    def image_count(self) -> int:
        return 2 + 2 * self.column_bits + 2 * self.row_bits

    def profiles(self) -> list[Profile]:
        w, h = self.projector_width, self.projector_height
        cols = [on_off(b) for b in gray_bit_planes(w, self.column_bits)]
        rows = [on_off(b) for b in gray_bit_planes(h, self.row_bits)]
        return (
            [Profile("columns", np.full(w, 255, np.uint8)), Profile("columns", np.zeros(w, np.uint8))]
            + [Profile("columns", c) for c in cols]
            + [Profile("columns", 255 - c) for c in cols]
            + [Profile("rows", r) for r in rows]
            + [Profile("rows", 255 - r) for r in rows]
        )

    def decode_files(self, paths: Sequence, width: int, height: int, params=None, threads: int = 2):
        from pipeline.decode.images import read_view_stack
        from pipeline.decode.params import DecodeParams

        params = params or DecodeParams()
        return self.decode(read_view_stack(paths, width, height, params.channel, threads), params, threads)

    def decode(self, images: np.ndarray, params=None, threads: int = 2):
        from pipeline.patterns.colrow_edges import decode_colrow_edges

        return decode_colrow_edges(images, self, params)


CODEC = GrayColRowInv
