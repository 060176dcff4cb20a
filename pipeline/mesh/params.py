"""Parameters of the mesh stage (the simplified cloud to a surface)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class MeshParams(BaseModel):
    """Which surface reconstruction, and its scale; lengths in mm."""

    model_config = ConfigDict(extra="forbid")

    method: Literal["poisson", "crust", "cocone", "ball_pivoting"] = Field(
        "poisson",
        description="poisson: screened Poisson (watertight, trimmed where it strays from the data); "
                    "crust / cocone: the 2010 device's 3-D Delaunay surface over qhull; ball_pivoting: "
                    "pymeshlab's ball pivoting.")
