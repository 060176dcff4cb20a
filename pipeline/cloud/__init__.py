"""Cloud stage: decoded observations of a view to its point cloud (camera frame, mm).

``triangulate`` intersects camera rays with projector column surfaces under both lens
models (from per-calibration tables; ``triangulate_exact`` is the Newton reference it
falls back on), ``working_volume_mask`` crops to a cylinder about the turntable axis,
``estimate_normals`` gives camera-facing normals from the (row, column) grid, and
``build_cloud`` chains them into a :class:`Cloud`. See ``docs/cloud.md``.
"""

# The names below load on first use (pipeline.lazy): importing the package, or its light
# params module, must not pull in the numerics.

from __future__ import annotations

from typing import Any

from pipeline.lazy import lazy_attribute

#: Public name → the module that defines it.
_EXPORTS = {
    "Cloud": "build",
    "build_cloud": "build",
    "GRID_NORMAL": "normals",
    "NO_NORMAL": "normals",
    "PCA_NORMAL": "normals",
    "estimate_normals": "normals",
    "CloudParams": "params",
    # Not "triangulate": it is also the submodule's name, which an import of the submodule
    # binds on the package; import the function from pipeline.cloud.triangulate.
    "triangulate_exact": "triangulate",
    "to_turntable_frame": "volume",
    "working_volume_mask": "volume",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    return lazy_attribute(__name__, _EXPORTS, name)
