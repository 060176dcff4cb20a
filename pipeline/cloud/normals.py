"""Per-point normals from the structured (camera row x projector column) grid.

Decoded observations are indexed by camera row ``y`` and projector column ``c``: the same
column on rows ``y - 1`` and ``y + 1``, and the columns ``c - 1`` and ``c + 1`` on the same
row, are a point's natural neighbours (no search needed). Their differences are two
surface tangents; the normal is their cross product. Central differences are used where
both neighbours exist, one-sided ones otherwise, and a neighbour farther than an edge
limit is ignored so that normals are not taken across depth discontinuities. Points
left without two tangents get a PCA normal of a small kd-tree neighbourhood, or none.
All normals face the camera: ``n · X < 0`` for a point ``X`` (the camera centre is the
origin of the camera frame).

Speed: observations come sorted by (row, column) with one per cell, so a point's column
neighbours are the next and previous points (array slices, no lookup); row neighbours
come from a dense (row, column) index table. Everything runs in cache-sized blocks with
reused work arrays. The kd-tree of the PCA fallback is built only over the points that
can lie within ``pca_radius_mm`` of a point that needs it (a voxel grid finds them),
which gives the same neighbourhoods as a tree of every point, several times faster.
Other inputs (unsorted, repeated cells) take the table for all four neighbours.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from pipeline.sym3 import smallest_eigen

#: Values of the ``source`` array returned by :func:`estimate_normals`.
NO_NORMAL, GRID_NORMAL, PCA_NORMAL = 0, 1, 2

#: Points per block.
BLOCK = 16384


def estimate_normals(points: np.ndarray, row: np.ndarray, column: np.ndarray, *,
                     max_edge_mm: float = 1.5, min_sine: float = 0.2, pca_neighbours: int = 12,
                     pca_radius_mm: float = 1.5, pca_min_neighbours: int = 5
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

    Returns
    -------
    normals : (n, 3) float32, unit, zero where there is none.
    source : (n,) int8, :data:`GRID_NORMAL`, :data:`PCA_NORMAL` or :data:`NO_NORMAL`.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(points)
    normals = np.zeros((n, 3), dtype=np.float32)
    source = np.zeros(n, dtype=np.int8)
    if n == 0:
        return normals, source
    grid = _GridIndex(np.asarray(row).ravel(), np.asarray(column).ravel())
    good = np.empty(n, dtype=bool)
    _grid_normals(points, grid, max_edge_mm * max_edge_mm, min_sine * min_sine, normals, good)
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


class _GridIndex:
    """Finds the observation at (row + dr, column + dc) for every observation."""

    #: A dense (row, column) lookup table is used while it has at most this many cells
    #: per observation (beyond, sorted keys and a binary search).
    DENSE_CELLS_PER_POINT = 64

    def __init__(self, row: np.ndarray, column: np.ndarray):
        r, r_whole = _integers(row)
        c, c_whole = _integers(column)
        integral = r_whole & c_whole
        self.all_integral = bool(integral.all())
        self.integral = integral
        # One integer key per (row, column); columns padded by one on either side so that
        # column +-1 never reaches into the next row, rows by one above and below.
        self.span = int(c.max() - c.min()) + 3
        keys = r  # (r - (r.min() - 1)) * span + (c - (c.min() - 1)), in place
        keys -= int(r.min()) - 1
        keys *= self.span
        keys += c
        keys -= int(c.min()) - 1
        cells = int(keys.max()) + self.span + 1
        if not self.all_integral:  # off-grid observations get keys beyond any neighbour's
            off = ~integral
            keys[off] = cells + np.arange(int(off.sum()))
        self.keys = keys
        self.cells = cells
        # Sorted by (row, column), one observation per cell (as decoded): the column
        # neighbours are the adjacent observations.
        self.sorted = self.all_integral and bool((keys[1:] > keys[:-1]).all())
        self.table = None
        if cells <= self.DENSE_CELLS_PER_POINT * len(keys) + 4096 and len(keys) < 2**31:
            self.table = np.full(cells, -1, dtype=np.int32)
            if self.all_integral:
                self.table[keys] = np.arange(len(keys), dtype=np.int32)  # duplicates: the last one stands
            else:
                on = np.flatnonzero(integral)
                self.table[keys[on]] = on
        else:
            self.order = np.argsort(keys, kind="stable")
            self.sorted_keys = keys[self.order]

    def neighbour(self, want: np.ndarray, sl: slice, idx: np.ndarray, found: np.ndarray) -> None:
        """``idx``, ``found``: the observation with key ``want`` (keys[sl] + an offset)."""
        if self.table is not None:  # (keys +- span of integral points are in the table)
            np.take(self.table, want, out=idx, mode="clip")
            np.greater_equal(idx, 0, out=found)
        else:
            pos = np.minimum(np.searchsorted(self.sorted_keys, want), len(self.sorted_keys) - 1)
            np.equal(self.sorted_keys[pos], want, out=found)
            np.take(self.order, pos, out=idx, mode="clip")
        if not self.all_integral:
            found &= self.integral[sl]


def _integers(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """int64 of rounded values and whether each was whole."""
    if np.issubdtype(values.dtype, np.integer):
        return values.astype(np.int64), np.ones(len(values), dtype=bool)
    v = np.asarray(values, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        r = np.where(np.isfinite(v), v, 0.0).astype(np.int64) if not np.isfinite(v).all() else v.astype(np.int64)
    return r, r == v  # (truncated: wrong only where not whole, and those are not used)


class _Work:
    """Work arrays of one block (allocated once per call)."""

    def __init__(self, m: int):
        f = lambda: np.empty(m + 1)  # noqa: E731
        self.tc = [f() for _ in range(3)]  # column tangent
        self.tr = [f() for _ in range(3)]  # row tangent
        self.d = [f() for _ in range(3)]
        self.a, self.b2, self.l2 = f(), f(), f()
        self.c = f()
        self.ok_c, self.ok_r, self.u, self.v = (np.empty(m + 1, dtype=bool) for _ in range(4))
        self.want = np.empty(m + 1, dtype=np.int64)
        self.idx = np.empty(m, dtype=np.int32)
        self.nb = np.empty((m, 3))


def _grid_normals(points, grid: _GridIndex, e2: float, s2: float, normals, good) -> None:
    """Grid normals of every point into ``normals`` (float32, facing the camera) where
    ``good``; zero elsewhere."""
    n = len(points)
    w = _Work(min(BLOCK, n))
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for s in range(0, n, BLOCK):
            e = min(s + BLOCK, n)
            m = e - s
            X = [points[s:e, k] for k in range(3)]
            tc, tr = [a[:m] for a in w.tc], [a[:m] for a in w.tr]
            ok_c, ok_r = w.ok_c[:m], w.ok_r[:m]
            _lookup_tangent(points, X, grid, s, e, grid.span, e2, tr, ok_r, w)
            if grid.sorted:
                _adjacent_tangent(points, grid.keys, s, e, e2, tc, ok_c, w)
            else:
                _lookup_tangent(points, X, grid, s, e, 1, e2, tc, ok_c, w)
            # n = tc x tr, kept where both tangents exist and are not nearly parallel.
            nrm = [a[:m] for a in w.d]
            a, b2, l2 = w.a[:m], w.b2[:m], w.l2[:m]
            for k, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
                np.multiply(tc[i], tr[j], out=nrm[k])
                np.multiply(tc[j], tr[i], out=a)
                nrm[k] -= a
            _norm2(nrm, l2, a)
            _norm2(tc, b2, a)
            _norm2(tr, a, tc[0])
            b2 *= a
            b2 *= s2
            g = good[s:e]
            np.greater_equal(l2, b2, out=g)
            g &= ok_c
            g &= ok_r
            np.greater(l2, 0.0, out=ok_c)
            g &= ok_c
            # Unit, facing the camera (n . X < 0): scale = -+1 / |n|, 0 where not good.
            np.sqrt(l2, out=l2)
            np.divide(1.0, l2, out=l2)
            np.multiply(nrm[0], X[0], out=a)
            for k in (1, 2):
                np.multiply(nrm[k], X[k], out=b2)
                a += b2
            np.negative(l2, out=l2, where=a > 0)
            l2[~g] = 0.0
            for k in range(3):
                np.multiply(nrm[k], l2, out=normals[s:e, k], casting="same_kind")


def _lookup_tangent(points, X, grid: _GridIndex, s, e, delta, e2, t, ok, w) -> None:
    """t = s+ - s- along a key offset ``delta`` (neighbours from the grid index)."""
    m = e - s
    want, idx, nb = w.want[:m], w.idx[:m], w.nb[:m]
    found, u = w.u[:m], w.v[:m]
    d, a, tmp = [x[:m] for x in w.d], w.a[:m], w.c[:m]
    for sign in (1, -1):
        np.add(grid.keys[s:e], sign * delta, out=want)
        grid.neighbour(want, slice(s, e), idx, found)
        np.take(points, idx, axis=0, out=nb, mode="clip")
        for k in range(3):
            np.subtract(nb[:, k], X[k], out=d[k])
        _norm2(d, a, tmp)
        np.less_equal(a, e2, out=u if sign < 0 else ok)
        mask = u if sign < 0 else ok
        mask &= found
        np.copyto(tmp, mask)  # as 0.0 / 1.0 (multiplying by a bool array is slow)
        for k in range(3):  # a missing neighbour stands in as the point itself
            if sign > 0:
                np.multiply(d[k], tmp, out=t[k])
            else:
                d[k] *= tmp
                t[k] -= d[k]
        if sign < 0:
            ok |= u


def _adjacent_tangent(points, keys, s, e, e2, t, ok, w) -> None:
    """t = s+ - s- along the columns of sorted, one-per-cell observations: the neighbours
    are the adjacent observations, and edge q of the block joins points s - 1 + q and s + q.
    """
    n = len(points)
    m = e - s
    lo, hi = max(s - 1, 0), min(e + 1, n)
    q0 = lo - (s - 1)  # 1 at the very start (no point before), else 0
    q1 = q0 + (hi - lo - 1)  # edges present: [q0, q1)
    d, a, tmp, u, near = [x[:m + 1] for x in w.d], w.a[:m + 1], w.c[:m + 1], w.v[:m + 1], w.u[:m + 1]
    for k in range(3):
        col = points[lo:hi, k]
        np.subtract(col[1:], col[:-1], out=d[k][q0:q1])
        d[k][:q0] = 0.0
        d[k][q1:] = 0.0
    np.subtract(keys[lo + 1:hi], keys[lo:hi - 1], out=w.want[:q1 - q0])
    np.equal(w.want[:q1 - q0], 1, out=u[q0:q1])
    u[:q0] = False
    u[q1:] = False
    _norm2(d, a, tmp)
    np.less_equal(a, e2, out=near)
    u &= near
    np.copyto(tmp, u)
    for k in range(3):
        d[k] *= tmp
        np.add(d[k][1:], d[k][:-1], out=t[k])  # (X+ - X) - (X- - X)
    np.logical_or(u[1:], u[:-1], out=ok)


def _norm2(v, out, tmp) -> None:
    """out = v[0]^2 + v[1]^2 + v[2]^2 (tmp: scratch)."""
    np.multiply(v[0], v[0], out=out)
    for k in (1, 2):
        np.multiply(v[k], v[k], out=tmp)
        out += tmp


def _pca_normals(points, which, k, radius_mm, min_count):
    """Normals of the least-variance direction of kd-tree neighbourhoods.

    which : (m,) indices of the points that need one.
    Returns normals : (m, 3) float64 unit (unoriented) and ok : (m,) bool.
    """
    k = min(k, len(points))
    # The tree holds only the points that can be within radius_mm of a query (the same
    # neighbourhoods as a tree of all points): an unbalanced tree builds several times
    # faster and queries about as fast here.
    candidates = _near(points, which, radius_mm)
    pool = points if candidates is None else points[candidates]
    tree = cKDTree(pool, balanced_tree=False, compact_nodes=False)
    dist, idx = tree.query(points[which], k=k, distance_upper_bound=radius_mm)
    dist, idx = dist.reshape(len(which), k), idx.reshape(len(which), k)
    w = np.isfinite(dist)  # missing neighbours come back at infinite distance
    count = w.sum(axis=1)
    if candidates is not None:
        idx = candidates[np.minimum(idx, len(candidates) - 1)]
    nb = np.take(points, np.where(w, idx, which[:, None]), axis=0)  # (m, k, 3); missing -> the point
    wf = w.astype(np.float64)
    mean = np.einsum("mk,mki->mi", wf, nb) / np.maximum(count, 1)[:, None]
    centred = (nb - mean[:, None, :]) * wf[:, :, None]
    c = [centred[:, :, i] for i in range(3)]
    cov = [(c[i] * c[j]).sum(axis=1) for i, j in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))]
    l0, l1, normals = smallest_eigen(*cov)
    # A plane needs two clearly non-zero spreads: points along one line (a lone scan
    # line) leave the normal undetermined about that line.
    ok = (count >= min_count) & (l1 > 4.0 * np.maximum(l0, 0.0)) & np.isfinite(normals).all(axis=1)
    return normals, ok


#: The voxel grid of :func:`_near` is used while it has at most this many cells per point.
_VOXELS_PER_POINT = 64


def _near(points, which, radius_mm):
    """Indices of every point within ``radius_mm`` of one of ``points[which]`` (and some
    more), or None when that would not save much.

    Voxels a little larger than the radius: a point within the radius of a query lies in
    the query's voxel or one of its 26 neighbours. The grid spans the queries' bounding
    box and two more voxels on each side; the points beyond are clipped into its outer
    layer, which no query marks.
    """
    n = len(points)
    v = radius_mm * (1.0 + 1e-6) + 1e-9
    qp = points[which]
    lo = qp.min(axis=0) - 2.0 * v
    dims = np.floor((qp.max(axis=0) - lo) / v).astype(np.int64) + 3
    if not np.isfinite(lo).all() or int(np.prod(dims)) > _VOXELS_PER_POINT * n + 4096:
        return None
    strides = np.array([dims[1] * dims[2], dims[2], 1])
    vox = np.empty(n, dtype=np.int64)
    cell, acc = np.empty(min(BLOCK, n)), np.empty(min(BLOCK, n))
    inv = 1.0 / v
    for s in range(0, n, BLOCK):
        e = min(s + BLOCK, n)
        m = e - s
        cm, am = cell[:m], acc[:m]
        for k in range(3):  # whole numbers in float64 are exact far beyond these
            np.multiply(points[s:e, k], inv, out=cm)
            cm -= lo[k] * inv
            np.floor(cm, out=cm)
            np.clip(cm, 0.0, float(dims[k] - 1), out=cm)
            if k == 0:
                np.multiply(cm, float(strides[0]), out=am)
            else:
                if strides[k] != 1:
                    cm *= float(strides[k])
                am += cm
        np.copyto(vox[s:e], am, casting="unsafe")
    marked = np.zeros(int(np.prod(dims)), dtype=bool)
    q = np.unique(vox[which])
    offsets = (np.arange(-1, 2)[:, None, None] * strides[0] + np.arange(-1, 2)[None, :, None] * strides[1]
               + np.arange(-1, 2)[None, None, :]).ravel()
    marked[(q[:, None] + offsets).ravel()] = True
    near = np.flatnonzero(marked[vox])
    return near if len(near) < 0.5 * n else None


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products of (n, 3) arrays: (n,)."""
    return np.einsum("ij,ij->i", a, b)
