"""Residual and deviation pictures (PNG, BGR uint8) and a histogram, drawn with numpy/OpenCV."""

from __future__ import annotations

import cv2
import numpy as np

from pipeline.report_html.figures import colour_bar, error_colours


def camera_view_map(
    points: np.ndarray, residual_mm: np.ndarray, limit_um: float, title: str = "", size: int = 420
) -> np.ndarray:
    """The points as the camera saw them, each coloured by its signed residual, with a colour bar.

    points : (n, 3) mm, camera frame (x right, y down, z along the view); residual_mm : (n,).
    Orthographic on (x, y), the nearest point wins a pixel, 2-pixel splats. Returns (h, w, 3).
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    colours = error_colours(np.asarray(residual_mm) * 1e3, limit_um)
    pad, top = 12, 26 if title else 12
    lo, hi = points[:, :2].min(axis=0), points[:, :2].max(axis=0)
    span = np.maximum(hi - lo, 1e-6)
    # Raster at the points' own spacing (every cell about one point), then scaled up: no gaps.
    sample = points[:: max(1, len(points) // 5000), :2]
    spacing = float(np.median(cKDTree(sample).query(sample, k=2)[0][:, 1])) * max(1, len(points) // 5000) ** 0.5
    cell = max(spacing * 1.1, span.max() / (size - 2 * pad))
    gw, gh = int(np.ceil(span[0] / cell)) + 1, int(np.ceil(span[1] / cell)) + 1
    gu = np.clip(((points[:, 0] - lo[0]) / cell).astype(np.int64), 0, gw - 1)
    gv = np.clip(((points[:, 1] - lo[1]) / cell).astype(np.int64), 0, gh - 1)
    order = np.argsort(-points[:, 2])  # far first: the nearest is written last
    grid = np.full((gh, gw, 3), 255, np.uint8)
    grid[gv[order], gu[order]] = colours[order]
    s = (size - 2 * pad) / max(gw, gh)
    w, h = round(gw * s), round(gh * s)
    img = np.full((h + pad + top, w + 2 * pad, 3), 255, np.uint8)
    img[top : top + h, pad : pad + w] = cv2.resize(grid, (w, h), interpolation=cv2.INTER_NEAREST)
    h = img.shape[0]
    if title:
        cv2.putText(img, title, (pad, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (40, 40, 40), 1, cv2.LINE_AA)
    bar = colour_bar(limit_um, h)
    return np.concatenate([img, bar], axis=1)


def histogram(
    values_um: np.ndarray, tolerance_um: float, limit_um: float, bins: int = 60, size: tuple[int, int] = (480, 220)
) -> np.ndarray:
    """Histogram of signed deviations (µm) within ±``limit_um``, the tolerance band marked.

    Bars inside the tolerance are green-grey, outside red. Returns (h, w, 3) uint8 BGR.
    """
    w, h = size
    edges = np.linspace(-limit_um, limit_um, bins + 1)
    counts, _ = np.histogram(np.clip(values_um, -limit_um, limit_um), edges)
    img = np.full((h, w, 3), 255, np.uint8)
    left, bottom, plot_h = 40, h - 30, h - 50
    bw = (w - left - 10) / bins
    peak = max(int(counts.max()), 1)
    for k, c in enumerate(counts):
        centre = 0.5 * (edges[k] + edges[k + 1])
        colour = (120, 160, 90) if abs(centre) <= tolerance_um else (60, 60, 200)
        x0 = int(left + k * bw)
        x1 = int(left + (k + 1) * bw) - 1
        y0 = int(bottom - plot_h * c / peak)
        cv2.rectangle(img, (x0, y0), (max(x0, x1), bottom), colour, -1)
    for value in (-limit_um, -tolerance_um, 0.0, tolerance_um, limit_um):
        x = int(left + (value + limit_um) / (2 * limit_um) * bins * bw)
        cv2.line(img, (x, bottom), (x, bottom + 4), (40, 40, 40), 1)
        cv2.putText(
            img,
            f"{value:+.0f}" if value else "0",
            (x - 12, bottom + 18),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.38,
            (40, 40, 40),
            1,
            cv2.LINE_AA,
        )
    cv2.putText(
        img,
        "deviation, um (ends: beyond the scale)",
        (left, 14),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.4,
        (40, 40, 40),
        1,
        cv2.LINE_AA,
    )
    return img
