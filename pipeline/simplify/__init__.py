"""Simplify stage: the fused cloud to fewer points, each the centroid of a cluster (object frame, mm).

``simplify_cloud`` runs either method: ``PcaClustering`` (the 2010 device's clusters, sized
by the surface variation of their neighbourhood: big where the surface is flat, small
where it bends) or ``voxel_labels`` (a uniform grid), each meeting a target point count by
searching its scale (``pca_for_target``, ``voxel_size_for``); ``summarise`` turns clusters
into points with PCA normals; ``curved_regions`` and ``detail_report`` measure a result
against a true surface. See ``docs/fuse-and-simplify.md``. The stage itself is
``pipeline.simplify.stage``.
"""

from pipeline.simplify.clusters import Simplified, summarise
from pipeline.simplify.measure import CurvedRegions, curved_regions, detail_report
from pipeline.simplify.params import SimplifyParams
from pipeline.simplify.pca import PcaClustering, PcaStats, smallest_eigenvalue_share
from pipeline.simplify.simplify import SimplifyResult, simplify_cloud
from pipeline.simplify.target import PcaSearch, pca_for_target
from pipeline.simplify.voxel import voxel_count, voxel_labels, voxel_size_for

__all__ = ["CurvedRegions", "PcaClustering", "PcaSearch", "PcaStats", "Simplified", "SimplifyParams",
           "SimplifyResult", "curved_regions", "detail_report", "pca_for_target", "simplify_cloud",
           "smallest_eigenvalue_share", "summarise", "voxel_count", "voxel_labels", "voxel_size_for"]
