"""Decoding ``gray-noinv``: sub-pixel stripe edges on camera rows, without inverse images.

Each bit image ``I_k`` is read against the pixel's own mid-level: ``d_k = 2·I_k − W − B``
(W, B the white and black images) is the pattern-minus-inverse difference an inverse image
would have given (``W − B`` where lit, ``−(W − B)`` where dark).

**Which bits name an edge.** Between two neighbouring valid pixels of a row, the most
significant bit ``k`` that differs between their Gray words is the edge's bit; the zero crossing
of its ``d_k / (W − B)``, linearly interpolated between the two samples, is the camera ``x`` of
the edge, and the bits *above* ``k`` alone (equal at both pixels) name it: with ``m`` their
binary value the edge lies between stripes ``n = m·2^(k+1) + 2^k − 1`` and ``n + 1``, whatever
the finer bits read. Its projector coordinate is ``u = (n + 1) · 2^d − 0.5``
(:meth:`GrayNoInv.edge_coordinate`). Requiring the two pixels' whole codes to differ by one
stripe, as ``gray-colrow-inv``'s edge finder does, loses the wider stripes' edges wherever the
finest bit (stripes two mirrors wide, dimmed by the blur next to every edge) is misread at one
of the pixels: on SLStudio's skull 3.5 % of the authors' edge points (``docs/real-data.md``).
Rejected (``Observations.rejected``): ``weak_bits`` (a bit above ``k`` within
``bit_contrast`` of the mid-level at either pixel), ``weak_edge`` (bit ``k``'s two samples
differ by less than twice that), ``column_range``, ``duplicate`` (a (row, edge) found more than
once whose strongest crossing is not :data:`DUPLICATE_RATIO` × every other's: noise crossing
the level away from the edge; the strongest is kept where it is), ``off_line`` (below); there is
no row code, so ``row_inconsistent`` stays 0.

Two refinements, both measured on the view itself:

- **Bit offsets** (:func:`bit_offsets`): the edges of the finest shown bit (stripes two
  mirrors wide, blurred by their neighbours' edges) lie off the line of the wider stripes'
  edges by a fraction of a stripe; on each row an edge between its two neighbours should sit
  at their midpoint, and the mean residual per flipping bit, solved by least squares against
  the wider stripes' edges, is subtracted from each edge's projector coordinate.
- **Along the edge** (:func:`pipeline.decode.along.smooth_along_lines`, ``along_line_rows``
  rows each side): an edge is a smooth curve across camera rows whose crossings have
  independent noise; each crossing is replaced by the parabola through its edge's crossings
  on the neighbouring rows, and one farther than 4 spreads from it is dropped (``off_line``).

The mid-level threshold assumes the projector's dark and lit levels are those of the
black and white images at the same pixel, which holds where the camera sees each pixel lit by
one surface point (no interreflection between the stripes).
"""

from __future__ import annotations

import numpy as np

from pipeline.decode.along import smooth_along_lines
from pipeline.decode.graycode import gray_to_binary
from pipeline.decode.observations import Observations
from pipeline.decode.params import DecodeParams
from pipeline.jit import kernel
from pipeline.patterns.colrow_edges import REJECT_REASONS

#: ``|2·I_k − W − B|`` under which a bit counts as weak, 8-bit grey levels: 1, i.e. only exact
#: ties. Without inverses the finest bits' stripes are two projector mirrors wide, and a bit
#: one stripe from its own edge is dimmed by the blur; an edge's bit must still cross the level
#: with the bits above it agreeing at both pixels (on SLStudio's skull a threshold of 4,
#: ``gray-colrow-inv``'s, left 88.5 % of the authors' points covered, 1 leaves 94.9 %).
MIN_BIT_CONTRAST = 1.0


def decode_gray_noinv_edges(
    images: np.ndarray,
    codec,
    params: DecodeParams | None = None,
    bit_contrast: float = MIN_BIT_CONTRAST,
    outliers: str = "drop",
) -> Observations:
    """Stripe-edge observations of one view.

    images : (2 + bits, H, W) uint8/uint16 in file order (white, black, bits most significant first).
    codec : the session's :class:`pipeline.patterns.gray_noinv.GrayNoInv`.
    Returns line observations: x sub-pixel camera column, y camera row, column the edge's
    projector coordinate (float64), quality ``|a − b| / 2`` of the normalised samples, white grey.
    """
    params = params or DecodeParams()
    images = np.asarray(images)
    if images.ndim != 3 or images.shape[0] != codec.image_count:
        raise ValueError(f"expected ({codec.image_count}, H, W) images, got shape {images.shape}")
    nb = codec.params.bits
    white, black = images[0], images[1]
    h, w = white.shape
    scale = params.scale(white.dtype)
    contrast = white.astype(np.float32) - black
    valid = contrast >= params.min_contrast * scale
    mid = white.astype(np.float32) + black

    diff = np.empty((nb, h, w), np.float32)
    gray = np.zeros((h, w), np.int32)
    for k in range(nb):
        np.subtract(2.0 * images[2 + k].astype(np.float32), mid, out=diff[k])
        gray |= (diff[k] > 0).astype(np.int32) << (nb - 1 - k)
    stripe = gray_to_binary(gray)  # the preview's

    n_max = h * (w - 1)
    xs = np.empty(n_max, np.float64)
    ys = np.empty(n_max, np.float64)
    cols = np.empty(n_max, np.float64)
    qual = np.empty(n_max, np.float32)
    whites = np.empty(n_max, np.float32)
    counts = np.zeros(len(REJECT_REASONS), np.int64)
    n = _bit_edges(
        diff, gray, valid, contrast, white, np.float32(bit_contrast * scale), np.int32(codec.stripes),
        xs, ys, cols, qual, whites, counts,
    )  # fmt: skip
    xs, ys, cols, qual, whites = xs[:n], ys[:n], cols[:n], qual[:n], whites[:n]
    # cols holds s + 0.5 for the edge between stripes s and s + 1; sort by (row, edge) and
    # drop (row, edge) pairs found more than once (noise flipping a bit away from its edge).
    key = ys.astype(np.int64) * (codec.stripes + 1) + np.floor(cols).astype(np.int64)
    keep = strongest_in_order(key, qual, counts, xs, codec.stripes + 1)
    x_fit, edge = xs[keep], np.floor(cols[keep]).astype(np.int32)
    offsets, _ = bit_offsets(x_fit, ys[keep], edge)
    # Each edge moved by its bit's offset against the wider stripes' edges (module docstring),
    # the lowest bit's by its offset near it.
    bit = flipping_bit(edge)
    shift = offsets[bit]
    lowest = bit == 0
    shift[lowest] = local_lowest_offsets(x_fit, ys[keep], edge, (h, w), offsets[0])[lowest]
    shift = shift * codec.stripe_width
    if params.along_line_rows > 0 and len(keep):
        # An edge is a curve across rows; its rows' crossings have independent noise.
        x_fit, kept, _ = smooth_along_lines(x_fit, ys[keep], edge, h, radius=params.along_line_rows, outliers=outliers)
        counts_outlier = int(np.count_nonzero(~kept))
        kept_all = kept
        keep, x_fit, edge = keep[kept], x_fit[kept], edge[kept]
    else:
        counts_outlier = 0
    step = 8
    preview = np.where(valid[::step, ::step], stripe[::step, ::step] * codec.stripe_width, -1).astype(np.int16)
    rejected = {r: int(c) for r, c in zip(REJECT_REASONS, counts)}
    rejected["off_line"] = counts_outlier
    if counts_outlier:
        shift = shift[kept_all]
    return Observations(
        x=x_fit,
        y=ys[keep],
        column=codec.edge_coordinate(edge) + shift,
        quality=qual[keep],
        white=whites[keep],
        image_shape=(h, w),
        rejected=rejected,
        valid_pixels=int(np.count_nonzero(valid)),
        column_preview=preview,
        preview_step=step,
        kind="line",
    )


@kernel
def _bit_edges(diff, gray, valid, contrast, white, bit_t, stripes, xs, ys, cols, qual, whites, counts) -> int:
    """Every crossing of one Gray bit between two neighbouring valid pixels of a row, labelled by
    the bits above it alone (module docstring, "Which bits name an edge"); writes the kept ones
    to the output arrays (``cols``: s + 0.5 for the edge between stripes s and s + 1) and counts
    the rejected under ``REJECT_REASONS``. Returns how many kept."""
    n_bits, h, w = diff.shape
    n = 0
    for y in range(h):
        for x in range(w - 1):
            if not (valid[y, x] and valid[y, x + 1]):
                continue
            g0, g1 = gray[y, x], gray[y, x + 1]
            flipped = g0 ^ g1
            for j in range(n_bits):  # image index of the bit, most significant first
                k = n_bits - 1 - j  # its place in the code
                if not (flipped >> k) & 1:
                    continue
                if (g0 >> (k + 1)) != (g1 >> (k + 1)):
                    break  # a coarser bit flips here too: no edge of this bit (counted there)
                weak = False
                for i in range(j):
                    if abs(diff[i, y, x]) < bit_t or abs(diff[i, y, x + 1]) < bit_t:
                        weak = True
                        break
                if weak:
                    counts[0] += 1
                    continue
                d0, d1 = diff[j, y, x], diff[j, y, x + 1]
                if abs(d0 - d1) < 2.0 * bit_t:
                    counts[1] += 1
                    continue
                # The stripes either side: binary m of the bits above, then n = m·2^(k+1) + 2^k − 1.
                m = g0 >> (k + 1)
                m ^= m >> 1
                m ^= m >> 2
                m ^= m >> 4
                m ^= m >> 8
                left = (m << (k + 1)) + (1 << k) - 1
                if left + 1 >= stripes:
                    counts[3] += 1
                    continue
                a = d0 / contrast[y, x]
                b = d1 / contrast[y, x + 1]
                t = a / (a - b)
                xs[n] = x + t
                ys[n] = y
                cols[n] = left + 0.5
                q = 0.5 * abs(a - b)
                qual[n] = q if q < 1.0 else 1.0
                whites[n] = white[y, x] if t < 0.5 else white[y, x + 1]
                n += 1
    return n


#: A (row, edge) found more than once keeps its strongest crossing where that one's swing is
#: at least this many times every other copy's (a real edge against noise crossing the level).
DUPLICATE_RATIO = 2.0


def strongest_in_order(
    key: np.ndarray,
    quality: np.ndarray,
    counts: np.ndarray,
    x: np.ndarray | None = None,
    stride: int = 0,
    ratio: float = DUPLICATE_RATIO,
) -> np.ndarray:
    """Indices that sort ``key`` (n,) int64 ``row · stride + edge`` (stable), one per key.

    Where a (row, edge) is found more than once: the crossing whose swing ``quality`` is at least
    ``ratio`` × every other copy's (the real edge against a noise crossing); failing that, with
    ``x`` (n,) camera columns given, the copy at least ``ratio`` times nearer than every other to
    the same edge's single crossings on the two rows above and below (their median); else none.
    The copies left out are counted as ``duplicate``; the along-edge fit still tests the kept.
    """
    order = np.lexsort((-quality, key))
    k, q = key[order], quality[order]
    first = np.r_[True, k[1:] != k[:-1]]
    last = np.r_[k[1:] != k[:-1], True]
    single = first & last
    # In each group the first is the strongest; the second is the runner-up.
    second_q = np.where(~last, np.r_[q[1:], 0.0], 0.0)
    clear = first & ~last & (q >= ratio * second_q)
    keep = single | clear
    group = np.cumsum(first) - 1
    open_groups = np.flatnonzero(~np.isin(group, group[keep]))
    if x is not None and stride > 0 and len(open_groups):
        xs = x[order]
        known_key, known_x = k[keep], xs[keep]  # sorted by key
        near = np.full((len(open_groups), 4), np.nan)
        for j, d in enumerate((-2, -1, 1, 2)):
            want = k[open_groups] + d * stride
            at = np.clip(np.searchsorted(known_key, want), 0, max(len(known_key) - 1, 0))
            hit = known_key[at] == want if len(known_key) else np.zeros(len(want), bool)
            near[hit, j] = known_x[at[hit]]
        has = np.isfinite(near).any(axis=1)
        course = np.full(len(open_groups), np.nan)
        course[has] = np.nanmedian(near[has], axis=1)
        dist = np.abs(xs[open_groups] - course)
        g = group[open_groups]
        # Per group, the nearest copy and the runner-up's distance.
        by = np.lexsort((np.nan_to_num(dist, nan=np.inf), g))
        gs, ds = g[by], dist[by]
        head = np.r_[True, gs[1:] != gs[:-1]]
        runner = np.r_[ds[1:], np.inf]
        runner[np.r_[gs[1:] != gs[:-1], True]] = np.inf
        pick = head & np.isfinite(ds) & (ratio * ds <= runner)
        keep[open_groups[by[pick]]] = True
    counts[REJECT_REASONS.index("duplicate")] += int(len(key) - np.count_nonzero(keep))
    return order[keep]


#: The lowest bit's offset varies over the view (on SLStudio's skull by 0.077 stripes between
#: 64-pixel tiles, −0.035 to −0.10 from one quarter of the image to the next): it is averaged
#: over a Gaussian of this many camera pixels about each edge.
LOCAL_OFFSET_SIGMA_PX = 32.0
#: Triples of prior weight for the view's own offset where a neighbourhood holds few triples.
LOCAL_OFFSET_PRIOR = 20.0


def edge_triples(x: np.ndarray, y: np.ndarray, edge: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The triples of neighbouring edges on one row (stripes s − 1, s, s + 1) and their residuals.

    x, y, edge as for :func:`bit_offsets` (n ≥ 3). Returns i (m,) int64, the index of each
    triple's middle edge, and r (m,) float64, ``(x_s − (x_{s−1} + x_{s+1}) / 2)`` over half the
    triple's span, for the triples with a span and ``|r| < MAX_TRIPLE_RESIDUAL``.
    """
    same = (y[1:-1] == y[:-2]) & (y[1:-1] == y[2:]) & (edge[:-2] == edge[1:-1] - 1) & (edge[2:] == edge[1:-1] + 1)
    i = np.flatnonzero(same) + 1
    spacing = 0.5 * (x[i + 1] - x[i - 1])
    ok = np.abs(spacing) > 1e-6
    i, spacing = i[ok], spacing[ok]
    r = (x[i] - 0.5 * (x[i - 1] + x[i + 1])) / spacing
    ok = np.abs(r) < MAX_TRIPLE_RESIDUAL
    return i[ok], r[ok]


def local_lowest_offsets(
    x: np.ndarray, y: np.ndarray, edge: np.ndarray, shape: tuple[int, int], global_offset: float
) -> np.ndarray:
    """(n,) float64: the lowest shown bit's offset, in stripes, near each edge.

    x, y, edge as for :func:`bit_offsets`. Along a row the edges alternate between the lowest
    bit and the others, so every triple of neighbouring edges measures it: the residual ``r`` of
    a triple centred on a lowest-bit edge is ``+o₀``, of one centred on another bit's edge
    ``−o₀`` (the other bits' offsets are a hundredth of that, ``docs/real-data.md``). These are
    summed on a grid of 8-pixel cells, smoothed by a Gaussian of :data:`LOCAL_OFFSET_SIGMA_PX`,
    and shrunk toward ``global_offset`` (the view's, from :func:`bit_offsets`) with the weight
    of :data:`LOCAL_OFFSET_PRIOR` triples; read at each edge's cell.
    """
    from scipy.ndimage import gaussian_filter

    n = len(x)
    out = np.full(n, float(global_offset))
    if n < 3:
        return out
    i, r = edge_triples(x, y, edge)
    if not len(i):
        return out
    r = np.where(flipping_bit(edge[i]) == 0, r, -r)
    cell = 8
    grid = (shape[0] // cell + 1, shape[1] // cell + 1)
    cy = np.clip((y // cell).astype(np.int64), 0, grid[0] - 1)
    cx = np.clip((x // cell).astype(np.int64), 0, grid[1] - 1)
    total = np.zeros(grid)
    count = np.zeros(grid)
    np.add.at(total, (cy[i], cx[i]), r)
    np.add.at(count, (cy[i], cx[i]), 1.0)
    sigma = LOCAL_OFFSET_SIGMA_PX / cell
    # Smoothed sums (not means): a Gaussian's weights, so the prior is in units of triples.
    norm = 2 * np.pi * sigma * sigma
    total = gaussian_filter(total, sigma, mode="constant") * norm
    count = gaussian_filter(count, sigma, mode="constant") * norm
    local = (total + LOCAL_OFFSET_PRIOR * global_offset) / (count + LOCAL_OFFSET_PRIOR)
    return local[cy, cx]


#: Triples whose middle edge lies farther than this many stripes from its neighbours' midpoint
#: (a misread stripe, a depth edge) do not enter the offsets.
MAX_TRIPLE_RESIDUAL = 0.5
#: A bit's offset is measured where at least this many triples have it in the middle.
MIN_TRIPLES = 50


def flipping_bit(edge: np.ndarray) -> np.ndarray:
    """(n,) int: the bit (0 = the lowest shown) that flips between stripes ``edge`` and ``edge + 1``."""
    a = np.asarray(edge, np.int64)
    b = a + 1
    g = (a ^ (a >> 1)) ^ (b ^ (b >> 1))
    return np.log2(g & -g).astype(np.int64)


def bit_offsets(x: np.ndarray, y: np.ndarray, edge: np.ndarray, bits: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Each bit's edge offset, in stripes, against the edges of the wider stripes (bits ≥ 1).

    x, y : (n,) sub-pixel camera column and row of each edge, sorted by (row, edge); edge : (n,)
    the left stripe s of each. On one row, an edge between two neighbours (stripes s − 1 and
    s + 1) lies at their midpoint on a smooth surface; its residual over the local stripe
    spacing, ``r = (x_s − (x_{s−1} + x_{s+1}) / 2) / ((x_{s+1} − x_{s−1}) / 2)``, is
    ``o_k − (o_{k−} + o_{k+}) / 2`` for the offsets ``o`` of the three edges' flipping bits.
    The offsets are the least-squares solution with the count-weighted mean of bits ≥ 1 held
    at zero: those edges lie between stripes at least two mirrors wide on both sides, where the
    blur of the next edge does not reach; the lowest bit's stripes are the narrowest. The
    measured figures are in ``docs/real-data.md``.
    Returns offsets (bits,) float64 (0 where unmeasured) and the triples per bit (bits,) int.
    """
    offsets = np.zeros(bits)
    counts = np.zeros(bits, np.int64)
    if len(x) < 3:
        return offsets, counts
    i, r = edge_triples(x, y, edge)
    k, km, kp = flipping_bit(edge[i]), flipping_bit(edge[i - 1]), flipping_bit(edge[i + 1])
    k, km, kp = (np.minimum(a, bits - 1) for a in (k, km, kp))
    counts = np.bincount(k, minlength=bits)[:bits]
    measured = np.flatnonzero(counts >= MIN_TRIPLES)
    if len(measured) < 2 or 0 not in measured:
        return offsets, counts
    use = np.isin(k, measured) & np.isin(km, measured) & np.isin(kp, measured)
    col = {b: j for j, b in enumerate(measured)}
    design = np.zeros((int(use.sum()) + 1, len(measured)))
    rows = np.arange(int(use.sum()))
    np.add.at(design, (rows, np.vectorize(col.get)(k[use])), 1.0)
    np.add.at(design, (rows, np.vectorize(col.get)(km[use])), -0.5)
    np.add.at(design, (rows, np.vectorize(col.get)(kp[use])), -0.5)
    weight = np.array([counts[b] if b >= 1 else 0 for b in measured], np.float64)
    design[-1] = weight / weight.sum() * np.sqrt(len(rows))  # the constraint, weighted like all rows
    rhs = np.r_[r[use], 0.0]
    solution, *_ = np.linalg.lstsq(design, rhs, rcond=None)
    offsets[measured] = solution
    return offsets, counts
