"""Parameters of the register stage (per-view clouds to camera→object poses)."""

from __future__ import annotations

import warnings
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

# PipelineConfig names its sections after the stages, and a field called "register" makes
# pydantic warn that it shadows ABCMeta.register (a class method nobody calls on a config;
# instances see the field). config.py imports this module before it defines PipelineConfig.
warnings.filterwarnings("ignore", message='Field name "register" in "PipelineConfig" shadows', category=UserWarning)


class RegisterParams(BaseModel):
    """How the views' clouds are brought into one object frame; lengths in mm, angles in degrees."""

    model_config = ConfigDict(extra="forbid")

    mode: Literal["turntable", "free"] = Field(
        "turntable",
        description="The motion model: turntable gives every view a rotation about one common axis "
        "(its angle free, the axis refinable); free gives every view a rigid pose of its "
        "own (six degrees of freedom), for objects that moved on the table.",
    )
    method: Literal["point_to_plane", "point_to_point"] = Field(
        "point_to_plane",
        description="The ICP error: point_to_plane measures each point's distance to the tangent plane "
        "of its nearest neighbour (fast and accurate on smooth surfaces); point_to_point is "
        "the 2010 device's nearest-neighbour distance with closed-form SVD pairwise steps.",
    )
    pairing: Literal["ring", "overlap"] = Field(
        "ring",
        description="Which views are registered to each other: ring pairs each view with the next in "
        "capture order and the last with the first (a turntable's circle); overlap pairs every "
        "two views that overlap at their starting poses (scans from anywhere).",
    )
    distances_mm: list[float] = Field(
        [5.0, 2.0, 1.0, 0.5],
        description="The correspondence distance schedule, coarse to fine: at each level, pairs of "
        "points farther apart than this in mm are not matched. It must end fine, since "
        "correspondences farther than about 0.5 mm bias the final answer.",
    )
    global_from_mm: float = Field(
        1.0,
        gt=0,
        description="The schedule's levels down to this distance in mm are run pairwise (each pair of "
        "neighbouring views on its own), the levels from it down by the global adjustment "
        "over all views at once.",
    )
    iterations: int = Field(
        50,
        ge=1,
        le=200,
        description="The largest number of Gauss-Newton (or SVD) steps at one level of the schedule; "
        "a level stops earlier once the poses stop changing (the turntable rig's levels "
        "converge in 2 to 4 steps; scans starting 5 degrees off may need 20 or more).",
    )
    tolerance_mm: float = Field(
        1e-3,
        gt=0,
        description="A level has converged when no point of any view moved more than this many mm "
        "(taken at 100 mm from the view's centre) in one step.",
    )
    robust: Literal["huber", "tukey", "none"] = Field(
        "huber",
        description="The robust weight of a correspondence given its residual: huber down-weights "
        "large residuals linearly, tukey discards them smoothly, none weighs all equally.",
    )
    robust_k: float = Field(
        2.0,
        gt=0,
        description="The robust weight's threshold as a multiple of the residuals' robust spread "
        "(1.4826 times their median absolute value).",
    )
    max_normal_angle_deg: float = Field(
        60.0,
        gt=0,
        le=180,
        description="A correspondence is rejected when the two points' normals differ by more than "
        "this angle in degrees (opposite sides of a thin part, or different surfaces).",
    )
    sample_points: int = Field(
        8000,
        ge=100,
        description="The number of points of each view that take part in the global adjustment "
        "(taken evenly at random; a view with fewer uses all of them).",
    )
    pair_sample_points: int = Field(
        3000,
        ge=100,
        description="The number of points of each view used by the angle search and the pairwise "
        "registration of neighbouring views.",
    )
    axis_sample_share: float = Field(
        0.25,
        ge=0,
        le=1,
        description="The share of each view's samples taken where the points fix the rotation "
        "about the turntable axis most (the largest |n · (axis × arm)|), the rest evenly "
        "at random: on a near surface of revolution an even sample holds few of them "
        "(the family's vase at 1024 x 768: worst view 0.108 degrees with 0, 0.042 with 0.25, 0.047 with "
        "0.5; on the 512 x 384 sample bust 0.5 made the fused cloud 1.3 um worse).",
    )
    min_overlap: float = Field(
        0.1,
        ge=0,
        le=1,
        description="A pair of neighbouring views is used only if at least this share of their "
        "sampled points has a correspondence after pairwise registration; a view left "
        "without any such pair is excluded and reported, never merged.",
    )
    min_points: int = Field(
        100, ge=3, description="A view whose cloud holds fewer points than this is excluded from registration."
    )
    angle_search_deg: float = Field(
        12.0,
        ge=0,
        le=180,
        description="Before ICP, the relative turntable angle of each pair of neighbouring views is "
        "searched over the reported value plus or minus this many degrees, so that a badly "
        "reported angle (off by up to about 10 degrees) is still recovered; 0 turns it off.",
    )
    angle_search_step_deg: float = Field(1.0, gt=0, description="The step in degrees of the coarse angle search.")
    angle_search_distance_mm: float = Field(
        1.0,
        gt=0,
        description="The distance scale in mm of the angle search's score: points are counted as "
        "overlapping within three times it and as fitting, with a weight falling to zero, within it.",
    )
    refine_axis: bool = Field(
        True,
        description="In turntable mode, whether the turntable axis (its direction and position) is "
        "refined together with the angles (with at least three registered views).",
    )
    seed: int = Field(0, description="The seed of the random choice of sampled points, so results are repeatable.")

    @field_validator("distances_mm")
    @classmethod
    def _schedule(cls, value: list[float]) -> list[float]:
        if not value:
            raise ValueError("the distance schedule needs at least one distance")
        if any(d <= 0 for d in value):
            raise ValueError("every distance of the schedule must be positive")
        if any(b > a for a, b in zip(value, value[1:])):
            raise ValueError("the distance schedule must run coarse to fine (non-increasing)")
        return value

    @model_validator(mode="after")
    def _check(self) -> "RegisterParams":
        if self.global_from_mm < self.distances_mm[-1]:
            raise ValueError(
                f"global_from_mm ({self.global_from_mm}) is finer than the schedule's "
                f"last distance ({self.distances_mm[-1]}): the global adjustment would not run"
            )
        return self

    @property
    def pair_distances_mm(self) -> list[float]:
        """The levels the pairwise registration runs: down to ``global_from_mm`` (at least the coarsest)."""
        return [d for d in self.distances_mm if d >= self.global_from_mm] or self.distances_mm[:1]

    @property
    def global_distances_mm(self) -> list[float]:
        """The levels the global adjustment runs (at least the finest one)."""
        return [d for d in self.distances_mm if d <= self.global_from_mm]
