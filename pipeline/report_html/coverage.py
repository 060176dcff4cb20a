"""How much of a merged model each pass measured: the coverage before (one pass alone) and after merging.

No truth is needed: the merged model's surface (the watertight mesh's triangles, area-weighted, or
the fused cloud's points when there is no mesh) is sampled, and a sample counts as measured by a
pass when one of that pass's points (in the merged frame) lies within ``radius_mm`` of it. The
radius is a few point spacings of the data (3 × the fused cloud's spacing, the mesh stage's own
"far from data" test), so it follows the session's resolution. What no pass measured is what the
mesh closed with no data (the base of a single turntable pass).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

#: A sample is measured by a pass with a point within this many point spacings.
RADIUS_SPACINGS = 3.0
#: The passes' colours in the pictures: the viewer's palette (viewer.js PALETTE), as BGR.
PASS_BGR = np.array(
    [[181, 120, 31], [13, 128, 255], [43, 161, 43], [41, 38, 214], [189, 103, 148], [74, 87, 140]], np.uint8
)
#: Samples seen by several passes, and by none (closed by the mesh with no data), BGR.
SEVERAL_BGR = np.array([150, 150, 150], np.uint8)
NONE_BGR = np.array([40, 40, 200], np.uint8)


@dataclass
class Coverage:
    """Shares of the merged model's surface (area-weighted: 0 … 1) measured by each pass and by the merge.

    alone : (p,) share measured by each pass on its own (the coverage before merging).
    only : (p,) share measured by that pass and no other (what it added to the merge).
    merged : share measured by some pass (the coverage after merging).
    samples : (n, 3) mm the surface samples; seen_by : (n, p) bool which pass measured each;
    weights : (n,) their areas, mm² (ones for a cloud). model : "mesh" or "fused cloud".
    """

    alone: np.ndarray
    only: np.ndarray
    merged: float
    radius_mm: float
    model: str
    samples: np.ndarray
    seen_by: np.ndarray
    weights: np.ndarray

    @property
    def unmeasured(self) -> float:
        return 1.0 - self.merged


def mesh_samples(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each triangle's centroid (m, 3) mm and area (m,) mm²."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return tri.mean(axis=1), area


def coverage(
    samples: np.ndarray, weights: np.ndarray, passes: list[np.ndarray], radius_mm: float, model: str
) -> Coverage:
    """The coverage of ``samples`` (n, 3) mm weighted by ``weights`` (n,) by each of ``passes``
    (each (m_k, 3) mm, merged frame) within ``radius_mm``."""
    samples = np.asarray(samples, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    seen = np.zeros((len(samples), len(passes)), bool)
    for k, pts in enumerate(passes):
        if len(pts) == 0:
            continue
        d, _ = cKDTree(pts).query(samples, k=1, distance_upper_bound=radius_mm, workers=-1)
        seen[:, k] = np.isfinite(d)
    total = max(float(w.sum()), 1e-300)
    alone = np.array([float(w[seen[:, k]].sum()) / total for k in range(len(passes))])
    single = seen.sum(axis=1) == 1
    only = np.array([float(w[single & seen[:, k]].sum()) / total for k in range(len(passes))])
    merged = float(w[seen.any(axis=1)].sum()) / total
    return Coverage(alone, only, merged, float(radius_mm), model, samples, seen, w)


def sample_colours(c: Coverage) -> np.ndarray:
    """(n, 3) uint8 BGR: a pass's colour where it alone measured, grey where several did, red where none."""
    out = np.tile(NONE_BGR, (len(c.samples), 1))
    count = c.seen_by.sum(axis=1)
    for k in range(c.seen_by.shape[1]):
        out[(count == 1) & c.seen_by[:, k]] = PASS_BGR[k % len(PASS_BGR)]
    out[count > 1] = SEVERAL_BGR
    return out


def coverage_picture(c: Coverage, height: int = 300) -> np.ndarray:
    """The model seen from the front (+x), the back and from below (-z), every sample coloured by
    :func:`sample_colours`; orthographic, the nearest sample wins each pixel. (h, w, 3) uint8 BGR."""
    points, colours = c.samples, sample_colours(c)
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = 10
    # (horizontal axis, its sign, vertical axis pointing up, depth toward the viewer) per panel.
    views = ((1, 1.0, 2, points[:, 0]), (1, -1.0, 2, -points[:, 0]), (1, 1.0, 0, -points[:, 2]))
    spans = [max(hi[a] - lo[a], 1e-6) for a in range(3)]
    scale = (height - 2 * pad) / max(spans[2], spans[0])
    panels = []
    for a, sign, b, depth in views:
        w = int(math.ceil(spans[a] * scale)) + 2 * pad
        h = int(math.ceil(spans[b] * scale)) + 2 * pad
        u = np.rint(pad + ((points[:, a] - lo[a]) if sign > 0 else (hi[a] - points[:, a])) * scale).astype(np.int64)
        v = np.rint(pad + (hi[b] - points[:, b]) * scale).astype(np.int64)
        order = np.argsort(depth)  # far first: the nearest is written last and wins
        panel = np.full((height, w, 3), 255, np.uint8)
        for du in (0, 1):  # two-pixel splats close the gaps between samples
            for dv in (0, 1):
                uu, vv = np.clip(u[order] + du, 0, w - 1), np.clip(v[order] + dv, 0, min(h, height) - 1)
                panel[vv, uu] = colours[order]
        panels.append(panel)
    gap = np.full((height, 12, 3), 255, np.uint8)
    return np.concatenate([panels[0], gap, panels[1], gap, panels[2]], axis=1)
