"""Cloud stage: decoded observations of a view to its point cloud (camera frame, mm).

``triangulate`` intersects camera rays with projector column surfaces under both lens
models (from per-calibration tables; ``triangulate_exact`` is the Newton reference it
falls back on), ``working_volume_mask`` crops to a cylinder about the turntable axis,
``estimate_normals`` gives camera-facing normals from the (row, column) grid, and
``build_cloud`` chains them into a :class:`Cloud`. See ``docs/cloud.md``.
"""

from pipeline.cloud.build import Cloud, build_cloud
from pipeline.cloud.normals import GRID_NORMAL, NO_NORMAL, PCA_NORMAL, estimate_normals
from pipeline.cloud.params import CloudParams
from pipeline.cloud.triangulate import triangulate, triangulate_exact
from pipeline.cloud.volume import to_turntable_frame, working_volume_mask

__all__ = ["Cloud", "CloudParams", "GRID_NORMAL", "NO_NORMAL", "PCA_NORMAL", "build_cloud",
           "estimate_normals", "to_turntable_frame", "triangulate", "triangulate_exact",
           "working_volume_mask"]
