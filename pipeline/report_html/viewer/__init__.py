"""The report's own WebGL viewer: ``viewer.js`` (plain JavaScript, no library) and the
geometry it draws (:mod:`.scene`)."""

from pipeline.report_html.viewer.scene import (
    MAX_FACES,
    MAX_POINTS,
    Layer,
    asset,
    cloud_layer,
    mesh_layer,
    passes_layer,
    scene_json,
    view_clouds_layer,
)

__all__ = [
    "MAX_FACES",
    "MAX_POINTS",
    "Layer",
    "asset",
    "cloud_layer",
    "mesh_layer",
    "passes_layer",
    "scene_json",
    "view_clouds_layer",
]
