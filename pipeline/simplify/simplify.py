"""One entry point for both methods: a cloud and the parameters → the simplified cloud."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from pipeline.simplify.clusters import Simplified, summarise
from pipeline.simplify.params import SimplifyParams
from pipeline.simplify.pca import PcaClustering
from pipeline.simplify.target import pca_for_target
from pipeline.simplify.voxel import voxel_labels, voxel_size_for


@dataclass
class SimplifyResult:
    cloud: Simplified
    stats: dict = field(default_factory=dict)


def simplify_cloud(
    points: np.ndarray,
    normals: np.ndarray,
    grey: np.ndarray | None,
    params: SimplifyParams,
    target: int | None = None,
    colour: np.ndarray | None = None,
) -> SimplifyResult:
    """Cluster the cloud by ``params.method`` and replace each cluster by one point.

    points, normals : (n, 3); grey : (n,) or None; colour : (n, 4) premultiplied or None. ``target`` (a point count) overrides
    ``params.target_ratio`` (used to compare methods at one count).
    """
    n = len(points)
    if target is None and params.target_ratio is not None:
        target = max(1, int(round(params.target_ratio * n)))
    started = time.perf_counter()
    stats: dict = {"method": params.method, "points_in": int(n)}
    if params.method == "voxel":
        size = params.voxel_mm
        if target is not None:
            size, _ = voxel_size_for(points, target, tolerance=min(params.tolerance, 0.01))
        labels = voxel_labels(points, size)
        stats["voxel_mm"] = round(float(size), 6)
    else:
        if target is not None:
            found = pca_for_target(
                points,
                target,
                params.cluster_spread,
                params.tolerance,
                params.max_evaluations,
                measure_points=params.measure_points,
            )
            labels, pstats = found.labels, found.stats
            stats.update(
                threshold=float(f"{found.threshold:.4g}"), max_cluster=found.k_max, evaluations=found.evaluations
            )
        else:
            clustering = PcaClustering(points, params.max_cluster, measure_points=params.measure_points)
            labels, pstats = clustering.labels(params.threshold)
            stats.update(threshold=params.threshold, max_cluster=params.max_cluster, evaluations=1)
        stats.update(rounds=pstats.rounds, leftovers=pstats.leftovers, singles=pstats.singles, lifted=params.lift)
    clustered = time.perf_counter()
    cloud = summarise(points, normals, grey, labels, lift=params.method == "pca" and params.lift, colour=colour)
    stats.update(
        points=int(len(cloud)),
        ratio=round(len(cloud) / max(n, 1), 5),
        target=target,
        largest_cluster=int(cloud.size.max()) if len(cloud) else 0,
        seconds={"cluster": round(clustered - started, 3), "summarise": round(time.perf_counter() - clustered, 3)},
    )
    return SimplifyResult(cloud, stats)
