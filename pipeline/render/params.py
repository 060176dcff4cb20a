"""Parameters of the render stage (PNG previews of the result)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from pipeline.render.outputs import ALL_MODES, ALL_VIEWS, Mode, View


class RenderParams(BaseModel):
    """Picture size, display modes, viewpoints and the look of each mode."""

    model_config = ConfigDict(extra="forbid")

    width: int = Field(800, ge=64, le=8192, description="Width of each preview picture in pixels.")
    height: int = Field(600, ge=64, le=8192, description="Height of each preview picture in pixels.")
    modes: list[Mode] = Field(
        default_factory=lambda: list(ALL_MODES),
        min_length=1,
        description="The display modes to draw (points, wireframe, surface); each gets one picture per "
        "viewpoint and a row of the contact sheet.",
    )
    views: list[View] = Field(
        default_factory=lambda: list(ALL_VIEWS),
        min_length=1,
        description="The viewpoints, object frame with z up: front looks from +x (the side facing the "
        "camera in view 000), left from +y, back from -x, right from -y, top from above, "
        "three-quarter from 45° between front and left, 25° up.",
    )
    cloud: Literal["fused", "simplified"] = Field(
        "fused",
        description="The cloud drawn in points mode: fused (every fused point, the densest) or simplified "
        "(the simplify stage's clusters).",
    )
    max_points: int = Field(
        2_000_000,
        ge=1000,
        description="Points mode draws at most this many points, a fixed random subset of a bigger cloud "
        "(the picture says so).",
    )
    point_scale: float = Field(
        1.5,
        gt=0,
        le=10,
        description="Points mode: the disc radius as a multiple of the cloud's typical point spacing (its "
        "median nearest-neighbour distance), so the surface looks closed at any density.",
    )
    point_radius_px: int | None = Field(
        None, ge=1, le=12, description="Points mode: a fixed disc radius in pixels instead of one from the density."
    )
    grey_weight: float = Field(
        0.3,
        ge=0,
        le=1,
        description="Points mode: how much the measured grey value tints the points (0 none, 1 black to "
        "white); the relief comes from the normals either way.",
    )
    eye_dome: float = Field(
        1.0,
        ge=0,
        le=5,
        description="Points mode: strength of eye-dome lighting, which darkens depth steps and outlines "
        "silhouettes (0 turns it off).",
    )
    bridged_spacings: float = Field(
        2.0,
        ge=0,
        description="Surface mode: mesh vertices farther from the data than this many median point "
        "spacings of the simplified cloud (the mesh's per-vertex 'support', where it has one) "
        "are tinted blue, as bridged rather than measured; 0 turns the tint off.",
    )
    wireframe_max_faces: int = Field(
        6_000,
        ge=100,
        description="Wireframe mode: a mesh with more faces is thinned for display by vertex clustering "
        "to at most this many (the picture says so), so that the lines stay apart.",
    )
    tile_width: int = Field(
        320,
        ge=64,
        le=4096,
        description="Width of one picture on the contact sheet in pixels (the sheet is modes × viewpoints).",
    )
    captions: bool = Field(True, description="Print the mode, viewpoint and counts in the corner of every picture.")

    @field_validator("modes", "views")
    @classmethod
    def _distinct(cls, value: list[str]) -> list[str]:
        if len(set(value)) != len(value):
            raise ValueError("each entry may appear only once")
        return value
