"""Decode stage: pattern images of a view in, line observations out.

Pure functions on arrays; the stage runner around them lives elsewhere. Entry points:

- :func:`decode_view_files` — read a view's 20 PNGs and decode them, overlapped.
- :func:`decode_view` — decode a (20, H, W) stack already in memory.
- :class:`ViewDecoder` — the incremental decoder both use.
- :class:`Observations` — the result, with ``save`` / ``load``.
"""

from pipeline.decode.graycode import decode_gray_columns, false_colour, gray_to_binary
from pipeline.decode.images import iter_view_images, read_image, read_view_stack
from pipeline.decode.lineshift import (
    PATTERN_SET,
    REJECT_REASONS,
    ViewDecoder,
    decode_view,
    decode_view_files,
    gray_column_map,
    release_workspaces,
)
from pipeline.decode.observations import Observations
from pipeline.decode.peaks import assign_columns
from pipeline.decode.params import DecodeParams
from pipeline.decode.subpixel import SubpixelMethod, subpixel_offsets, window_radius

__all__ = [
    "PATTERN_SET",
    "REJECT_REASONS",
    "DecodeParams",
    "Observations",
    "SubpixelMethod",
    "ViewDecoder",
    "assign_columns",
    "decode_gray_columns",
    "decode_view",
    "decode_view_files",
    "false_colour",
    "gray_column_map",
    "gray_to_binary",
    "iter_view_images",
    "read_image",
    "read_view_stack",
    "release_workspaces",
    "subpixel_offsets",
    "window_radius",
]
