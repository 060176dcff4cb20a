"""Decoding pattern set ``gray-colrow-inv``: projector column and row of every camera pixel.

The images (``docs/session-format.md``; 42 for 800 × 600 and 1024 × 768): 00 white, 01 black,
then the Gray code of the projector column, most significant of ``Bc = ceil(log2(width))``
bits first, the same inverted, the ``Br = ceil(log2(height))`` row bits, the same inverted. Each bit is read as ``pattern > inverse``, which needs no
threshold and is indifferent to the surface's albedo and to blur, and the Gray word is
turned into the binary column (row).

Integer codes are quantised to a projector pixel (0.29 px RMS). Sub-pixel coordinates
come from where the code changes (``method="edges"``, the default): between two
neighbouring camera pixels whose columns are ``c`` and ``c + 1`` exactly one Gray bit
flips, and the zero crossing of that bit's ``pattern - inverse`` profile, interpolated
linearly between the two samples, is where the projector's pixel edge ``u = c + 0.5``
lies. Every pixel then gets ``u`` by linear interpolation between the edges before and
after it along the scan line. Scan lines run along camera rows and along camera columns;
each pixel takes the direction whose bracketing edges are closer together (the one more
across the stripes). ``method="plane"`` instead fits a plane to the integer codes in a
square window (kept for comparison; ``docs/calibration-decoding.md`` has both measured).

Pixel conventions are OpenCV's: camera pixel ``(i, j)`` is at ``x = i, y = j``,
projector column ``c`` at ``u = c``, so the edge between columns ``c`` and ``c + 1`` is
at ``u = c + 0.5``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Sequence

import cv2
import numpy as np

from pipeline.decode.graycode import gray_to_binary
from pipeline.decode.images import png_header, read_image, read_view_stack
from pipeline.decode.params import Channel
from pipeline.errors import SessionError

PATTERN_SET = "gray-colrow-inv"
N_IMAGES = 42  # for projectors of 513 … 1024 × 513 … 1024 pixels (10 bits per axis)
N_BITS = 10
WHITE, BLACK = 0, 1
COLUMN_BITS, COLUMN_INVERSE = 2, 12  # images 2 … 11 and 12 … 21: column bits 9 … 0
ROW_BITS, ROW_INVERSE = 22, 32  # images 22 … 31 and 32 … 41: row bits 9 … 0

#: Defaults, in 8-bit grey levels (multiplied by 257 for 16-bit images).
DEFAULT_MIN_CONTRAST = 16.0
DEFAULT_MIN_BIT_CONTRAST = 4.0

#: Gray word → binary code for every 10-bit word.
_GRAY_TO_BINARY = gray_to_binary(np.arange(1 << N_BITS, dtype=np.int32))

SubpixelMethod = Literal["edges", "plane"]


@dataclass
class ColrowDecoding:
    """Projector coordinates of every camera pixel of one calibration view.

    u : (H, W) float32, projector column coordinate in projector px (OpenCV centres), NaN where invalid.
    v : (H, W) float32, projector row coordinate in projector px, NaN where invalid.
    mask : (H, W) bool, both u and v reliable.
    white : (H, W) float32, the white image in its grey levels (for corner detection and display).
    """

    u: np.ndarray
    v: np.ndarray
    mask: np.ndarray
    white: np.ndarray


def decode_colrow(
    images: Sequence[np.ndarray],
    projector_size: tuple[int, int],
    min_contrast: float = DEFAULT_MIN_CONTRAST,
    subpixel: bool = True,
    *,
    min_bit_contrast: float = DEFAULT_MIN_BIT_CONTRAST,
    method: SubpixelMethod = "edges",
    plane_radius: int = 3,
    edges_per_side: int = 1,
) -> ColrowDecoding:
    """Decode the 42 images of a ``gray-colrow-inv`` view.

    images : 42 arrays (H, W) uint8, uint16 or float, in pattern-set order.
    projector_size : (width, height) in projector pixels; codes at or beyond it are rejected
        (the pattern set always has 10 bits, so a projector narrower than 1024 leaves codes unused).
    min_contrast : white minus black must reach this (8-bit grey levels; x257 for 16-bit images).
    subpixel : sub-pixel coordinates (else the integer codes as float).
    min_bit_contrast : every bit but the weakest must have ``|pattern - inverse|`` at least
        this (8-bit grey levels). The weakest is exempt: at a stripe edge one bit is
        legitimately ambiguous, and that is where the sub-pixel position comes from.
    method : "edges" (zero crossings of the flipping bit, see the module) or "plane"
        (a least-squares plane through the integer codes in a ``2 plane_radius + 1`` window).
    edges_per_side : "edges" only: 1 interpolates between the nearest edge on each side; k > 1
        fits a least-squares line through the k nearest on each side (less noise, more smoothing).
    Returns a :class:`ColrowDecoding`; a pixel is in ``mask`` only where both u and v are valid.
    """
    width, height = (int(s) for s in projector_size)
    bits_c, bits_r = layout(width, height, len(images))
    n_images = 2 + 2 * bits_c + 2 * bits_r
    if len(images) != n_images:
        raise ValueError(f"gray-colrow-inv for a {width}x{height} projector needs {n_images} images, got {len(images)}")
    shape = np.shape(images[0])
    if len(shape) != 2 or any(np.shape(im) != shape for im in images):
        raise ValueError("all images must be 2-D and of one size")
    scale = 257.0 if np.asarray(images[0]).dtype == np.uint16 else 1.0

    white = np.asarray(images[WHITE], dtype=np.float32)
    lit = (white - np.asarray(images[BLACK], dtype=np.float32)) >= min_contrast * scale
    bit_t = min_bit_contrast * scale

    coords, valid = [], []
    first_row = 2 + 2 * bits_c
    for first, bits, size in ((2, bits_c, width), (first_row, bits_r, height)):
        pos, neg = images[first : first + bits], images[first + bits : first + 2 * bits]
        gray, ok = _gray_words(pos, neg, bit_t)
        code = gray_to_binary(gray)
        ok &= lit & (code < size)
        if not subpixel:
            value = code.astype(np.float32)
        elif method == "edges":
            value, ok = _edge_subpixel(code, gray, ok, pos, neg, edges_per_side)
        elif method == "plane":
            value, ok = _plane_subpixel(code, ok, plane_radius)
        else:
            raise ValueError(f"unknown sub-pixel method {method!r}")
        value[~ok] = np.nan
        coords.append(value)
        valid.append(ok)
    mask = valid[0] & valid[1]
    return ColrowDecoding(u=coords[0], v=coords[1], mask=mask, white=white)


def decode_colrow_files(
    paths: Sequence[Path], projector_size: tuple[int, int], *, channel: Channel = "green", threads: int = 2, **kw
) -> ColrowDecoding:
    """:func:`decode_colrow` of 42 PNG files (pattern-set order).

    channel : the channel of colour images to use. Other keywords go to :func:`decode_colrow`.
    Raises :class:`~pipeline.errors.SessionError` naming the file for a missing, corrupt
    or wrongly sized image.
    """
    paths = [Path(p) for p in paths]
    n_images = 2 + 2 * sum(layout(*projector_size, len(paths)))
    if len(paths) != n_images:
        legacy = " (or 42 images in the 10-bit layout)" if n_images < N_IMAGES else ""
        raise SessionError(
            f"gray-colrow-inv needs {n_images} images{legacy}, got {len(paths)}", paths[0].parent if paths else None
        )
    height, width = _image_size(paths[0])
    stack = read_view_stack(paths, width, height, channel, threads)
    return decode_colrow(list(stack), projector_size, **kw)


def layout(width: int, height: int, n_images: int | None = None) -> tuple[int, int]:
    """(column bits, row bits) of ``gray-colrow-inv`` for a projector: ceil(log2) of each size;
    ``n_images`` 42 for a projector of at most 1024 × 1024 is the older layout of 10 bits each
    (codes beyond the projector unused), still read."""
    from pipeline.patterns import bits_for

    if n_images == N_IMAGES and width <= 1 << N_BITS and height <= 1 << N_BITS:
        return N_BITS, N_BITS
    return bits_for(width), bits_for(height)


def _image_size(path: Path) -> tuple[int, int]:
    """(height, width) of an image (the first of a view; the rest are checked against it when read):
    from a PNG's header, else by decoding it."""
    if path.suffix.lower() == ".png":
        w, h, _, _ = png_header(path)
        return h, w
    data = np.fromfile(path, dtype=np.uint8) if path.is_file() else None
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data is not None and data.size else None
    if image is None:
        read_image(path, 1, 1)  # raises the standard message for a missing or broken file
        raise SessionError("cannot decode image", path)
    return image.shape[:2]


def _gray_words(pos: Sequence[np.ndarray], neg: Sequence[np.ndarray], bit_t: float) -> tuple[np.ndarray, np.ndarray]:
    """Gray words from pattern/inverse pairs, and where they are reliable.

    pos, neg : one array (H, W) per bit each, most significant bit first.
    Returns gray (H, W) int32 and ok (H, W) bool: at most one bit has
    ``|pos - neg| < bit_t``.
    """
    shape = np.shape(pos[0])
    gray = np.zeros(shape, np.int32)
    weak = np.zeros(shape, np.uint8)
    for i, (p, n) in enumerate(zip(pos, neg)):
        d = np.subtract(p, n, dtype=np.float32)
        gray |= (d > 0).astype(np.int32) << (len(pos) - 1 - i)
        weak += np.abs(d) < bit_t
    return gray, weak <= 1


def _edge_subpixel(code, gray, ok, pos, neg, edges_per_side: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel code from the zero crossings of the flipping bit, along rows and columns.

    code, gray : (H, W) int32 integer code and its Gray word; ok : (H, W) bool.
    pos, neg : the 10 bit images and their inverses.
    Returns value (H, W) float32 and ok (H, W) bool (pixels with an edge on both sides).
    """
    along_rows = _scan(code, gray, ok, pos, neg, False, edges_per_side)
    # Contiguous transposes: the running max/min and the gathers along a line then stay in cache.
    along_cols = _scan(
        cv2.transpose(code),
        cv2.transpose(gray),
        cv2.transpose(ok.view(np.uint8)).view(bool),
        pos,
        neg,
        True,
        edges_per_side,
    )
    v_r, len_r, ok_r = along_rows
    v_c, len_c, ok_c = (a.T for a in along_cols)
    # The direction with the closer edges runs more nearly across the stripes.
    take_c = ok_c & (~ok_r | (len_c < len_r))
    value = np.where(take_c, v_c, v_r).astype(np.float32)
    return value, ok_r | ok_c


def _scan(code, gray, ok, pos, neg, transpose: bool, edges_per_side: int = 1):
    """Edges along the last axis of ``code`` and the interpolated code between them.

    code, gray, ok : (L, S) scan lines (the transposed maps when ``transpose``).
    Returns value (L, S) float32, bracket length (L, S) float32 in camera px, ok (L, S) bool.
    """
    n_lines, n = code.shape
    step = code[:, 1:] - code[:, :-1]
    edge = ok[:, :-1] & ok[:, 1:] & (np.abs(step) == 1)
    line, slot = np.nonzero(edge)
    flipped = gray[line, slot] ^ gray[line, slot + 1]  # one bit set: 1 << (bits - 1 - image index)
    image_of_edge = (len(pos) - 1) - np.log2(flipped).astype(np.int32)
    r0, c0, r1, c1 = (slot, line, slot + 1, line) if transpose else (line, slot, line, slot + 1)
    d0 = np.empty(line.size, np.float32)
    d1 = np.empty(line.size, np.float32)
    for k in np.unique(image_of_edge):
        sel = np.nonzero(image_of_edge == k)[0]
        p, q = np.asarray(pos[k]), np.asarray(neg[k])
        d0[sel] = p[r0[sel], c0[sel]].astype(np.float32) - q[r0[sel], c0[sel]]
        d1[sel] = p[r1[sel], c1[sel]].astype(np.float32) - q[r1[sel], c1[sel]]
    # The bit differs between the two samples, so d0 and d1 differ in sign (d1 - d0 != 0).
    t = d0 / (d0 - d1)
    position = np.full((n_lines, n - 1), np.nan, np.float32)
    level = np.full((n_lines, n - 1), np.nan, np.float32)
    position[line, slot] = slot + t
    level[line, slot] = np.minimum(code[line, slot], code[line, slot + 1]) + 0.5

    # For pixel x: the last edge slot <= x - 1 and the first edge slot >= x.
    slots = np.arange(n - 1, dtype=np.int32)
    last = np.maximum.accumulate(np.where(edge, slots, -1), axis=1)
    first = np.minimum.accumulate(np.where(edge, slots, n)[:, ::-1], axis=1)[:, ::-1]
    prev = np.concatenate([np.full((n_lines, 1), -1, np.int32), last], axis=1)
    nxt = np.concatenate([first, np.full((n_lines, 1), n, np.int32)], axis=1)
    has = (prev >= 0) & (nxt < n - 1) & ok
    # Walk out to ``edges_per_side`` edges on each side (the k-th before is the last before the (k-1)-th).
    before, after = [prev], [nxt]
    for _ in range(edges_per_side - 1):
        p = np.take_along_axis(last, np.clip(before[-1] - 1, 0, n - 2), axis=1)
        before.append(np.where(before[-1] >= 1, p, -1))
        q = np.take_along_axis(first, np.clip(after[-1] + 1, 0, n - 2), axis=1)
        after.append(np.where(after[-1] < n - 2, q, n))
    has &= (before[-1] >= 0) & (after[-1] < n - 1)
    e = [np.take_along_axis(position, np.clip(i, 0, n - 2), axis=1) for i in before + after]
    c = [np.take_along_axis(level, np.clip(i, 0, n - 2), axis=1) for i in before + after]
    x = np.arange(n, dtype=np.float32)[None, :]
    span = e[edges_per_side] - e[0]  # the nearest edge after minus the nearest before
    with np.errstate(invalid="ignore", divide="ignore"):
        if edges_per_side == 1:  # linear interpolation between the two edges
            value = c[0] + np.where(span > 1e-6, (x - e[0]) / span, 0.5) * (c[1] - c[0])
        else:  # the least-squares line level(position) through the 2k edges
            e_mean, c_mean = sum(e) / len(e), sum(c) / len(c)
            sxx = sum((ei - e_mean) ** 2 for ei in e)
            sxc = sum((ei - e_mean) * (ci - c_mean) for ei, ci in zip(e, c))
            value = c_mean + np.where(sxx > 1e-9, sxc / sxx, 0.0) * (x - e_mean)
        # Neighbouring edges only (none missed between them), and the pixel's own code among them.
        c_lo, c_hi = np.minimum.reduce(c), np.maximum.reduce(c)
        has &= (c_hi - c_lo <= 2 * edges_per_side - 1) & (np.abs(value - code) <= 1.0)
        has &= np.abs(c[edges_per_side] - c[0]) <= 1.0  # the nearest edges on either side
    value[~has] = np.nan
    span[~has] = np.inf
    return value, span, has


def _plane_subpixel(code, ok, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares plane ``c = a + b dx + e dy`` through the valid integer codes of a window.

    code (H, W) int32, ok (H, W) bool. Returns the plane at the window centre, float32, and
    ok where the window holds at least half its pixels valid and the plane stays within a
    code of the pixel's own (the fit is not robust: a wrong code in the window shows there).
    """
    size = 2 * radius + 1
    w = ok.astype(np.float64)
    c = np.where(ok, code, 0).astype(np.float64)
    h, wd = code.shape
    ys, xs = np.mgrid[0:h, 0:wd].astype(np.float64)

    def box(a):
        return cv2.boxFilter(a, cv2.CV_64F, (size, size), normalize=False, borderType=cv2.BORDER_CONSTANT)

    # Moments about the window centre: coordinates relative to the pixel, via sums of x, x^2 …
    s0 = box(w)
    sx, sy = box(w * xs) - xs * s0, box(w * ys) - ys * s0
    sxx = box(w * xs * xs) - 2 * xs * box(w * xs) + xs * xs * s0
    syy = box(w * ys * ys) - 2 * ys * box(w * ys) + ys * ys * s0
    sxy = box(w * xs * ys) - xs * box(w * ys) - ys * box(w * xs) + xs * ys * s0
    sc = box(c)
    sxc, syc = box(c * xs) - xs * sc, box(c * ys) - ys * sc
    A = np.stack([np.stack([s0, sx, sy], -1), np.stack([sx, sxx, sxy], -1), np.stack([sy, sxy, syy], -1)], -2)
    rhs = np.stack([sc, sxc, syc], -1)
    good = ok & (s0 >= 0.5 * size * size)
    value = np.full(code.shape, np.nan, np.float32)
    sol = np.linalg.solve(A[good], rhs[good][..., None])[..., 0]
    value[good] = sol[:, 0]
    # A wrong code inside the window pulls the plane away from the pixel's own code.
    good &= np.abs(value - code) <= 1.0
    return value, good
