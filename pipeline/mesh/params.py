"""Parameters of the mesh stage (the simplified cloud to a surface)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class MeshParams(BaseModel):
    """Which surface reconstruction, and its scale; lengths in mm, spacings in units of the
    cloud's median nearest-neighbour distance."""

    model_config = ConfigDict(extra="forbid")

    method: Literal["poisson", "crust", "cocone", "ball_pivoting"] = Field(
        "poisson",
        description="poisson: screened Poisson (watertight, trimmed where it strays from the data); "
        "crust / cocone: the 2010 device's 3-D Delaunay surface over qhull; ball_pivoting: "
        "pymeshlab's ball pivoting.",
    )
    depth: int = Field(
        8,
        ge=5,
        le=12,
        description="poisson: depth of the octree; the finest cell is the bounding cube / 2^depth "
        "(0.33 mm at 8 for the 150 mm bust); each step up costs about 3x the time and "
        "memory.",
    )
    samples_per_node: float = Field(
        1.5,
        gt=0,
        le=50,
        description="poisson: the fewest samples an octree node holds; more smooths noisy clouds, "
        "fewer follows them closer.",
    )
    point_weight: float = Field(
        4.0,
        ge=0,
        le=100,
        description="poisson: the screening weight pulling the surface through the samples (0 is unscreened Poisson).",
    )
    trim_spacings: float = Field(
        3.0,
        gt=0,
        le=100,
        description="poisson: trimmed.ply drops every face with a vertex farther than this many sample "
        "spacings from the nearest sample (mesh.ply keeps them, watertight, with that "
        "distance as the per-vertex 'support').",
    )
    cocone_angle_deg: float = Field(
        22.5,
        gt=0,
        lt=90,
        description="cocone: half-width of the cocone, the band around a sample's tangent plane "
        "that the dual Voronoi edge of a kept triangle must cross at each of its corners.",
    )
    normal_filter_deg: float = Field(
        90.0,
        gt=0,
        le=90,
        description="crust / cocone: a triangle is dropped when its normal is farther than this from "
        "the cloud's normal at any of its corners; 90 keeps all (on the scanner's clouds a "
        "60 degree filter left 11 % of the samples out of the mesh).",
    )
    max_circumradius_spacings: float = Field(
        3.0,
        gt=0,
        le=1000,
        description="crust / cocone: a triangle whose circumcircle is wider than this many sample "
        "spacings is dropped (the long triangles across open borders and gaps that the "
        "Voronoi tests let through).",
    )
    ball_radii: list[float] = Field(
        [1.5, 3.0],
        min_length=1,
        max_length=8,
        description="ball_pivoting: the ball radii in sample spacings, smallest first; each pass adds "
        "faces where the previous left holes.",
    )
    remove_pieces_mm: float = Field(
        0.0,
        ge=0,
        description="Finishing: remove every connected piece whose bounding-box diagonal is under this "
        "many mm (floating islands of noise); 0 keeps all.",
    )
    fill_holes_mm: float = Field(
        0.0,
        ge=0,
        description="Finishing: fill every hole up to about this diameter in mm (a boundary loop of up to "
        "pi times it), with new faces the size of the mesh's edges; 0 fills none.",
    )
    taubin_steps: int = Field(
        0,
        ge=0,
        le=200,
        description="Finishing: Taubin smoothing steps (each a shrink by taubin_lambda and an inflate by "
        "taubin_mu, so the surface does not shrink); 0 smooths nothing.",
    )
    taubin_lambda: float = Field(0.5, gt=0, lt=1, description="Finishing: Taubin smoothing's shrink factor.")
    taubin_mu: float = Field(
        -0.53,
        gt=-1,
        lt=0,
        description="Finishing: Taubin smoothing's inflate factor "
        "(negative, a little larger in magnitude than taubin_lambda).",
    )
    target_faces: int = Field(
        0,
        ge=0,
        description="Finishing: decimate each surface to about this many faces by quadric edge collapse "
        "(boundaries and topology kept); 0 keeps every face.",
    )
    threads: int = Field(
        1,
        ge=1,
        le=64,
        json_schema_extra={"affects_result": False},
        description="poisson: worker threads of the reconstruction (its OpenMP threads spin while "
        "waiting, so more threads than free cores is many times slower).",
    )
    self_intersections: bool = Field(
        True,
        json_schema_extra={"affects_result": False},
        description="Count self-intersecting faces for the stamp's metrics (seconds on a million faces; "
        "the mesh is the same either way).",
    )
