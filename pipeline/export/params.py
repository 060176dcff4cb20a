"""Parameters of the export stage (files for other tools in ``exports/``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from pipeline.export.outputs import ALL_FORMATS, DEFAULT_FORMATS, ExportFormat  # noqa: F401  (ALL_FORMATS: public here too)


class ExportParams(BaseModel):
    """Which formats to write, from which cloud, and how."""

    model_config = ConfigDict(extra="forbid")

    formats: list[ExportFormat] = Field(
        default_factory=lambda: list(DEFAULT_FORMATS),
        description="The formats to write to exports/ (dxf, stl, iges, obj, 3ds, xyz, ply, e57, glb, 3mf, texture); dxf "
        "and ply write both the cloud and the mesh, iges, xyz and e57 the cloud, stl, obj, 3ds, glb "
        "(glTF 2.0 binary, in metres) and 3mf the mesh; texture the textured mesh (OBJ + MTL + PNG and "
        "glb, colour sessions only: nothing for a grey one).",
    )
    cloud: Literal["simplified", "fused"] = Field(
        "simplified",
        description="Which cloud the point formats carry: simplified (the cloud the mesh was built "
        "from) or fused (every fused point, about four times as many).",
    )
    mesh: Literal["watertight", "trimmed"] = Field(
        "watertight",
        description="Which mesh the mesh formats carry: watertight (work/mesh/mesh.ply) or trimmed "
        "(work/mesh/trimmed.ply, without the faces far from any sample; poisson only).",
    )
    stl_ascii: bool = Field(False, description="Write ASCII STL instead of binary (about four times bigger).")
    texture_max_size: int = Field(
        4096,
        ge=64,
        le=16384,
        description="The textured mesh's texture: its largest side in texels. The texel is the camera "
        "pixel's footprint on the surface (docs/colour.md) unless the texture would be larger; then it "
        "is coarser, and the export's stamp says by how much (texels_per_camera_pixel below 1).",
    )
    texture_texels_per_pixel: float = Field(
        1.0,
        gt=0,
        le=4,
        description="Texels per camera pixel along each direction on the surface (1: the texel is the "
        "camera pixel's footprint; 2: half of it, four times the texels).",
    )
