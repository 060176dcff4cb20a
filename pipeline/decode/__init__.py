"""Decode stage: pattern images of a view in, line observations out.

Pure functions on arrays; the stage runner around them lives elsewhere. Entry points:

- :func:`decode_view_files` — read a view's 20 PNGs and decode them, overlapped.
- :func:`decode_view` — decode a (20, H, W) stack already in memory.
- :class:`ViewDecoder` — the incremental decoder both use.
- :class:`Observations` — the result, with ``save`` / ``load``.
"""

# The names below load on first use (pipeline.lazy): importing the package, or its light
# params module, must not pull in the numerics.

from __future__ import annotations

from typing import Any

from pipeline.lazy import lazy_attribute

#: Public name → the module that defines it.
_EXPORTS = {
    "decode_gray_columns": "graycode",
    "false_colour": "graycode",
    "gray_to_binary": "graycode",
    "iter_view_images": "images",
    "read_image": "images",
    "read_view_stack": "images",
    "PATTERN_SET": "lineshift",
    "REJECT_REASONS": "lineshift",
    "ViewDecoder": "lineshift",
    "decode_view": "lineshift",
    "decode_view_files": "lineshift",
    "gray_column_map": "lineshift",
    "release_workspaces": "lineshift",
    "Observations": "observations",
    "DecodeParams": "params",
    "assign_columns": "peaks",
    "SubpixelMethod": "subpixel",
    "subpixel_offsets": "subpixel",
    "window_radius": "subpixel",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    return lazy_attribute(__name__, _EXPORTS, name)
