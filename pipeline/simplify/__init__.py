"""Simplify stage: the fused cloud to fewer points, each the centroid of a cluster (object frame, mm).

``simplify_cloud`` runs either method: ``PcaClustering`` (the 2010 device's clusters, sized
by the surface variation of their neighbourhood: big where the surface is flat, small
where it bends) or ``voxel_labels`` (a uniform grid), each meeting a target point count by
searching its scale (``pca_for_target``, ``voxel_size_for``); ``summarise`` turns clusters
into points with PCA normals; ``curved_regions`` and ``detail_report`` measure a result
against a true surface. See ``docs/fuse-and-simplify.md``. The stage itself is
``pipeline.simplify.stage``.
"""

# The names below load on first use (pipeline.lazy): importing the package, or its light
# params module, must not pull in the numerics.

from __future__ import annotations

from typing import Any

from pipeline.lazy import lazy_attribute

#: Public name → the module that defines it.
_EXPORTS = {
    "Simplified": "clusters",
    "summarise": "clusters",
    "CurvedRegions": "measure",
    "curved_regions": "measure",
    "detail_report": "measure",
    "SimplifyParams": "params",
    "PcaClustering": "pca",
    "PcaStats": "pca",
    "smallest_eigenvalue_share": "pca",
    "SimplifyResult": "simplify",
    "simplify_cloud": "simplify",
    "PcaSearch": "target",
    "pca_for_target": "target",
    "voxel_count": "voxel",
    "voxel_labels": "voxel",
    "voxel_size_for": "voxel",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    return lazy_attribute(__name__, _EXPORTS, name)
