"""Per-point normals from the structured (camera row x projector column) grid.

Decoded observations are indexed by camera row ``y`` and projector column ``c``: the same
column on rows ``y - 1`` and ``y + 1``, and the columns ``c - 1`` and ``c + 1`` on the same
row, are a point's natural neighbours (no search needed). Their differences are two
surface tangents; the normal is their cross product. Central differences are used where
both neighbours exist, one-sided ones otherwise, and a neighbour farther than an edge
limit is ignored so that normals are not taken across depth discontinuities. Points
left without two tangents get a PCA normal of their nearest points, or none.
All normals face the camera: ``n · X < 0`` for a point ``X`` (the camera centre is the
origin of the camera frame).

Speed: the grid normals are one compiled pass (:func:`pipeline.jit.kernel`) over the
observations in (row, column) order, as decoded: a point's four neighbours come from
cursors that only move forward through that order, so there is no lookup table and no
search, and each point's tangents, tests and normal are a few dozen scalar operations.
Other inputs (unsorted, repeated cells, off-grid rows or columns) are sorted first and
give the same normals. The PCA fallback is a second compiled pass: the points in the
voxels around those that need it (voxels a little larger than ``pca_radius_mm``) are
sorted by voxel, and each query keeps its k nearest below the radius from its voxel and
the 26 around it: the neighbourhoods a kd-tree of every point gives, without one.
"""

from __future__ import annotations

import numpy as np

from pipeline.jit import kernel
from pipeline.parallel import DEFAULT_THREADS, run_parallel, split_range
from pipeline.sym3 import smallest_eigen

#: Values of the ``source`` array returned by :func:`estimate_normals`.
NO_NORMAL, GRID_NORMAL, PCA_NORMAL = 0, 1, 2


def estimate_normals(
    points: np.ndarray,
    row: np.ndarray,
    column: np.ndarray,
    *,
    max_edge_mm: float = 1.5,
    min_sine: float = 0.2,
    pca_neighbours: int = 12,
    pca_radius_mm: float = 1.5,
    pca_min_neighbours: int = 5,
    threads: int = DEFAULT_THREADS,
) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals facing the camera.

    Parameters
    ----------
    points : (n, 3) float64, mm, camera frame, all finite.
    row : (n,) int, camera row of each point's observation.
    column : (n,) int, projector column of each point's observation (float values are
        rounded; non-integer columns simply find no grid neighbours).
    max_edge_mm : grid neighbours farther than this are not used.
    min_sine : the two tangents must make an angle whose sine is at least this.
    pca_neighbours, pca_radius_mm, pca_min_neighbours : the fallback neighbourhood: at
        most ``pca_neighbours`` points within ``pca_radius_mm``, at least
        ``pca_min_neighbours`` of them (the point included).
    threads : threads for the grid normals (does not change the result).

    Returns
    -------
    normals : (n, 3) float32, unit, zero where there is none.
    source : (n,) int8, :data:`GRID_NORMAL`, :data:`PCA_NORMAL` or :data:`NO_NORMAL`.
    """
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(points)
    normals = np.zeros((n, 3), dtype=np.float32)
    source = np.zeros(n, dtype=np.int8)
    if n == 0:
        return normals, source
    good = np.zeros(n, dtype=bool)
    _grid_normals(
        points,
        np.asarray(row).ravel(),
        np.asarray(column).ravel(),
        max_edge_mm * max_edge_mm,
        min_sine * min_sine,
        normals,
        good,
        threads,
    )
    source[good] = GRID_NORMAL
    rest = np.flatnonzero(~good)
    if rest.size:
        pca, ok = _pca_normals(points, rest, pca_neighbours, pca_radius_mm, pca_min_neighbours)
        which = rest[ok]
        pca = pca[ok]
        pca *= np.where(_dot(pca, points[which]) > 0, -1.0, 1.0)[:, None]  # face the camera
        normals[which] = pca
        source[which] = PCA_NORMAL
    return normals, source


def _grid_normals(points, row, column, e2: float, s2: float, normals, good, threads: int = 1) -> None:
    """Grid normals of every point into ``normals`` (float32, facing the camera) and
    ``good`` (True where there is one; both left as they are elsewhere).

    The cells are walked in key order (row by row, column by column), and each of the
    four neighbours is found by a cursor that only moves forward, so there is no lookup
    table and no search. Input as decoded (sorted by row and column) is walked as it is;
    any other is sorted first, stably: of a repeated cell, the last observation is the
    one its neighbours see (as when a table of cells is filled in order).
    """
    keys, whole, span = _cell_keys(row, column)
    if whole.all() and bool((keys[1:] >= keys[:-1]).all()):
        order = np.arange(len(keys))
    else:
        on = np.flatnonzero(whole)  # the others have no grid neighbours and are nobody's
        order = on[np.argsort(keys[on], kind="stable")]
        keys = keys[order]
    # Pieces of the walk on threads: each writes only its own points.
    run_parallel(
        lambda piece: _grid_kernel(points, keys, order, span, e2, s2, normals, good, *piece),
        split_range(len(order), threads),
        threads,
        "p3d-normals",
    )


def _cell_keys(row: np.ndarray, column: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """One int64 key per grid cell, (n,); whether row and column are both whole numbers,
    (n,) bool (only those have grid neighbours); and the row stride ``span``: key + 1 is
    the next column, key + span the next row (columns are padded by one on either side,
    so column +-1 never reaches into the next row)."""
    r, r_whole = _integers(row)
    c, c_whole = _integers(column)
    span = int(c.max() - c.min()) + 3
    keys = r  # (r - (r.min() - 1)) * span + (c - (c.min() - 1)), in place
    keys -= int(r.min()) - 1
    keys *= span
    keys += c
    keys -= int(c.min()) - 1
    return keys, r_whole & c_whole, span


def _integers(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """int64 of rounded values and whether each was whole."""
    if np.issubdtype(values.dtype, np.integer):
        return values.astype(np.int64), np.ones(len(values), dtype=bool)
    v = np.asarray(values, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        r = np.where(np.isfinite(v), v, 0.0).astype(np.int64) if not np.isfinite(v).all() else v.astype(np.int64)
    return r, r == v  # (truncated: wrong only where not whole, and those are not used)


@kernel
def _grid_kernel(points, keys, order, span, e2, s2, normals, good, start, stop):
    """The walk of :func:`_grid_normals`, positions ``start`` … ``stop - 1``.

    points : (n, 3) float64 mm; keys : (m,) int64 cell keys in order (non-decreasing);
    order : (m,) int64 the point of each (those with grid neighbours); span : the keys'
    row stride; e2, s2 : the squared edge limit (mm^2) and the squared minimum sine.
    Writes normals (n, 3) float32 and good (n,) bool of the points ``order[start:stop]``.
    """
    m = len(order)
    # Cursors at the last position with key <= k - span, k - 1, k + 1, k + span: they
    # only move forward, and the last observation of a repeated cell is the one found.
    down = left = right = up = 0
    if start > 0:  # where the walk from 0 would have left them
        k = keys[start]
        down = max(np.searchsorted(keys, k - span, side="right") - 1, 0)
        left = max(np.searchsorted(keys, k - 1, side="right") - 1, 0)
        right = max(np.searchsorted(keys, k + 1, side="right") - 1, 0)
        up = max(np.searchsorted(keys, k + span, side="right") - 1, 0)
    for pos in range(start, stop):
        k = keys[pos]
        while down + 1 < m and keys[down + 1] <= k - span:
            down += 1
        while left + 1 < m and keys[left + 1] <= k - 1:
            left += 1
        while right + 1 < m and keys[right + 1] <= k + 1:
            right += 1
        while up + 1 < m and keys[up + 1] <= k + span:
            up += 1
        i = order[pos]
        # A missing neighbour stands in as the point itself (a zero difference), so a
        # tangent with neither neighbour is zero and its cross product fails l2 > 0 below.
        jr = order[down] if keys[down] == k - span else i
        jc = order[left] if keys[left] == k - 1 else i
        kc = order[right] if keys[right] == k + 1 else i
        kr = order[up] if keys[up] == k + span else i
        x0, x1, x2 = points[i, 0], points[i, 1], points[i, 2]
        # Tangents (X+ - X) - (X- - X), each difference kept if within the edge limit.
        a0, a1, a2 = _within_edge(points[kc, 0] - x0, points[kc, 1] - x1, points[kc, 2] - x2, e2)
        b0, b1, b2 = _within_edge(points[jc, 0] - x0, points[jc, 1] - x1, points[jc, 2] - x2, e2)
        c0, c1, c2 = a0 - b0, a1 - b1, a2 - b2
        a0, a1, a2 = _within_edge(points[kr, 0] - x0, points[kr, 1] - x1, points[kr, 2] - x2, e2)
        b0, b1, b2 = _within_edge(points[jr, 0] - x0, points[jr, 1] - x1, points[jr, 2] - x2, e2)
        r0, r1, r2 = a0 - b0, a1 - b1, a2 - b2
        # n = t_c x t_r, kept where |n|^2 = sin^2 |t_c|^2 |t_r|^2 has sin^2 >= s2.
        n0 = c1 * r2 - c2 * r1
        n1 = c2 * r0 - c0 * r2
        n2 = c0 * r1 - c1 * r0
        l2 = n0 * n0 + n1 * n1 + n2 * n2
        if l2 >= (c0 * c0 + c1 * c1 + c2 * c2) * (r0 * r0 + r1 * r1 + r2 * r2) * s2 and l2 > 0.0:
            scale = 1.0 / np.sqrt(l2)
            if n0 * x0 + n1 * x1 + n2 * x2 > 0.0:
                scale = -scale  # face the camera: n . X < 0
            normals[i, 0] = n0 * scale
            normals[i, 1] = n1 * scale
            normals[i, 2] = n2 * scale
            good[i] = True


@kernel(inline="always")  # (scalars only: a helper taking arrays costs reference counting per call)
def _within_edge(d0, d1, d2, e2):
    """The difference d to a neighbour where |d|^2 <= e2, else zero."""
    if d0 * d0 + d1 * d1 + d2 * d2 <= e2:
        return d0, d1, d2
    return 0.0, 0.0, 0.0


def _pca_normals(points, which, k, radius_mm, min_count):
    """Normals of the least-variance direction of the neighbourhoods of ``points[which]``.

    which : (m,) indices of the points that need one.
    Returns normals : (m, 3) float64 unit (unoriented) and ok : (m,) bool.
    """
    k = max(1, min(k, len(points)))
    if not radius_mm > 0:  # (nan, or no room: no neighbours)
        return np.full((len(which), 3), np.nan), np.zeros(len(which), dtype=bool)
    if np.isinf(radius_mm):  # beyond the cloud's diagonal every radius is the same
        radius_mm = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0))) * 1.01 + 1.0
    shift, inv, dims = _voxel_grid(points[which], radius_mm, len(points))
    cov, count = _neighbourhoods(points, np.asarray(which, dtype=np.int64), k, radius_mm * radius_mm, shift, inv, dims)
    l0, l1, normals = smallest_eigen(*cov)
    # A plane needs two clearly non-zero spreads: points along one line (a lone scan
    # line) leave the normal undetermined about that line. There l0 and l1 are both
    # rounding noise of the closed form (up to ~1e-8 of the trace, of either sign), so the
    # middle spread must also be a clear part of the whole.
    ok = (
        (count >= min_count)
        & (l1 > 4.0 * np.maximum(l0, 0.0))
        & (l1 > 1e-6 * (cov[0] + cov[1] + cov[2]))
        & np.isfinite(normals).all(axis=1)
    )
    return normals, ok


#: The voxel grid of :func:`_voxel_grid` has at most this many cells per point (beyond,
#: its voxels are made larger: still correct, only more points to look at per query).
_VOXELS_PER_POINT = 4


def _voxel_grid(queries, radius_mm, n):
    """A voxel grid over the queries' bounding box and two more voxels on each side,
    voxels a little larger than the radius, so that a point within the radius of a query
    lies in the query's voxel or one of the 26 around it; the points beyond the grid are
    clipped into its outer layer, which no query looks at.

    queries : (m, 3) float64 mm; n : number of points (sets the largest grid).
    Returns shift (3,) and inv (1 / voxel size, 1/mm): a point X is in voxel
    floor(X * inv - shift) per axis; and dims (3,) int64, the grid's size.
    """
    v = radius_mm * (1.0 + 1e-6) + 1e-9
    extent = queries.max(axis=0) - queries.min(axis=0)
    while np.prod(np.floor(extent / v) + 5.0) > _VOXELS_PER_POINT * n + 4096:  # (in float: no overflow)
        v *= 1.25
    lo = queries.min(axis=0) - 2.0 * v
    return lo / v, 1.0 / v, np.floor(extent / v).astype(np.int64) + 5


@kernel
def _neighbourhoods(points, which, k, r2, shift, inv, dims):
    """Covariances of the neighbourhoods of ``points[which]``: the (at most) k nearest
    points at a squared distance below r2 (mm^2), the point itself included, as
    ``scipy.spatial.cKDTree.query(..., k, distance_upper_bound)`` finds them (but for
    which of several points exactly as far as the k-th is taken).

    shift, inv, dims : the grid of :func:`_voxel_grid`.
    Returns the six entries (xx, yy, zz, xy, xz, yz) of each covariance sum, (6, m)
    float64 (mm^2), and the number of neighbours, (m,) int64.
    """
    n0, n1, n2 = dims[0], dims[1], dims[2]
    h0, h1, h2 = shift[0], shift[1], shift[2]
    n = len(points)
    cells = n0 * n1 * n2
    # The voxels that a query looks at, marked.
    marked = np.zeros(cells, dtype=np.bool_)
    for q in which:
        w = _voxel(points[q, 0], points[q, 1], points[q, 2], h0, h1, h2, inv, n0, n1, n2)
        for a in range(-n0 * n1, n0 * n1 + 1, n0 * n1):
            for b in range(-n0, n0 + 1, n0):
                for c in range(-1, 2):
                    marked[w + a + b + c] = True
    # The points in them, sorted by voxel (a counting sort): voxel w holds
    # near[start[w]:start[w + 1]].
    start = np.zeros(cells + 1, dtype=np.int32)
    chosen = np.empty(n, dtype=np.int64)
    chosen_voxel = np.empty(n, dtype=np.int64)
    p = 0
    for i in range(n):
        w = _voxel(points[i, 0], points[i, 1], points[i, 2], h0, h1, h2, inv, n0, n1, n2)
        if marked[w]:
            chosen[p] = i
            chosen_voxel[p] = w
            start[w + 1] += 1
            p += 1
    for w in range(cells):
        start[w + 1] += start[w]
    near = np.empty((p, 3))
    fill = start[:-1].copy()
    for j in range(p):
        w = chosen_voxel[j]
        i = chosen[j]
        near[fill[w], 0] = points[i, 0]
        near[fill[w], 1] = points[i, 1]
        near[fill[w], 2] = points[i, 2]
        fill[w] += 1
    m = len(which)
    cov = np.zeros((6, m))
    count = np.zeros(m, dtype=np.int64)
    best_d = np.empty(k)  # the nearest so far, ascending distance
    best_i = np.empty(k, dtype=np.int64)
    for q in range(m):
        x0, x1, x2 = points[which[q], 0], points[which[q], 1], points[which[q], 2]
        w = _voxel(x0, x1, x2, h0, h1, h2, inv, n0, n1, n2)
        found = 0
        bound = r2  # (the k-th distance once k are found: a tie does not replace it)
        for a in range(-n0 * n1, n0 * n1 + 1, n0 * n1):
            for b in range(-n0, n0 + 1, n0):
                for c in range(-1, 2):
                    for s in range(start[w + a + b + c], start[w + a + b + c + 1]):
                        d0, d1, d2 = near[s, 0] - x0, near[s, 1] - x1, near[s, 2] - x2
                        d = d0 * d0 + d1 * d1 + d2 * d2
                        if d < bound:
                            j = min(found, k - 1)  # insertion into the sorted list
                            while j > 0 and best_d[j - 1] > d:
                                best_d[j] = best_d[j - 1]
                                best_i[j] = best_i[j - 1]
                                j -= 1
                            best_d[j] = d
                            best_i[j] = s
                            found = min(found + 1, k)
                            if found == k:
                                bound = best_d[k - 1]
        count[q] = found
        if found == 0:
            continue
        s0 = s1 = s2 = 0.0
        for j in range(found):
            s0 += near[best_i[j], 0]
            s1 += near[best_i[j], 1]
            s2 += near[best_i[j], 2]
        m0, m1, m2 = s0 / found, s1 / found, s2 / found  # the mean first: centred sums lose no digits
        for j in range(found):
            d0, d1, d2 = near[best_i[j], 0] - m0, near[best_i[j], 1] - m1, near[best_i[j], 2] - m2
            cov[0, q] += d0 * d0
            cov[1, q] += d1 * d1
            cov[2, q] += d2 * d2
            cov[3, q] += d0 * d1
            cov[4, q] += d0 * d2
            cov[5, q] += d1 * d2
    return cov, count


@kernel(inline="always")
def _voxel(x0, x1, x2, h0, h1, h2, inv, n0, n1, n2):
    """Linear voxel index of a point (whole numbers in float64 are exact far beyond these)."""
    c0 = min(max(np.floor(x0 * inv - h0), 0.0), n0 - 1.0)
    c1 = min(max(np.floor(x1 * inv - h1), 0.0), n1 - 1.0)
    c2 = min(max(np.floor(x2 * inv - h2), 0.0), n2 - 1.0)
    return (int(c2) * n1 + int(c1)) * n0 + int(c0)  # (x fastest: queries come along image rows)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products of (n, 3) arrays: (n,)."""
    return np.einsum("ij,ij->i", a, b)
