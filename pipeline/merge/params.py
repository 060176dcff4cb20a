"""Parameters of the pass alignment of a merge (``p3d merge``): the ``align`` section.

Every distance is a multiple of something measured on the passes themselves (the voxel that
thins a pass to ``coarse_points``, the point spacing, the registration residual), never a length
in mm: the same settings hold for a small part at high resolution and a large one at low.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class AlignParams(BaseModel):
    """Coarse (FPFH + RANSAC), pass-level and joint refinement of the passes of a merge."""

    model_config = ConfigDict(extra="forbid")

    coarse_points: int = Field(
        3000,
        ge=200,
        le=50000,
        description="Each pass is thinned to about this many points (one per voxel) for the feature "
        "descriptors and RANSAC; the voxel's edge sets the coarse step's length scale.",
    )
    feature_radius_voxels: float = Field(
        5.0, gt=1.0, le=20.0, description="Radius of the FPFH neighbourhood, in voxels of the thinned cloud."
    )
    inlier_voxels: float = Field(
        1.5,
        gt=0.1,
        le=10.0,
        description="A RANSAC pair is an inlier when the motion brings its two points within this many voxels.",
    )
    ransac_iterations: int = Field(
        30000,
        ge=100,
        le=1_000_000,
        description="The most triangles of feature matches RANSAC draws; it stops earlier once the chance of "
        "never having drawn three inliers, at the best inlier share found, is below 1e-5.",
    )
    candidates: int = Field(
        6,
        ge=1,
        le=50,
        description="The best distinct RANSAC motions refined by ICP; the one with the largest overlap wins "
        "(a near-symmetric object can fool the pair count, not the overlap after ICP).",
    )
    fine_points: int = Field(
        60000, ge=1000, description="Points of each pass (taken evenly) in the pass-level point-to-plane refinement."
    )
    noise_multiple: float = Field(
        4.0,
        gt=1.0,
        le=20.0,
        description="The finest correspondence distance is this many times the passes' registration "
        "residual (their noise), and at least two point spacings.",
    )
    min_overlap: float = Field(
        0.25,
        ge=0.0,
        le=1.0,
        description="A pass is merged only if at least this share of its points has a correspondence on the "
        "passes already merged at the finest distance after refinement; otherwise it is left out "
        "with the reason, never forced.",
    )
    joint: bool = Field(
        True,
        description="After the passes are placed as rigid bodies, refine every view of every pass together "
        "(one pose graph over the pairs within and across passes, the first pass's first view fixed).",
    )
    joint_sample_points: int = Field(6000, ge=100, description="Points of each view in the joint refinement.")
    seed: int = Field(0, description="Seed of RANSAC and of the sampled points, so a merge is repeatable.")
