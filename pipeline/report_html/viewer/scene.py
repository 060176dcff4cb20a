"""Geometry for the page's viewer: decimated for display, quantised, base64-packed.

Positions are quantised to unsigned 16-bit integers over each layer's bounding box
(``x = origin + q * scale``): 3 µm steps over a 200 mm object, far below what a screen
shows, at a quarter of the float64 size. Indices are little-endian uint32, grey values
uint8, signed errors int8 in steps of ``error_step_um``. Every count the page states
(shown, total) comes from here.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.fuse.fusion import median_spacing
from pipeline.mesh.display import decimate_for_display

#: Default display limits: enough for a smooth picture, small enough for the 30 MB page.
MAX_POINTS = 600_000
MAX_FACES = 600_000


@dataclass
class Layer:
    """One thing the viewer can draw.

    kind : "points" or "mesh". positions : (n, 3) float64 mm, object frame (display subset).
    grey : (n,) uint8 or None. faces : (m, 3) int64 or None (mesh).
    ranges : for a points layer of several views, (view, first, count) in ``positions``.
    error_mm : (n,) float64 signed distance to the truth, or None.
    rgb : (n, 3) uint8 sRGB colour (a colour session's measured albedo), or None.
    range_passes : for a merge's layer of several passes, the pass (0, 1, …) of each range;
        pass_names : the passes' names in that order (both empty for a session).
    total / shown : points (or faces, for a mesh) in the source and on screen.
    """

    name: str
    label: str
    kind: str
    positions: np.ndarray
    total: int
    shown: int
    grey: np.ndarray | None = None
    faces: np.ndarray | None = None
    ranges: list[tuple[int, int, int]] = field(default_factory=list)
    error_mm: np.ndarray | None = None
    spacing_mm: float = 0.5
    rgb: np.ndarray | None = None
    range_passes: list[int] = field(default_factory=list)
    pass_names: list[str] = field(default_factory=list)

    @property
    def decimated(self) -> bool:
        return self.shown < self.total


def subsample(n: int, keep: int, seed: int = 0) -> np.ndarray:
    """Indices of ``min(keep, n)`` of ``n`` items chosen at random, in random order. Any prefix is
    then itself a uniform sample: the viewer draws a prefix of each cloud while the user turns it
    (in file order, a prefix would be one band of the object)."""
    rng = np.random.default_rng(seed)
    return rng.permutation(n) if keep >= n else rng.choice(n, size=keep, replace=False)


def grey_u8(grey: np.ndarray | None, n: int) -> np.ndarray:
    """Grey values scaled to 0 … 255 by their 1st-99th percentile (the white image's levels vary)."""
    if grey is None or len(grey) != n or n == 0:
        return np.full(n, 200, np.uint8)
    g = np.asarray(grey, dtype=np.float64)
    lo, hi = np.percentile(g, [1, 99])
    return np.clip(40 + 215 * (g - lo) / max(hi - lo, 1e-9), 0, 255).astype(np.uint8)


def rgb_of(cloud: dict[str, np.ndarray]) -> np.ndarray | None:
    """(n, 3) uint8 sRGB of a read PLY with ``red, green, blue`` (a colour session's), or None."""
    if not {"red", "green", "blue"} <= cloud.keys():
        return None
    return np.column_stack([cloud["red"], cloud["green"], cloud["blue"]]).astype(np.uint8)


def point_spacing(points: np.ndarray, samples: int = 2000) -> float:
    """Median nearest-neighbour distance of ``points`` (n, 3) mm, from a sample; sizes the splats."""
    if len(points) < 2:
        return 0.5
    return median_spacing(points, samples=samples, seed=1)


def view_clouds_layer(
    clouds: dict[int, dict[str, np.ndarray]], matrices: dict[int, np.ndarray], max_points: int = MAX_POINTS
) -> Layer:
    """The registered per-view clouds in the object frame, one range per view.

    clouds : view → read_ply dict (points (n, 3) camera frame, mm; grey). matrices : view →
    (4, 4) camera → object. Each view keeps the same share of its points.
    """
    total = sum(len(c["points"]) for v, c in clouds.items() if v in matrices)
    share = min(1.0, max_points / max(total, 1))
    parts, greys, ranges, first = [], [], [], 0
    rgbs: list[np.ndarray] = []
    every_rgb = True  # the layer has colour only if every view has
    for v in sorted(clouds):
        if v not in matrices:
            continue
        p = clouds[v]["points"]
        idx = subsample(len(p), int(round(len(p) * share)), seed=v)
        T = matrices[v]
        parts.append(p[idx] @ T[:3, :3].T + T[:3, 3])
        greys.append(grey_u8(clouds[v].get("grey"), len(p))[idx])
        rgb = rgb_of(clouds[v])
        if rgb is None:
            every_rgb = False
        else:
            rgbs.append(rgb[idx])
        ranges.append((v, first, len(idx)))
        first += len(idx)
    positions = np.concatenate(parts) if parts else np.zeros((0, 3))
    return Layer(
        name="views",
        label="registered views",
        kind="points",
        positions=positions,
        total=total,
        shown=len(positions),
        grey=np.concatenate(greys) if greys else np.zeros(0, np.uint8),
        ranges=ranges,
        spacing_mm=point_spacing(positions),
        rgb=np.concatenate(rgbs) if rgbs and every_rgb else None,
    )


def passes_layer(
    clouds: list[tuple[int, int, dict[str, np.ndarray], np.ndarray]], names: list[str], max_points: int = MAX_POINTS
) -> Layer:
    """A merge's views of every pass placed in the merged frame, one range per (pass, view).

    clouds : [(pass index, view index, read_ply dict (points (n, 3) camera frame, mm; grey),
    (4, 4) camera → merged frame)], in pass order. names : the passes' names. Each view keeps the
    same share of its points, so the viewer's "Per pass" colours show each pass's part of the whole.
    """
    total = sum(len(c["points"]) for _, _, c, _ in clouds)
    share = min(1.0, max_points / max(total, 1))
    parts, greys, ranges, owners, first = [], [], [], [], 0
    for k, v, cloud, T in clouds:
        p = cloud["points"]
        idx = subsample(len(p), int(round(len(p) * share)), seed=1000 * k + v)
        parts.append(p[idx] @ T[:3, :3].T + T[:3, 3])
        greys.append(grey_u8(cloud.get("grey"), len(p))[idx])
        ranges.append((v, first, len(idx)))
        owners.append(k)
        first += len(idx)
    positions = np.concatenate(parts) if parts else np.zeros((0, 3))
    return Layer(
        name="passes",
        label="every pass's views",
        kind="points",
        positions=positions,
        total=total,
        shown=len(positions),
        grey=np.concatenate(greys) if greys else np.zeros(0, np.uint8),
        ranges=ranges,
        spacing_mm=point_spacing(positions),
        range_passes=owners,
        pass_names=list(names),
    )


def cloud_layer(
    name: str,
    label: str,
    cloud: dict[str, np.ndarray],
    max_points: int = MAX_POINTS,
    error_mm: np.ndarray | None = None,
) -> Layer:
    """A cloud already in the object frame (fused, simplified), decimated to ``max_points``."""
    p = cloud["points"]
    idx = subsample(len(p), max_points, seed=7)
    positions = p[idx]
    return Layer(
        name=name,
        label=label,
        kind="points",
        positions=positions,
        total=len(p),
        shown=len(idx),
        grey=grey_u8(cloud.get("grey"), len(p))[idx],
        error_mm=None if error_mm is None else np.asarray(error_mm)[idx],
        spacing_mm=point_spacing(positions),
        rgb=None if (rgb := rgb_of(cloud)) is None else rgb[idx],
    )


def mesh_layer(
    vertices: np.ndarray,
    faces: np.ndarray,
    max_faces: int = MAX_FACES,
    error_mm: np.ndarray | None = None,
    rgb: np.ndarray | None = None,
) -> Layer:
    """A triangle mesh (object frame, mm), vertex-clustered to about ``max_faces`` when larger.
    rgb : (v, 3) uint8 vertex colours or None (kept only when the mesh is shown whole)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    total = len(faces)
    if total > max_faces:
        vertices, faces = decimate_for_display(vertices, faces, max_faces)
        error_mm = rgb = None  # errors and colours belong to the original vertices
    return Layer(
        name="mesh",
        label="mesh",
        kind="mesh",
        positions=vertices,
        total=total,
        shown=len(faces),
        faces=faces,
        error_mm=error_mm,
        spacing_mm=point_spacing(vertices),
        rgb=rgb,
    )


def b64(array: np.ndarray, dtype: str) -> str:
    """Base64 of ``array`` as little-endian ``dtype`` (``<u2``, ``<u4``, ``u1``, ``i1``)."""
    return base64.b64encode(np.ascontiguousarray(array, dtype=np.dtype(dtype)).tobytes()).decode("ascii")


def quantise(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n, 3) mm → uint16 codes, origin (3,) and step (3,) so that x ≈ origin + code * step."""
    if len(positions) == 0:
        return np.zeros((0, 3), np.uint16), np.zeros(3), np.ones(3)
    lo, hi = positions.min(axis=0), positions.max(axis=0)
    step = np.maximum(hi - lo, 1e-6) / 65535.0
    return np.rint((positions - lo) / step).astype(np.uint16), lo, step


def error_codes(error_mm: np.ndarray, limit_um: float) -> np.ndarray:
    """Signed errors as int8, ±127 at ±``limit_um`` (clipped beyond)."""
    return np.clip(np.rint(np.asarray(error_mm) * 1e3 / limit_um * 127), -127, 127).astype(np.int8)


def layer_json(layer: Layer, error_limit_um: float | None = None) -> dict:
    """The layer as the viewer's JSON: base64 arrays plus the numbers to decode and label them."""
    codes, origin, step = quantise(layer.positions)
    out = {
        "name": layer.name,
        "label": layer.label,
        "kind": layer.kind,
        "count": int(len(layer.positions)),
        "total": int(layer.total),
        "shown": int(layer.shown),
        "origin": origin.tolist(),
        "step": step.tolist(),
        "spacing": float(layer.spacing_mm),
        "positions": b64(codes, "<u2"),
    }
    if layer.grey is not None:
        out["grey"] = b64(layer.grey, "u1")
    if layer.rgb is not None:
        out["rgb"] = b64(layer.rgb, "u1")
    if layer.faces is not None:
        out["faces"] = b64(layer.faces, "<u4")
        out["faceCount"] = int(len(layer.faces))
    if layer.ranges:
        out["ranges"] = [{"view": int(v), "first": int(f), "count": int(c)} for v, f, c in layer.ranges]
        if layer.range_passes:
            for r, k in zip(out["ranges"], layer.range_passes):
                r["pass"] = int(k)
            out["passes"] = list(layer.pass_names)
    if layer.error_mm is not None and error_limit_um:
        out["error"] = b64(error_codes(layer.error_mm, error_limit_um), "i1")
        out["errorLimitUm"] = float(error_limit_um)
    return out


def scene_json(layers: list[Layer], error_limit_um: float | None = None) -> dict:
    """Every layer, and the bounding sphere the camera starts from (object frame, mm)."""
    pts = [layer.positions for layer in layers if len(layer.positions)]
    if pts:
        allp = np.concatenate(pts)
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        centre, radius = (lo + hi) / 2, float(np.linalg.norm(hi - lo) / 2)
    else:
        centre, radius = np.zeros(3), 100.0
    return {
        "format": "p3d-report-scene/1",
        "units": "mm",
        "centre": centre.tolist(),
        "radius": max(radius, 1e-3),
        "layers": [layer_json(layer, error_limit_um) for layer in layers],
    }


def asset(name: str) -> str:
    """Text of a file shipped beside this module (the viewer's script and style)."""
    return (Path(__file__).parent / name).read_text(encoding="utf-8")
