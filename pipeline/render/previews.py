"""Every preview of a result: modes × viewpoints as pictures, and the contact sheet.

Plain function over arrays (the stage reads the files and writes the PNGs). The scene of
each mode is prepared once (Embree BVH of the mesh, the thinned wireframe mesh, the
cloud's point spacing) and drawn from every viewpoint with the same camera, so the
pictures of one viewpoint line up.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from pipeline.render.camera import VIEWPOINTS, Camera, framed_camera
from pipeline.render.params import RenderParams
from pipeline.render.points import grey_albedo, point_spacing, render_points, splat_radius
from pipeline.render.shading import to_bgr8
from pipeline.render.sheet import caption, contact_sheet
from pipeline.render.surface import DisplayMesh, render_surface
from pipeline.render.wireframe import DisplayWires, render_wireframe

_FRAMING_SAMPLE = 200_000  # points used to frame a view (every one is projected)


@dataclass
class Cloud:
    """points : (n, 3) float64, mm; normals : (n, 3) or None; grey : (n,) or None; name: what it is."""

    points: np.ndarray
    normals: np.ndarray | None = None
    grey: np.ndarray | None = None
    name: str = "cloud"


@dataclass
class Mesh:
    """vertices : (n, 3) float64, mm; faces : (m, 3) int64; normals : (n, 3) or None;
    support : (n,) distance of each vertex to the nearest sample, mm, or None."""

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None = None
    support: np.ndarray | None = None


@dataclass
class Previews:
    """pictures : (mode, view) → (H, W, 3) uint8 BGR; sheet : the contact sheet; stats for the stamp."""

    pictures: dict[tuple[str, str], np.ndarray]
    sheet: np.ndarray
    stats: dict = field(default_factory=dict)


def subsample(cloud: Cloud, max_points: int, seed: int = 0) -> Cloud:
    """At most ``max_points`` of the cloud: a fixed random subset (the same every run)."""
    n = len(cloud.points)
    if n <= max_points:
        return cloud
    keep = np.sort(np.random.default_rng(seed).choice(n, max_points, replace=False))
    return Cloud(
        cloud.points[keep],
        None if cloud.normals is None else cloud.normals[keep],
        None if cloud.grey is None else cloud.grey[keep],
        cloud.name,
    )


def framing_points(mesh: Mesh | None, cloud: Cloud | None) -> np.ndarray:
    """(k, 3) a sample of what frames every view: the mesh's vertices if drawn, else the cloud.

    The mesh is preferred: a few stray points of a cloud would otherwise shrink the object.
    """
    if mesh is not None:
        source = mesh.vertices
    elif cloud is not None:
        source = cloud.points
    else:
        raise ValueError("nothing to frame: neither a mesh nor a cloud")
    step = max(1, len(source) // _FRAMING_SAMPLE)
    return np.asarray(source[::step], dtype=np.float64)


def render_previews(
    params: RenderParams,
    mesh: Mesh | None = None,
    cloud: Cloud | None = None,
    title: str = "",
    bridged_mm: float | None = None,
) -> Previews:
    """Draw ``params.modes`` × ``params.views``; ``mesh`` is needed for wireframe and surface, ``cloud`` for points.

    bridged_mm : surface mode tints the vertices whose ``mesh.support`` exceeds it (None: no tint).
    """
    need_mesh = bool({"wireframe", "surface"} & set(params.modes))
    if need_mesh and mesh is None:
        raise ValueError("wireframe and surface modes need a mesh")
    if "points" in params.modes and cloud is None:
        raise ValueError("points mode needs a cloud")
    stats: dict = {"seconds": {}}
    notes: list[str] = []

    with _timed(stats["seconds"], "prepare"):
        bridged = None
        if bridged_mm is not None and mesh is not None and mesh.support is not None:
            bridged = mesh.support > bridged_mm
        display = (
            DisplayMesh.build(mesh.vertices, mesh.faces, mesh.normals, bridged)
            if "surface" in params.modes and mesh is not None
            else None
        )
        wires = (
            DisplayWires.build(mesh.vertices, mesh.faces, params.wireframe_max_faces)
            if "wireframe" in params.modes and mesh is not None
            else None
        )
        if cloud is not None and "points" in params.modes:
            shown = subsample(cloud, params.max_points)
            spacing = point_spacing(shown.points)
            albedo = grey_albedo(shown.grey, len(shown.points), params.grey_weight)
        frame = framing_points(mesh if need_mesh else None, cloud)

    if mesh is not None and need_mesh:
        stats["faces"] = int(len(mesh.faces))
        notes.append(f"mesh: {len(mesh.faces)} faces, {len(mesh.vertices)} vertices")
    if display is not None and bridged is not None:
        stats["bridged_share"] = round(float(bridged.mean()), 5)
        notes.append(
            f"surface: blue where the mesh is more than {bridged_mm:.2f} mm from the data "
            f"(bridged: {100 * bridged.mean():.1f} % of its vertices)"
        )
    if wires is not None:
        stats["wireframe_faces"] = int(len(wires.mesh.faces))
        if wires.thinned:
            notes.append(
                f"wireframe: thinned for display to {len(wires.mesh.faces)} of {wires.source_faces} "
                "faces (vertex clustering)"
            )
    if cloud is not None and "points" in params.modes:
        stats.update(
            points=int(len(cloud.points)), points_drawn=int(len(shown.points)), point_spacing_mm=round(spacing, 4)
        )
        drawn = (
            f"{len(shown.points)} of {len(cloud.points)}"
            if len(shown.points) < len(cloud.points)
            else f"{len(cloud.points)}"
        )
        notes.append(f"points: {drawn} {cloud.name} points, median spacing {spacing:.3f} mm")

    pictures: dict[tuple[str, str], np.ndarray] = {}
    radii = {}
    for view in params.views:
        azimuth, elevation = VIEWPOINTS[view]
        camera = framed_camera(frame, azimuth, elevation, params.width, params.height)
        for mode in params.modes:
            with _timed(stats["seconds"], mode):
                if mode == "surface":
                    assert display is not None and mesh is not None  # checked on entry: surface needs a mesh
                    rgb, _ = render_surface(display, camera)
                    text = f"surface, {view}: {len(mesh.faces)} faces"
                elif mode == "wireframe":
                    assert wires is not None  # checked on entry: wireframe needs a mesh
                    rgb, _ = render_wireframe(wires, camera)
                    shown_faces = len(wires.mesh.faces)
                    text = (
                        f"wireframe, {view}: {shown_faces} of {wires.source_faces} faces (thinned)"
                        if wires.thinned
                        else f"wireframe, {view}: {shown_faces} faces"
                    )
                else:
                    assert cloud is not None  # checked on entry: points mode needs a cloud
                    radius = params.point_radius_px or splat_radius(
                        spacing, footprint_mm(camera, shown.points), params.point_scale
                    )
                    radii[view] = radius
                    rgb, _ = render_points(shown.points, shown.normals, albedo, camera, radius, params.eye_dome)
                    text = f"points, {view}: {len(shown.points)} {cloud.name} points, discs {radius} px"
                image = to_bgr8(rgb)
                pictures[(mode, view)] = caption(image, text) if params.captions else image
    if radii:
        stats["point_radius_px"] = radii
    with _timed(stats["seconds"], "sheet"):
        sheet = contact_sheet(
            pictures, list(params.modes), list(params.views), params.tile_width, title or "p3d previews", notes
        )
    timings = stats.pop("seconds")
    stats["seconds"] = {k: round(wall, 3) for k, (wall, _) in timings.items()}
    stats["cpu_seconds"] = {k: round(cpu, 3) for k, (_, cpu) in timings.items()}
    return Previews(pictures, sheet, stats)


def footprint_mm(camera: Camera, points: np.ndarray, sample: int = 20_000) -> float:
    """Size of one pixel at the points' median depth, mm."""
    step = max(1, len(points) // sample)
    z = camera.to_camera(points[::step])[:, 2]
    z = z[z > 0]
    return float(np.median(z)) / camera.f if z.size else 0.0


@contextmanager
def _timed(totals: dict, name: str) -> Iterator[None]:
    """Add the wall-clock and CPU seconds (all threads) spent in the block to ``totals[name]``."""
    start, cpu = time.perf_counter(), time.process_time()
    try:
        yield
    finally:
        wall0, cpu0 = totals.get(name, (0.0, 0.0))
        totals[name] = (wall0 + time.perf_counter() - start, cpu0 + time.process_time() - cpu)
