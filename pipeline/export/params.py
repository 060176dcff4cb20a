"""Parameters of the export stage (files for other tools in ``exports/``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

ExportFormat = Literal["dxf", "stl", "iges", "obj", "3ds", "xyz", "ply"]
ALL_FORMATS: tuple[str, ...] = ("dxf", "stl", "iges", "obj", "3ds", "xyz", "ply")


class ExportParams(BaseModel):
    """Which formats to write, and how."""

    model_config = ConfigDict(extra="forbid")

    formats: list[ExportFormat] = Field(
        default_factory=lambda: list(ALL_FORMATS),
        description="The formats to write to exports/ (dxf, stl, iges, obj, 3ds, xyz, ply).")
