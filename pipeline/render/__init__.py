"""Offscreen previews of the result in the original's three display modes (points, wireframe, surface)."""

from pipeline.render.camera import VIEWPOINTS, Camera, framed_camera
from pipeline.render.params import ALL_MODES, ALL_VIEWS, RenderParams
from pipeline.render.previews import Cloud, Mesh, Previews, render_previews

__all__ = ["ALL_MODES", "ALL_VIEWS", "VIEWPOINTS", "Camera", "Cloud", "Mesh", "Previews", "RenderParams",
           "framed_camera", "render_previews"]
