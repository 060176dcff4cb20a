"""Rasterising the atlas's triangles into texels (``pipeline.jit``)."""

from __future__ import annotations

import math

from pipeline.jit import kernel

#: How far outside a triangle a texel centre may lie and still take that triangle's surface
#: (barycentrics extrapolated), in texels: the reach of a bilinear lookup on the chart's border.
REACH = 1.0


@kernel
def rasterise(uv_px, faces, face_of, b1, b2, dist):
    """Give every texel whose centre lies in (or within :data:`REACH` of) a triangle that
    triangle and its barycentric weights.

    uv_px : (k, 2) float64, texel coordinates of the atlas vertices (texel (x, y) has its
    centre at (x + 0.5, y + 0.5)); faces : (m, 3) int64. Writes face_of (H, W) int32 (-1
    untouched), b1, b2 (H, W) float32 (weights of the 2nd and 3rd corner) and dist (H, W)
    float32 (0 inside, else the distance outside in texels; start it at inf). Inside beats
    outside, a nearer triangle beats a farther one, the first triangle wins a tie.
    """
    height, width = face_of.shape
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        ax, ay = uv_px[a, 0], uv_px[a, 1]
        bx, by = uv_px[b, 0], uv_px[b, 1]
        cx, cy = uv_px[c, 0], uv_px[c, 1]
        area = (bx - ax) * (cy - ay) - (cx - ax) * (by - ay)  # twice the signed area
        if area == 0.0:
            continue
        la = math.hypot(cx - bx, cy - by)  # the edge opposite each corner
        lb = math.hypot(ax - cx, ay - cy)
        lc = math.hypot(bx - ax, by - ay)
        x0 = max(int(math.floor(min(ax, min(bx, cx)) - 0.5 - REACH)), 0)
        x1 = min(int(math.ceil(max(ax, max(bx, cx)) - 0.5 + REACH)), width - 1)
        y0 = max(int(math.floor(min(ay, min(by, cy)) - 0.5 - REACH)), 0)
        y1 = min(int(math.ceil(max(ay, max(by, cy)) - 0.5 + REACH)), height - 1)
        for y in range(y0, y1 + 1):
            py = y + 0.5
            for x in range(x0, x1 + 1):
                px = x + 0.5
                w0 = ((bx - px) * (cy - py) - (cx - px) * (by - py)) / area
                w1 = ((cx - px) * (ay - py) - (ax - px) * (cy - py)) / area
                w2 = 1.0 - w0 - w1
                # Distance outside: the farthest of the edges the centre lies beyond
                # (weight × altitude; a corner's region is underestimated, which is harmless).
                d = 0.0
                h = abs(area)
                if w0 < 0:
                    d = max(d, -w0 * h / la)
                if w1 < 0:
                    d = max(d, -w1 * h / lb)
                if w2 < 0:
                    d = max(d, -w2 * h / lc)
                if d > REACH or d >= dist[y, x]:
                    continue
                face_of[y, x] = f
                b1[y, x] = w1
                b2[y, x] = w2
                dist[y, x] = d
