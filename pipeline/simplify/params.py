"""Parameters of the simplify stage (the fused cloud to fewer, representative points)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class SimplifyParams(BaseModel):
    """Clustering method and scale; lengths in mm."""

    model_config = ConfigDict(extra="forbid")

    method: Literal["pca", "voxel"] = Field(
        "pca",
        description="pca is the 2010 device's curvature-adaptive clustering (big clusters where the "
        "surface is flat, small ones where it bends); voxel keeps one point per occupied "
        "cube of a uniform grid.",
    )
    target_ratio: float | None = Field(
        0.25,
        gt=0,
        le=1,
        description="The share of the fused points to keep; each method adjusts its scale to meet it "
        "(pca its threshold, with max_cluster set to cluster_spread / target_ratio; voxel its "
        "voxel size). Null uses threshold and max_cluster, or voxel_mm, as given.",
    )
    tolerance: float = Field(
        0.05,
        gt=0,
        lt=1,
        description="How close to the target count the result must come, as a share of it, before the "
        "scale search stops.",
    )
    threshold: float = Field(
        0.05,
        gt=0,
        le=0.34,
        description="pca with target_ratio null: the largest surface variation λmin / (λ1 + λ2 + λ3) of "
        "a cluster (0 on a plane, 1/3 at most), measured at measure_points points and scaled "
        "to the cluster's size. At the rig's resolutions even curved parts of a bust stay "
        "below 0.01 in clusters of tens of points, so the default only shrinks clusters at "
        "creases.",
    )
    max_cluster: int = Field(
        30, ge=1, le=1000, description="pca with target_ratio null: the largest cluster, in points."
    )
    cluster_spread: float = Field(
        3.0,
        ge=1,
        le=20,
        description="pca with a target ratio: the largest cluster is this many times the mean "
        "cluster size (1 / target_ratio), which leaves room for flat areas to take bigger "
        "clusters than curved ones.",
    )
    max_evaluations: int = Field(
        3,
        ge=1,
        le=30,
        description="pca with a target ratio: the most full clusterings tried while searching the "
        "threshold (the closest one is kept; each takes about a second per million points).",
    )
    measure_points: int = Field(
        48,
        ge=4,
        le=1000,
        description="pca: the neighbourhood, in points, at which the surface variation is measured; a "
        "cluster of k points is taken to vary k / measure_points times as much (the curvature "
        "part of σ grows with the area; measured on a cluster of a few points it is the "
        "noise's).",
    )
    lift: bool = Field(
        True,
        description="pca: move each cluster's centroid along its normal back onto the surface the "
        "cluster's points and normals describe (the centroid of a cluster on a bend lies "
        "inside it by the mean sagitta). False keeps the plain centroid, as voxel does.",
    )
    voxel_mm: float = Field(1.0, gt=0, description="voxel with target_ratio null: the side of the voxels in mm.")
