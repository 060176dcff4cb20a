"""Parameters of the render stage (PNG previews of the result)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class RenderParams(BaseModel):
    """Picture size and viewpoints of the previews."""

    model_config = ConfigDict(extra="forbid")

    width: int = Field(800, ge=64, le=8192, description="Width of each preview picture in pixels.")
    height: int = Field(600, ge=64, le=8192, description="Height of each preview picture in pixels.")
