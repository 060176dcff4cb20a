"""Offscreen previews of the result in the original's three display modes (points, wireframe, surface)."""

# The names below load on first use (pipeline.lazy): importing the package, or its light
# params module, must not pull in the numerics.

from __future__ import annotations

from typing import Any

from pipeline.lazy import lazy_attribute

#: Public name → the module that defines it.
_EXPORTS = {
    "Camera": "camera",
    "VIEWPOINTS": "camera",
    "framed_camera": "camera",
    "ALL_MODES": "outputs",
    "ALL_VIEWS": "outputs",
    "RenderParams": "params",
    "Cloud": "previews",
    "Mesh": "previews",
    "Previews": "previews",
    "render_previews": "previews",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    return lazy_attribute(__name__, _EXPORTS, name)
