"""Pictures for the report: PNGs drawn with numpy/OpenCV as data URIs, bar charts as inline SVG.

Raster figures (column maps, line-shift maps, error maps) are small PNGs, scaled up by the
browser without smoothing; charts are SVG so their text stays sharp at any zoom.
"""

from __future__ import annotations

import base64
import html
import math

import cv2
import numpy as np

from pipeline.decode.graycode import false_colour

#: Eight hues for the eight line shifts k = column % 8 (the original's colour-coded figure).
SHIFT_COLOURS_BGR = np.array(
    [
        [40, 40, 220],
        [0, 140, 255],
        [0, 210, 240],
        [60, 190, 60],
        [200, 190, 0],
        [220, 110, 30],
        [180, 50, 150],
        [120, 60, 230],
    ],
    np.uint8,
)
PAGE_GREY = (238, 238, 238)


def png_uri(image: np.ndarray) -> str:
    """A BGR or grey uint8 image as a ``data:image/png;base64,…`` URI."""
    ok, data = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
        raise ValueError("PNG encoding failed")
    return "data:image/png;base64," + base64.b64encode(data.tobytes()).decode("ascii")


def column_map(column_preview: np.ndarray, projector_width: int) -> np.ndarray:
    """The decoded Gray column map in false colour (turbo: column 0 blue … last column red),
    light grey where no column was decoded. (h, w) int16 → (h, w, 3) uint8 BGR."""
    picture = false_colour(column_preview, projector_width)
    picture[column_preview < 0] = PAGE_GREY
    return picture


def line_shift_map(
    image_shape: tuple[int, int],
    column_preview: np.ndarray,
    preview_step: int,
    xy: np.ndarray,
    column: np.ndarray,
    max_width: int = 512,
) -> np.ndarray:
    """Where the line observations lie, coloured by line shift ``column % 8``.

    Dark grey marks the valid (decodable) pixels, light grey the rest, from the column
    preview; every observation (x, y) camera px is a coloured dot on top. Scaled so the
    picture is at most ``max_width`` px wide. Returns (h, w, 3) uint8 BGR.
    """
    H, W = image_shape
    scale = min(1.0, max_width / W)
    h, w = max(1, int(round(H * scale))), max(1, int(round(W * scale)))
    valid = cv2.resize((column_preview >= 0).astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
    picture = np.empty((h, w, 3), np.uint8)
    picture[:] = PAGE_GREY
    picture[valid] = (70, 70, 70)
    if len(xy):
        i = np.clip(np.rint(xy[:, 0] * scale).astype(np.int64), 0, w - 1)
        j = np.clip(np.rint(xy[:, 1] * scale).astype(np.int64), 0, h - 1)
        picture[j, i] = SHIFT_COLOURS_BGR[column % 8]
    return picture


def line_shift_detail(xy: np.ndarray, column: np.ndarray, size: tuple[int, int] = (96, 72)) -> np.ndarray:
    """A 1:1 crop of the line observations around their median position, coloured by line shift:
    the individual stripes of the eight line images (the original's colour-coded figure).

    xy : (n, 2) camera px; column : (n,) projector column. size : (w, h) of the crop, px.
    Returns (h, w, 3) uint8 BGR; light grey where no line was found.
    """
    w, h = size
    picture = np.empty((h, w, 3), np.uint8)
    picture[:] = PAGE_GREY
    if len(xy) == 0:
        return picture
    cx, cy = np.median(xy, axis=0)
    x0, y0 = int(round(cx)) - w // 2, int(round(cy)) - h // 2
    i = np.rint(xy[:, 0]).astype(np.int64) - x0
    j = np.rint(xy[:, 1]).astype(np.int64) - y0
    inside = (i >= 0) & (i < w) & (j >= 0) & (j < h)
    picture[j[inside], i[inside]] = SHIFT_COLOURS_BGR[column[inside] % 8]
    return picture


def error_colours(error_um: np.ndarray, limit_um: float) -> np.ndarray:
    """Signed errors (n,) µm → (n, 3) uint8 BGR: blue inside, near-white on, red outside the truth."""
    t = np.clip(np.asarray(error_um) / limit_um, -1, 1)[:, None]
    mid = np.array([214, 219, 219], np.float64)
    inside, outside = np.array([204, 84, 48], np.float64), np.array([31, 26, 199], np.float64)
    out = np.where(t < 0, mid + (inside - mid) * -t, mid + (outside - mid) * t)
    return out.astype(np.uint8)


def error_map(points: np.ndarray, error_mm: np.ndarray, limit_um: float, height: int = 360) -> np.ndarray:
    """The cloud seen from the front (+x, where view 000's camera stood) and from the back,
    each point coloured by its signed distance to the true surface, with a colour bar.

    points : (n, 3) mm, object frame (z up); error_mm : (n,) signed, mm. Orthographic views;
    the nearest point wins each pixel. Returns (h, w, 3) uint8 BGR.
    """
    points = np.asarray(points, dtype=np.float64)
    colours = error_colours(np.asarray(error_mm) * 1e3, limit_um)
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = 10
    span = max(hi[1] - lo[1], 1e-6), max(hi[2] - lo[2], 1e-6)
    s = (height - 2 * pad) / span[1]
    w = int(math.ceil(span[0] * s)) + 2 * pad
    panels = []
    for sign in (1.0, -1.0):  # front: from +x looking along -x, so +y is to the right; back: the mirror
        u = np.rint(pad + (points[:, 1] - lo[1] if sign > 0 else hi[1] - points[:, 1]) * s).astype(np.int64)
        v = np.rint(pad + (hi[2] - points[:, 2]) * s).astype(np.int64)
        depth = sign * points[:, 0]  # larger is nearer the viewer
        order = np.argsort(depth)  # far first, so the nearest is written last and wins
        panel = np.full((height, w, 3), 255, np.uint8)
        for du in (0, 1):  # two-pixel splats close the gaps between samples
            for dv in (0, 1):
                uu, vv = np.clip(u[order] + du, 0, w - 1), np.clip(v[order] + dv, 0, height - 1)
                panel[vv, uu] = colours[order]
        panels.append(panel)
    bar = colour_bar(limit_um, height)
    return np.concatenate([panels[0], np.full((height, 12, 3), 255, np.uint8), panels[1], bar], axis=1)


def colour_bar(limit_um: float, height: int) -> np.ndarray:
    """A vertical colour bar from +limit (top, outside) to -limit (bottom, inside), labelled."""
    w = 120
    bar = np.full((height, w, 3), 255, np.uint8)
    top, bottom = 20, height - 20
    values = np.linspace(limit_um, -limit_um, bottom - top)
    bar[top:bottom, 10:30] = error_colours(values, limit_um)[:, None, :]
    for value, y in ((limit_um, top), (0.0, (top + bottom) // 2), (-limit_um, bottom)):
        cv2.putText(
            bar,
            f"{value:+.0f} um" if value else "0",
            (36, y + 5),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (40, 40, 40),
            1,
            cv2.LINE_AA,
        )
    return bar


def svg_bars(
    labels: list[str],
    values: list[float | None],
    unit: str,
    title: str,
    digits: int = 1,
    signed: bool = False,
    limit: float | None = None,
    width: int = 520,
    colour: str = "#3b6ea8",
    key: str = "",
) -> str:
    """A small horizontal bar chart as inline SVG.

    values may hold None (drawn as "n/a"); ``signed`` puts zero in the middle; ``limit`` draws a
    dashed target line (and its mirror when signed). Each bar carries ``data-value`` so tests
    can read it.
    """
    row, left, right = 22, 96, 90
    height = 28 + row * len(labels)
    finite = [abs(v) for v in values if v is not None and math.isfinite(v)]
    top = max(finite + ([abs(limit)] if limit else []) + [1e-12])
    plot = width - left - right
    zero = left + plot / 2 if signed else left
    half = plot / 2 if signed else plot
    parts = [
        f'<svg class="chart" viewBox="0 0 {width} {height}" width="{width}" height="{height}" '
        f'role="img" aria-label="{html.escape(title)}" data-key="{html.escape(key)}">',
        f'<text x="{left}" y="14" class="chart-title">{html.escape(title)}</text>',
    ]
    for i, (label, value) in enumerate(zip(labels, values)):
        y = 22 + i * row
        parts.append(f'<text x="{left - 8}" y="{y + 14}" text-anchor="end">{html.escape(label)}</text>')
        if value is None or not math.isfinite(value):
            parts.append(f'<text x="{zero + 4}" y="{y + 14}" class="muted">n/a</text>')
            continue
        length = abs(value) / top * half
        x = zero - length if (signed and value < 0) else zero
        parts.append(
            f'<rect x="{x:.1f}" y="{y + 3}" width="{max(length, 0.8):.1f}" height="{row - 8}" '
            f'fill="{colour}" data-value="{value!r}"></rect>'
        )
        tx = (x + length + 4) if not (signed and value < 0) else (x - 4)
        anchor = "start" if not (signed and value < 0) else "end"
        if signed:
            tx, anchor = left + plot + 6, "start"
        parts.append(
            f'<text x="{tx:.1f}" y="{y + 14}" text-anchor="{anchor}">{value:+.{digits}f} {unit}</text>'
            if signed
            else f'<text x="{tx:.1f}" y="{y + 14}" text-anchor="{anchor}">{value:.{digits}f} {unit}</text>'
        )
    axis_bottom = 22 + row * len(labels)
    parts.append(f'<line x1="{zero}" y1="20" x2="{zero}" y2="{axis_bottom}" class="axis"></line>')
    if limit:
        for sign in (1, -1) if signed else (1,):
            lx = zero + sign * abs(limit) / top * half
            parts.append(f'<line x1="{lx:.1f}" y1="20" x2="{lx:.1f}" y2="{axis_bottom}" class="limit"></line>')
    parts.append("</svg>")
    return "".join(parts)


def svg_stacked(
    labels: list[str], parts_by_row: list[list[tuple[str, int]]], colours: dict[str, str], title: str, width: int = 620
) -> str:
    """Horizontal stacked bars (one per row, shares of the row's total), e.g. where each view's
    line peaks went: kept, or rejected for which reason."""
    row, left, right = 22, 96, 20
    height = 28 + row * len(labels)
    plot = width - left - right
    out = [
        f'<svg class="chart" viewBox="0 0 {width} {height}" width="{width}" height="{height}" role="img" '
        f'aria-label="{html.escape(title)}">',
        f'<text x="{left}" y="14" class="chart-title">{html.escape(title)}</text>',
    ]
    for i, (label, parts) in enumerate(zip(labels, parts_by_row)):
        y = 22 + i * row
        total = sum(v for _, v in parts) or 1
        out.append(f'<text x="{left - 8}" y="{y + 14}" text-anchor="end">{html.escape(label)}</text>')
        x = float(left)
        for name, v in parts:
            w = v / total * plot
            if w <= 0:
                continue
            out.append(
                f'<rect x="{x:.2f}" y="{y + 3}" width="{w:.2f}" height="{row - 8}" fill="{colours.get(name, "#999")}">'
                f"<title>{html.escape(name)}: {v:,}</title></rect>"
            )
            x += w
    out.append("</svg>")
    return "".join(out)
