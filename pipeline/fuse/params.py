"""Parameters of the fuse stage (registered per-view clouds to one fused cloud)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class FuseParams(BaseModel):
    """Overlap detection and centre-of-gravity fusion settings; lengths in mm."""

    model_config = ConfigDict(extra="forbid")

    max_gap_mm: float = Field(
        1.0,
        gt=0,
        description="A point of the view being fused and its nearest neighbour in the cloud fused so "
        "far are the same surface (an overlapping pair) only if they lie less than this "
        "apart along the normal, in mm: it must cover the registration residual and one "
        "view's gross errors, and stay below the thickness of the thinnest part.",
    )
    max_normal_angle_deg: float = Field(
        60.0,
        gt=0,
        le=90,
        description="The two points of a pair must have normals within this angle in degrees, so "
        "the two sides of a thin part (an ear, a nose tip) are never fused together.",
    )
    radius_mm: float | None = Field(
        None,
        gt=0,
        description="Radius in mm of the neighbourhood averaged into each fused point, which also "
        "bounds the sideways offset of a pair; null takes radius_spacings times the median "
        "point spacing of the first view, which suits any camera resolution.",
    )
    radius_spacings: float = Field(
        2.5,
        gt=0,
        le=10,
        description="The neighbourhood radius in units of the median point spacing when radius_mm is null.",
    )
    weighting: Literal["incidence", "uniform"] = Field(
        "incidence",
        description="A point's confidence: incidence is the cosine of the angle between its normal "
        "and the direction to its camera (head-on views count more); uniform gives every "
        "measured point the same weight.",
    )
    min_weight: float = Field(
        0.05,
        gt=0,
        le=1,
        description="Floor of the incidence confidence, so points seen at grazing angles still count a little.",
    )
    outlier_sigmas: float = Field(
        3.0,
        gt=0,
        description="A neighbour whose offset along the fused normal lies more than this many noise "
        "standard deviations (estimated from the pairs' gaps) from the weighted median is "
        "left out of the fused point.",
    )
    clean_sigmas: float = Field(
        3.0,
        gt=0,
        description="The consensus cleaning drops an unfused point lying more than this many noise "
        "standard deviations from the plane of the fused points around it.",
    )
    absorb: bool = Field(
        False,
        description="Whether the points of either cloud that found no partner but lie within the "
        "radius of a kernel, on its side, are fused too, each in a neighbourhood of its own "
        "(otherwise they stay as one view's raw points among the fused ones); about 1 s "
        "more at full resolution.",
    )
    clean: bool = Field(
        True,
        description="Whether unfused points that contradict the fused surface beside them (a view's "
        "gross errors that found no partner) are dropped after the last view.",
    )
