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
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

#: Values of the ``source`` array returned by :func:`estimate_normals`.
NO_NORMAL, GRID_NORMAL, PCA_NORMAL = 0, 1, 2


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
    normals = np.zeros((n, 3), dtype=np.float64)
    source = np.zeros(n, dtype=np.int8)
    if n == 0:
        return normals.astype(np.float32), source
    grid = _GridIndex(np.asarray(row), np.asarray(column))
    t_row, ok_row = _tangent(points, grid, 1, 0, max_edge_mm)
    t_col, ok_col = _tangent(points, grid, 0, 1, max_edge_mm)
    nrm = _cross(t_col, t_row)
    length2 = _dot(nrm, nrm)
    good = ok_row & ok_col & (length2 >= min_sine * min_sine * _dot(t_col, t_col) * _dot(t_row, t_row)) & (length2 > 0)
    normals[good] = nrm[good] / np.sqrt(length2[good])[:, None]
    source[good] = GRID_NORMAL
    rest = np.flatnonzero(~good)
    if rest.size:
        pca, ok = _pca_normals(points, rest, pca_neighbours, pca_radius_mm, pca_min_neighbours)
        normals[rest[ok]] = pca[ok]
        source[rest[ok]] = PCA_NORMAL
    _face_camera(normals, points)
    return normals.astype(np.float32), source


class _GridIndex:
    """Finds the observation at (row + dr, column + dc) for every observation at once."""

    #: A dense (row, column) lookup table is used while it has at most this many cells
    #: per observation (beyond, sorted keys and a binary search).
    DENSE_CELLS_PER_POINT = 64

    def __init__(self, row: np.ndarray, column: np.ndarray):
        r = np.rint(row).astype(np.int64)
        c = np.rint(column).astype(np.int64)
        self.integral = (r == row) & (c == column)
        # One integer key per (row, column); columns padded by one on either side so that
        # column +-1 never reaches into the next row, rows by one above and below.
        self.span = int(c.max() - c.min()) + 3
        self.keys = (r - r.min() + 1) * self.span + (c - c.min() + 1)
        cells = int(self.keys.max()) + self.span + 1
        # Off-grid observations get keys beyond any neighbour's: never found.
        self.keys[~self.integral] = cells + np.arange(int((~self.integral).sum()))
        self.table = None
        if cells <= self.DENSE_CELLS_PER_POINT * len(self.keys) + 4096:
            self.table = np.full(cells, -1, dtype=np.int64)
            on = np.flatnonzero(self.integral)
            self.table[self.keys[on]] = on  # duplicates of a cell: the last one stands
        else:
            self.order = np.argsort(self.keys, kind="stable")
            self.sorted = self.keys[self.order]

    def neighbour(self, dr: int, dc: int) -> tuple[np.ndarray, np.ndarray]:
        """(n,) index of each observation's neighbour and (n,) bool: it exists."""
        want = self.keys + (dr * self.span + dc)
        if self.table is not None:
            idx = self.table[np.where(self.integral, want, 0)]
            found = (idx >= 0) & self.integral
            return np.where(found, idx, 0), found
        pos = np.minimum(np.searchsorted(self.sorted, want), len(self.sorted) - 1)
        found = (self.sorted[pos] == want) & self.integral
        return self.order[pos], found


def _tangent(points, grid: _GridIndex, dr: int, dc: int, max_edge_mm: float):
    """A tangent along the grid direction (dr, dc): central difference where possible.

    Returns t : (n, 3) float64 mm (unnormalised) and ok : (n,) bool.
    """
    steps, oks = [], []
    for sign in (1, -1):
        idx, found = grid.neighbour(sign * dr, sign * dc)
        step = np.take(points, idx, axis=0) - points  # np.take: ~5x faster than points[idx]
        usable = found & (_dot(step, step) <= max_edge_mm * max_edge_mm)
        step[~usable] = 0.0  # a missing neighbour stands in as the point itself
        steps.append(step)
        oks.append(usable)
    # (X+ - X) - (X- - X): central where both exist, one-sided where one does.
    return steps[0] - steps[1], oks[0] | oks[1]


def _pca_normals(points, which, k, radius_mm, min_count):
    """Normals of the least-variance direction of kd-tree neighbourhoods.

    which : (m,) indices of the points that need one.
    Returns normals : (m, 3) float64 unit (unoriented) and ok : (m,) bool.
    """
    k = min(k, len(points))
    # An unbalanced tree builds several times faster and queries about as fast here.
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
    dist, idx = tree.query(points[which], k=k, distance_upper_bound=radius_mm)
    dist, idx = dist.reshape(len(which), k), idx.reshape(len(which), k)
    w = np.isfinite(dist)  # missing neighbours come back at infinite distance
    count = w.sum(axis=1)
    nb = np.take(points, np.where(w, idx, which[:, None]), axis=0)  # (m, k, 3); missing -> the point
    wf = w.astype(np.float64)
    mean = np.einsum("mk,mki->mi", wf, nb) / np.maximum(count, 1)[:, None]
    centred = (nb - mean[:, None, :]) * wf[:, :, None]
    cov = np.einsum("mki,mkj->mij", centred, centred)
    values, vectors = np.linalg.eigh(cov)  # eigenvalues ascending
    normals = vectors[:, :, 0]
    # A plane needs two clearly non-zero spreads: points along one line (a lone scan
    # line) leave the normal undetermined about that line.
    ok = (count >= min_count) & (values[:, 1] > 4.0 * np.maximum(values[:, 0], 0.0))
    return normals, ok


def _face_camera(normals: np.ndarray, points: np.ndarray) -> None:
    """Flip normals in place so that n · X <= 0 (toward the camera at the origin)."""
    normals *= np.where(_dot(normals, points) > 0, -1.0, 1.0)[:, None]


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products of (n, 3) arrays: (n,)."""
    return np.einsum("ij,ij->i", a, b)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of (n, 3) arrays (faster than np.cross for many rows)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out
