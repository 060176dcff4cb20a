"""Decoding ``gray-colrow-inv`` for scans: sub-pixel stripe edges on camera rows.

Each column bit is read as ``pattern > inverse`` (no threshold, indifferent to albedo and
blur) and the Gray word gives every pixel its projector column ``c``. Between two
neighbouring pixels of a camera row whose columns are ``c`` and ``c + 1`` exactly one Gray
bit flips; where that bit's ``(pattern − inverse) / (white − black)`` crosses zero the
projector's edge between columns ``c`` and ``c + 1`` (``u = c + 0.5``) lies. Linear
interpolation of the zero crossing between the two samples gives its camera ``x`` to a
fraction of a pixel: one line observation per column edge and camera row, like a line
centre of ``gray10-lineshift8`` but half a column off.

Rejected (``Observations.rejected``), counted under the first reason that applies:

| reason | test |
|---|---|
| ``weak_bits`` | a bit other than the flipping one has ``|pattern − inverse|`` under ``min_bit_contrast`` at either pixel |
| ``weak_edge`` | the flipping bit's two samples differ by less than twice ``min_bit_contrast`` |
| ``row_inconsistent`` | the row code is not reliable at both pixels (more than one weak row bit: mixed or stray light) or differs between them by more than one row, or lies outside the projector |
| ``column_range`` | the edge lies outside the projector |
| ``duplicate`` | the same (row, edge) found more than once on a camera row (noise flipped a bit away from its edge): all copies dropped |
"""

from __future__ import annotations

import numpy as np

from pipeline.decode.graycode import gray_to_binary
from pipeline.decode.observations import Observations
from pipeline.decode.params import DecodeParams
from pipeline.jit import kernel

REJECT_REASONS = ("weak_bits", "weak_edge", "row_inconsistent", "column_range", "duplicate")

#: |pattern − inverse| below which a bit counts as weak, 8-bit grey levels (the calibration
#: decoder's default).
MIN_BIT_CONTRAST = 4.0


def decode_colrow_edges(images: np.ndarray, codec, params: DecodeParams | None = None) -> Observations:
    """Stripe-edge observations of one view: images (image_count, H, W) uint8/uint16 in file order."""
    params = params or DecodeParams()
    images = np.asarray(images)
    if images.ndim != 3 or images.shape[0] != codec.image_count:
        raise ValueError(f"expected ({codec.image_count}, H, W) images, got shape {images.shape}")
    bc, br = codec.column_bits, codec.row_bits
    white, black = images[0], images[1]
    h, w = white.shape
    scale = params.scale(white.dtype)
    contrast = white.astype(np.float32) - black
    valid = contrast >= params.min_contrast * scale
    bit_t = np.float32(MIN_BIT_CONTRAST * scale)

    # Column code and per-bit signed differences; a weak bit count per pixel.
    diff = np.empty((bc, h, w), np.float32)
    gray = np.zeros((h, w), np.int32)
    for k in range(bc):
        np.subtract(images[2 + k], images[2 + bc + k], out=diff[k], dtype=np.float32)
        gray |= (diff[k] > 0).astype(np.int32) << (bc - 1 - k)
    code = gray_to_binary(gray)
    # Row code: reliable where at most one row bit is weak.
    row_gray = np.zeros((h, w), np.int32)
    row_weak = np.zeros((h, w), np.uint8)
    first_row = 2 + 2 * bc
    for k in range(br):
        d = np.subtract(images[first_row + k], images[first_row + br + k], dtype=np.float32)
        row_gray |= (d > 0).astype(np.int32) << (br - 1 - k)
        row_weak += np.abs(d) < bit_t
    row = gray_to_binary(row_gray)
    row_ok = valid & (row_weak <= 1) & (row < codec.projector_height)

    n_max = h * (w - 1)
    xs = np.empty(n_max, np.float64)
    ys = np.empty(n_max, np.float64)
    cols = np.empty(n_max, np.float64)
    qual = np.empty(n_max, np.float32)
    whites = np.empty(n_max, np.float32)
    counts = np.zeros(len(REJECT_REASONS), np.int64)
    n = _edges(
        diff,
        code,
        gray,
        valid,
        row,
        row_ok,
        contrast,
        white,
        bit_t,
        np.int32(codec.projector_width),
        xs,
        ys,
        cols,
        qual,
        whites,
        counts,
    )
    xs, ys, cols, qual, whites = xs[:n], ys[:n], cols[:n], qual[:n], whites[:n]
    # Sort by (row, edge), drop repeated (row, edge) pairs.
    key = ys.astype(np.int64) * (2 * codec.projector_width + 2) + np.rint(2 * cols).astype(np.int64)
    keep = unique_in_order(key, counts)
    step = 8
    preview = np.where(valid[::step, ::step], code[::step, ::step], -1).astype(np.int16)
    return Observations(
        x=xs[keep],
        y=ys[keep],
        column=cols[keep],
        quality=qual[keep],
        white=whites[keep],
        image_shape=(h, w),
        rejected={r: int(c) for r, c in zip(REJECT_REASONS, counts)},
        valid_pixels=int(np.count_nonzero(valid)),
        column_preview=preview,
        preview_step=step,
        kind="line",
    )


@kernel
def _edges(
    diff, code, gray, valid, row, row_ok, contrast, white, bit_t, width, xs, ys, cols, qual, whites, counts
) -> int:
    """Every stripe edge between neighbouring valid pixels of a row whose columns differ by one;
    writes the kept ones to the output arrays and counts the rejected. Returns how many kept."""
    n_bits, h, w = diff.shape
    n = 0
    for y in range(h):
        for x in range(w - 1):
            if not (valid[y, x] and valid[y, x + 1]):
                continue
            c0, c1 = code[y, x], code[y, x + 1]
            if abs(c1 - c0) != 1:
                continue
            flipped = gray[y, x] ^ gray[y, x + 1]
            k = n_bits - 1
            while flipped > 1:
                flipped >>= 1
                k -= 1
            # k: the image index of the flipping bit (most significant first).
            weak = False
            for j in range(n_bits):
                if j != k and (abs(diff[j, y, x]) < bit_t or abs(diff[j, y, x + 1]) < bit_t):
                    weak = True
                    break
            if weak:
                counts[0] += 1
                continue
            d0, d1 = diff[k, y, x], diff[k, y, x + 1]
            if abs(d0 - d1) < 2.0 * bit_t:
                counts[1] += 1
                continue
            if not (row_ok[y, x] and row_ok[y, x + 1] and abs(row[y, x] - row[y, x + 1]) <= 1):
                counts[2] += 1
                continue
            edge = min(c0, c1) + 0.5
            if edge < 0.0 or edge > width - 1.0:
                counts[3] += 1
                continue
            # Zero crossing of the contrast-normalised difference (cancels the albedo).
            a = d0 / contrast[y, x]
            b = d1 / contrast[y, x + 1]
            t = a / (a - b)
            xs[n] = x + t
            ys[n] = y
            cols[n] = edge
            q = 0.5 * abs(a - b)
            qual[n] = q if q < 1.0 else 1.0
            whites[n] = white[y, x] if t < 0.5 else white[y, x + 1]
            n += 1
    return n


def unique_in_order(key: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Indices that sort ``key`` (n,) int64 (stable), leaving out every entry whose key occurs more
    than once (an edge found twice on one row: noise flipping a bit away from its edge); adds
    their number to ``counts[REJECT_REASONS.index("duplicate")]``."""
    order = np.argsort(key, kind="stable")
    ordered = key[order]
    dup = np.zeros(ordered.size, bool)
    same = ordered[1:] == ordered[:-1]
    dup[1:] |= same
    dup[:-1] |= same
    counts[REJECT_REASONS.index("duplicate")] += int(np.count_nonzero(dup))
    return order[~dup]
